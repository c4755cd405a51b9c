"""``--rerun serve`` after the run: the dashboard keeps serving the recording until Ctrl-C.

A web viewer can trail the live stream by tens of seconds (docs/dashboard.md, Limits); if
the gRPC server went away with the run, it would never see the end. So when `up` is told
to keep serving (``--serve-after SECONDS``; by default on a terminal, until Ctrl-C), the
launcher stops the fleet, writes ``summary.json`` and hands the still-running dashboard
process over (:func:`hand_over`); the dashboard, having seen the run complete, does not
stop when the launcher's session goes. :func:`keep_serving` then says so on the console,
waits for Ctrl-C (SIGINT, SIGTERM, SIGHUP) or the time, stops the dashboard by pid (it
closes the recording and writes ``dashboard.json``) and fills that into ``summary.json``.

Scripts and CI (stdin or stdout not a terminal) get ``--serve-after 0`` unless they ask:
`up` ends with the run, as with every other sink.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from rallypoint.report.summary import write_json

__all__ = ["STOP_GRACE_S", "default_serve_after", "hand_over", "keep_serving", "stop_serving"]

STOP_GRACE_S = 20.0
"""How long the dashboard may take to close its recording after SIGINT (then SIGTERM, KILL)."""


def default_serve_after(stdin_tty: bool, stdout_tty: bool) -> float:
    """``--serve-after`` when not given: until Ctrl-C for a person at a terminal, else 0."""
    return math.inf if stdin_tty and stdout_tty else 0.0


def hand_over(
    procs: list[subprocess.Popen[bytes]], names: dict[int, str]
) -> subprocess.Popen[bytes] | None:
    """Take the running dashboard out of ``procs`` (so stopping those spares it); or None."""
    for proc in procs:
        if names.get(proc.pid) == "dashboard" and proc.poll() is None:
            procs.remove(proc)
            return proc
    return None


def _stop(proc: subprocess.Popen[bytes], grace_s: float) -> int | None:
    """SIGINT, then SIGTERM, then SIGKILL, each to this one pid and only while unreaped."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(wait_s)
    return proc.poll()


def _fill_summary(run_dir: Path, code: int | None) -> None:
    """Put the dashboard's own report and exit code into summary.json (written without)."""
    path = run_dir / "summary.json"
    try:
        summary: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    try:
        summary["dashboard"] = json.loads((run_dir / "dashboard.json").read_text())
    except (OSError, ValueError) as exc:
        summary["dashboard"] = {"error": f"dashboard.json not written ({type(exc).__name__})"}
    summary.setdefault("exit_codes", {})["dashboard"] = code
    write_json(path, summary)


def stop_serving(
    proc: subprocess.Popen[bytes], run_dir: Path, *, grace_s: float = STOP_GRACE_S
) -> int | None:
    """Stop the serving dashboard now (by pid) and fill in summary.json; its exit code."""
    code = _stop(proc, grace_s)
    _fill_summary(run_dir, code)
    return code


def keep_serving(
    proc: subprocess.Popen[bytes],
    url: str,
    run_dir: Path,
    seconds: float,
    out: TextIO,
    *,
    grace_s: float = STOP_GRACE_S,
) -> int | None:
    """Serve until Ctrl-C (or ``seconds``, or the dashboard exits), then stop it; its code.

    Called from the main thread (it installs signal handlers, restored on return).
    """
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    watched = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before: dict[signal.Signals, Callable[[int, FrameType | None], Any] | int | None] = {
        sig: signal.signal(sig, on_signal) for sig in watched
    }
    try:
        until = "Ctrl-C to stop" if math.isinf(seconds) else f"for {seconds:g} s (Ctrl-C stops)"
        with contextlib.suppress(OSError):  # a closed terminal (SIGHUP) must not stop us here
            out.write(f"rallypoint up: run over; still serving the recording at {url}; {until}\n")
            out.flush()
        deadline = time.monotonic() + seconds
        while not stop.is_set() and proc.poll() is None and time.monotonic() < deadline:
            stop.wait(0.2)
        # A terminal's Ctrl-C reached the dashboard too (same process group): let it finish
        # on that one rather than interrupting its close with a second.
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(0.5 if stop.is_set() else 0.0)
    finally:
        code = stop_serving(proc, run_dir, grace_s=grace_s)
        for sig, handler in before.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    return code
