"""`rallypoint up` in the background with its status lines read as they come (test helper).

The supervision tests need to act on a running fleet (kill vehicle 3 after the start) and
to know when the launcher noticed. Status lines (``started vehicle-3 (pid 123)``, ``all 6
processes ready ...: start``, ``vehicle-3 killed by SIGKILL ...``) say both.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tests.fleet_run import FleetRun, config, pid_alive


class LiveUp:
    """One background ``up``; always stopped (by pid) and reaped by :meth:`close`."""

    def __init__(self, tmp: Path, scenario: str, *args: str) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.runs = tmp / "runs"
        self.err_path = tmp / "up.stderr"
        cmd = [sys.executable, "-m", "rallypoint.cli.main", "up", config(scenario)]
        cmd += ["--runs", str(self.runs), *args]
        self._err = self.err_path.open("w")
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=self._err, text=True, cwd=tmp
        )
        self.stdout = ""

    def lines(self) -> list[str]:
        return self.err_path.read_text().splitlines()

    def wait_line(self, pattern: str, timeout: float) -> re.Match[str]:
        """The first status line matching ``pattern`` (waits for it)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines():
                m = rx.search(line)
                if m:
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no line /{pattern}/ within {timeout} s:\n" + "\n".join(self.lines()))

    def pid(self, name: str) -> int:
        """The pid of the newest ``started <name> (pid N)``."""
        pids = [
            int(m) for m in re.findall(rf"started {name} \(pid (\d+)\)", "\n".join(self.lines()))
        ]
        assert pids, f"{name} was not started:\n" + "\n".join(self.lines())
        return pids[-1]

    def started(self, timeout: float = 90.0) -> float:
        """Wait for the run's start; returns the monotonic time the line was seen."""
        self.wait_line(r"processes ready after .*: start$", timeout)
        return time.monotonic()

    def finish(self, timeout: float) -> FleetRun:
        """Wait for ``up`` to exit; its summary."""
        out, _ = self.proc.communicate(timeout=timeout)
        self.stdout = out
        dirs = [d for d in self.runs.iterdir() if d.is_dir()]
        summary: dict[str, Any] = json.loads((dirs[0] / "summary.json").read_text())
        return FleetRun(self.proc.returncode, out, self.err_path.read_text(), dirs[0], summary)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:  # a pipe left open is a ResourceWarning later on
            self.proc.stdout.close()
        self._err.close()


def children_gone(pids: list[int], timeout: float) -> list[int]:
    """Wait up to ``timeout`` for every pid to be gone; the ones still alive."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = [p for p in pids if pid_alive(p)]
        if not alive:
            return []
        time.sleep(0.05)
    return [p for p in pids if pid_alive(p)]


def kill(pid: int, sig: signal.Signals = signal.SIGKILL) -> None:
    """Signal one pid (never by name)."""
    os.kill(pid, sig)
