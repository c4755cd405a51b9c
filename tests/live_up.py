"""`rallypoint up` in the background: the one test helper for it, status lines read as they come.

Every test that acts on a running fleet (kill vehicle 3 after the start, forge a command,
Ctrl-C it, look at a dashboard still serving) starts `up` here, with :class:`LiveUp` or
:func:`start_up` (the same, with ``--quiet``). Status lines (``started vehicle-3 (pid 123)``,
``all 6 processes ready ...: start``, ``vehicle-3 killed by SIGKILL ...``) give the pids and
the moments.

`up`'s stdout and stderr go to files in the test's folder (``up.stdout``, ``up.stderr``),
never to pipes: a pipe nobody reads can fill and block the launcher, and one left open is a
ResourceWarning at garbage collection, in whichever later test that happens. The test keeps
no file open either (the child has its own copies). An `up` the test did not stop is stopped
by pid and reaped after the test (:func:`close_all`, called by a conftest fixture).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tests.fleet_run import FleetRun, config, pid_alive

#: every LiveUp not closed yet (close_all stops them after each test)
_live: list[LiveUp] = []


class LiveUp:
    """One background ``up``; always stopped (by pid) and reaped by :meth:`close`."""

    def __init__(
        self,
        tmp: Path,
        scenario: str,
        *args: str,
        quiet: bool = False,
        env: Mapping[str, str] | None = None,
    ) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.runs = tmp / "runs"
        self.out_path = tmp / "up.stdout"
        self.err_path = tmp / "up.stderr"
        cmd = [sys.executable, "-m", "rallypoint.cli.main", "up", config(scenario)]
        cmd += ["--runs", str(self.runs), *(["--quiet"] if quiet else []), *args]
        with self.out_path.open("wb") as out, self.err_path.open("wb") as err:
            self.proc = subprocess.Popen(
                cmd, stdout=out, stderr=err, cwd=tmp, env=dict(env) if env is not None else None
            )
        _live.append(self)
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

    def communicate(self, timeout: float) -> tuple[str, str]:
        """Wait for ``up`` to exit (``subprocess.TimeoutExpired`` if it does not); its stdout
        and stderr, like ``Popen.communicate``."""
        self.proc.wait(timeout=timeout)
        self.stdout = self.out_path.read_text()
        return self.stdout, self.err_path.read_text()

    def finish(self, timeout: float) -> FleetRun:
        """Wait for ``up`` to exit; its summary."""
        out, err = self.communicate(timeout)
        dirs = [d for d in self.runs.iterdir() if d.is_dir()]
        summary: dict[str, Any] = json.loads((dirs[0] / "summary.json").read_text())
        return FleetRun(self.proc.returncode, out, err, dirs[0], summary)

    def close(self) -> None:
        """Stop ``up`` if it still runs (SIGINT, then SIGKILL after 15 s; by pid) and reap it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self in _live:
            _live.remove(self)


def start_up(tmp: Path, scenario: str, *args: str) -> LiveUp:
    """`up SCENARIO --runs TMP/runs --quiet ARGS...` in the background."""
    return LiveUp(tmp, scenario, *args, quiet=True)


def close_all() -> None:
    """Stop and reap every background ``up`` a test left running (a conftest fixture)."""
    while _live:
        _live[-1].close()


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
