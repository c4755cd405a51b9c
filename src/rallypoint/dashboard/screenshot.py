"""Screenshots of the Rerun web viewer with headless Chromium (tests, docs images).

The web viewer is a WebAssembly app that keeps loading long after the page's load event,
so ``--screenshot`` (which fires at load) shows an empty page. Instead this drives
Chromium through the DevTools protocol over ``--remote-debugging-pipe`` (fd 3 in, fd 4
out, NUL-separated JSON: no websocket library needed), waits real time and captures the
page. Chromium renders the viewer with its software rasterizer (no GPU needed).

    python -m rallypoint.dashboard.screenshot URL out.png [--wait 20]
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rallypoint.model.errors import RallypointError

__all__ = ["BROWSERS", "BrowserError", "find_browser", "main", "screenshot"]

BROWSERS = ("chromium-headless-shell", "chromium", "chromium-browser", "google-chrome")


class BrowserError(RuntimeError, RallypointError):
    """No headless browser, or it failed (message names the cause)."""


def find_browser() -> str | None:
    """The first headless-capable Chromium on PATH (or /usr/bin), else None."""
    for name in BROWSERS:
        found = shutil.which(name) or (
            f"/usr/bin/{name}" if Path(f"/usr/bin/{name}").exists() else None
        )
        if found:
            return found
    return None


class _Pipe:
    """The DevTools protocol over Chromium's remote-debugging pipe."""

    def __init__(self, proc: subprocess.Popen[bytes], write_fd: int, read_fd: int) -> None:
        self.proc = proc
        self.write_fd = write_fd
        self.read_fd = read_fd
        self._buf = b""
        self._id = 0

    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        *,
        session: str | None = None,
        timeout: float = 30.0,
    ) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session is not None:
            msg["sessionId"] = session
        os.write(self.write_fd, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise BrowserError(f"{method}: {reply['error']}")
                    result: dict[str, Any] = reply.get("result", {})
                    return result
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"{method}: no reply within {timeout:g} s")
            ready, _, _ = select.select([self.read_fd], [], [], left)
            if ready:
                chunk = os.read(self.read_fd, 1 << 20)
                if not chunk:
                    raise BrowserError(f"{method}: the browser closed the pipe")
                self._buf += chunk


def screenshot(
    url: str,
    out: str | Path,
    *,
    wait_s: float = 20.0,
    width: int = 1600,
    height: int = 1000,
    browser: str | None = None,
    log: str | Path | None = None,
    until: Callable[[bytes], bool] | None = None,
    timeout_s: float = 120.0,
    poll_s: float = 3.0,
) -> Path:
    """Open ``url`` in headless Chromium, wait ``wait_s`` seconds, save a PNG; returns it.

    With ``until``, capture again every ``poll_s`` seconds until ``until(png_bytes)`` holds
    or ``timeout_s`` (from the start) passes, and save the last capture: the viewer can
    take long to load on a busy machine. The browser runs as our child with a fresh
    profile and is stopped (by pid) before returning, whatever happens.
    """
    exe = browser or find_browser()
    if exe is None:
        raise BrowserError(
            "no headless Chromium found (apt-get install -y chromium-headless-shell)"
        )
    profile = tempfile.mkdtemp(prefix="rallypoint-chromium-")
    to_browser_r, to_browser_w = os.pipe()
    from_browser_r, from_browser_w = os.pipe()

    def wire_fds() -> None:  # in the child, before exec: its fd 3 reads, fd 4 writes
        r, w = os.dup(to_browser_r), os.dup(from_browser_w)
        os.dup2(r, 3)
        os.dup2(w, 4)

    argv = [
        exe,
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--disable-dev-shm-usage",
        f"--user-data-dir={profile}",
        f"--window-size={width},{height}",
        "--remote-debugging-pipe",
        "about:blank",
    ]
    sink = open(log, "ab") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=sink,
        stderr=subprocess.STDOUT,
        preexec_fn=wire_fds,  # fd plumbing only, no locks taken
        close_fds=False,
    )
    os.close(to_browser_r)
    os.close(from_browser_w)
    pipe = _Pipe(proc, to_browser_w, from_browser_r)
    try:
        target = pipe.call("Target.createTarget", {"url": url})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        pipe.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session=session,
        )
        t0 = time.monotonic()
        time.sleep(wait_s)
        while True:
            reply = pipe.call(
                "Page.captureScreenshot", {"format": "png"}, session=session, timeout=90
            )
            png = base64.b64decode(reply["data"])
            if until is None or until(png) or time.monotonic() - t0 + poll_s > timeout_s:
                break
            time.sleep(poll_s)
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(png)
        with contextlib.suppress(BrowserError, OSError):
            pipe.call("Browser.close", timeout=5)
        return path
    finally:
        for fd in (to_browser_w, from_browser_r):
            with contextlib.suppress(OSError):
                os.close(fd)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if log is not None and sink is not subprocess.DEVNULL:
            sink.close()  # type: ignore[union-attr]
        shutil.rmtree(profile, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Command line: URL OUT [--wait S]."""
    p = argparse.ArgumentParser(prog="python -m rallypoint.dashboard.screenshot")
    p.add_argument("url")
    p.add_argument("out")
    p.add_argument("--wait", type=float, default=20.0, help="seconds to let the viewer load")
    p.add_argument("--width", type=int, default=1600)
    p.add_argument("--height", type=int, default=1000)
    args = p.parse_args(argv)
    try:
        path = screenshot(
            args.url, args.out, wait_s=args.wait, width=args.width, height=args.height
        )
    except BrowserError as exc:
        print(f"screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
