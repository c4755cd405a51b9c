"""Where a recording goes: ``save`` a file, ``spawn`` a native viewer, ``serve`` the web
viewer, ``connect`` to a viewer elsewhere.

Every sink except ``save`` also tees the stream into the ``.rrd`` file when a path is given,
so a run always leaves its recording behind. The default blueprint travels with the
stream: in the file it is a blueprint store next to the recording store.
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote

from rallypoint.model.errors import RallypointError

if TYPE_CHECKING:  # `rallypoint up` checks a sink without importing rerun (~1 s)
    import rerun as rr
    import rerun.blueprint as rrb

__all__ = [
    "SINKS",
    "SinkError",
    "SinkInfo",
    "check_sink",
    "display_available",
    "grpc_url",
    "open_sink",
    "web_viewer_url",
]

SINKS = ("save", "spawn", "serve", "connect")


class SinkError(RuntimeError, RallypointError):
    """A sink that cannot be opened here (one line naming the sink and what to do)."""


@dataclass(frozen=True)
class SinkInfo:
    """What was opened: the sink, the file it tees into, and the viewer's address."""

    sink: str
    path: Path | None
    grpc_url: str | None = None
    viewer_url: str | None = None


def grpc_url(host: str, port: int) -> str:
    """The gRPC proxy address a viewer connects to, e.g. ``rerun+http://127.0.0.1:9876/proxy``."""
    return f"rerun+http://{host}:{port}/proxy"


def web_viewer_url(web_port: int, grpc: str, host: str = "127.0.0.1") -> str:
    """The page that opens the web viewer connected to ``grpc``."""
    return f"http://{host}:{web_port}/?url={quote(grpc, safe='')}"


def display_available() -> bool:
    """Whether a native viewer window can open here (Linux: X11 or Wayland is set)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def check_sink(sink: str, url: str = "") -> None:
    """Raise :class:`SinkError` if ``sink`` cannot work here (checked before a run starts)."""
    if sink not in SINKS:
        raise SinkError(f"--rerun: expected one of {', '.join(SINKS)}, got {sink!r}")
    if sink == "spawn":
        if not display_available():
            raise SinkError(
                "--rerun spawn: no display (DISPLAY and WAYLAND_DISPLAY are unset); "
                "use --rerun serve (web viewer) or --rerun save (file)"
            )
        if shutil.which("rerun") is None and not _venv_rerun().exists():
            raise SinkError("--rerun spawn: the `rerun` viewer executable is not on PATH")
    if sink == "connect" and not url:
        raise SinkError(
            "--rerun connect: expected the viewer's URL, e.g. rerun+http://HOST:9876/proxy"
        )


def _venv_rerun() -> Path:
    return Path(sys.executable).with_name("rerun")


def open_sink(
    rec: rr.RecordingStream,
    sink: str,
    *,
    path: Path | None,
    blueprint: rrb.Blueprint,
    url: str = "",
    web_port: int = 9090,
    grpc_port: int = 9876,
    bind: str = "127.0.0.1",
) -> SinkInfo:
    """Attach ``rec`` to ``sink`` (and tee into ``path``); raise :class:`SinkError` on failure."""
    import rerun as rr

    check_sink(sink, url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
    files: list[rr.FileSink] = [rr.FileSink(str(path))] if path is not None else []
    try:
        if sink == "save":
            if path is None:
                raise SinkError("--rerun save: no output path")
            rec.save(path, default_blueprint=blueprint)
            return SinkInfo(sink, path)
        if sink == "serve":
            server = rr.GrpcServerSink(bind_ip=bind, port=grpc_port)
            rec.set_sinks(server, *files, default_blueprint=blueprint)
            g = grpc_url("127.0.0.1" if bind in ("0.0.0.0", "127.0.0.1") else bind, grpc_port)
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=g)
            return SinkInfo(sink, path, g, web_viewer_url(web_port, g))
        if sink == "spawn":
            exe = shutil.which("rerun") or str(_venv_rerun())
            rr.spawn(port=grpc_port, connect=False, executable_path=exe, recording=rec)
            g = grpc_url("127.0.0.1", grpc_port)
            rec.set_sinks(rr.GrpcSink(g), *files, default_blueprint=blueprint)
            return SinkInfo(sink, path, g)
        rec.set_sinks(rr.GrpcSink(url), *files, default_blueprint=blueprint)
        return SinkInfo(sink, path, url)
    except SinkError:
        raise
    except Exception as exc:  # rerun raises several types (RuntimeError, ValueError, OSError)
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise SinkError(f"--rerun {sink}: could not open the sink ({text})") from exc
