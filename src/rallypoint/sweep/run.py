"""The runs of a sweep as child processes: the runner protocol and ``rallypoint up``.

:class:`Runner` starts runs and stops them; each started run is a :class:`RunHandle` the
sweep polls. The runner is a protocol: the tests drive the sweep with a fake one. The real
one, :class:`UpRunner`, starts every run as ``rallypoint up`` in a subprocess with its own
``--fleet`` name and runs folder, and stops children by pid
(:func:`rallypoint.fleet.procs.stop_all`: SIGINT, then SIGTERM, then SIGKILL, one pid at
a time, never a group).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from rallypoint.fleet.procs import stop_all
from rallypoint.sweep.grid import RunSpec, format_delay
from rallypoint.sweep.results import RunOutcome

__all__ = ["RunHandle", "Runner", "UpRunner", "last_log_line"]


class RunHandle(Protocol):
    """A started run."""

    def poll(self) -> RunOutcome | None:
        """The outcome once the run finished, else None. Never blocks for long."""


class Runner(Protocol):
    """Starts runs and stops them."""

    def start(self, spec: RunSpec) -> RunHandle:
        """Start one run; return at once."""

    def stop(self, handles: Sequence[RunHandle]) -> None:
        """Stop every run in ``handles`` (Ctrl-C, abort); return when they are gone."""


def last_log_line(path: Path, limit: int = 300) -> str | None:
    """The last line of a child's log that mentions an error, else its last line."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines()]
    except OSError:
        return None
    lines = [ln for ln in lines if ln]
    for ln in reversed(lines):
        if "error" in ln.lower():
            return ln[:limit]
    return lines[-1][:limit] if lines else None


class _UpHandle:
    def __init__(
        self, spec: RunSpec, proc: subprocess.Popen[bytes], runs: Path, log: Path, timeout: float
    ) -> None:
        self.spec = spec
        self.proc = proc
        self.runs = runs
        self.log = log
        self.started = time.monotonic()
        self.timeout = timeout
        self.stopped = False  # we signalled it (Ctrl-C / abort / timeout)
        self.timed_out = False

    def poll(self) -> RunOutcome | None:
        code = self.proc.poll()
        wall = time.monotonic() - self.started
        if code is None:
            if wall <= self.timeout:
                return None
            self.timed_out = self.stopped = True
            stop_all([self.proc], grace_s=UpRunner.GRACE_S)
            code = self.proc.returncode if self.proc.returncode is not None else -9
        run_dir, summary = self._summary()
        interrupted = self.stopped and not self.timed_out
        if summary is not None and summary.get("interrupted") and not self.timed_out:
            interrupted = True
        error: str | None = None
        if self.timed_out:
            error = f"timed out after {self.timeout:g} s"
        elif summary is None or code == 2:
            error = last_log_line(self.log) or f"rallypoint up exited {code}"
        return RunOutcome(code, summary, run_dir, error, interrupted, wall)

    def _summary(self) -> tuple[Path | None, dict[str, Any] | None]:
        dirs = sorted(p for p in self.runs.glob("*/") if p.is_dir()) if self.runs.exists() else []
        for d in reversed(dirs):
            path = d / "summary.json"
            if path.exists():
                try:
                    doc = json.loads(path.read_text())
                except (OSError, ValueError):
                    return d, None
                return d, doc if isinstance(doc, dict) else None
        return (dirs[-1] if dirs else None), None


class UpRunner:
    """Each run is ``rallypoint up CONFIG --clock C --loss P --delay D --jitter J --seed S
    --runs ROOT/<tag> --fleet <unique> --quiet [--no-dashboard] [--duration T]
    [--staleness P]`` in a subprocess, its stdout and stderr in ``ROOT/<tag>/up.log``
    (``--staleness`` only when the policy is swept: otherwise the scenario's stands).

    ``env`` is added to the children's environment.
    """

    GRACE_S = 10.0  # per escalation step: `up` itself stops its fleet on SIGINT/SIGTERM

    def __init__(
        self,
        config: str,
        root: Path,
        *,
        clock: str = "lockstep",
        duration: float | None = None,
        jitter_s: float = 0.0,
        no_dashboard: bool = True,
        timeout_s: float = 600.0,
        env: dict[str, str] | None = None,
        extra_args: Sequence[str] = (),
    ) -> None:
        self.config = config
        self.root = root
        self.clock = clock
        self.duration = duration
        self.jitter_s = jitter_s
        self.no_dashboard = no_dashboard
        self.timeout_s = timeout_s
        self.env = {**os.environ, **env} if env else None
        self.extra_args = tuple(extra_args)
        self.token = uuid.uuid4().hex[:8]
        self.started: list[_UpHandle] = []  # every run started, so stop() misses none

    def command(self, spec: RunSpec, runs: Path) -> list[str]:
        """The `up` command line of one run."""
        cmd = [
            sys.executable,
            "-m",
            "rallypoint.cli.main",
            "up",
            self.config,
            "--clock",
            self.clock,
            "--loss",
            f"{spec.loss:.12g}",
            "--delay",
            format_delay(spec.delay_s),
            "--jitter",
            format_delay(self.jitter_s),
            "--seed",
            str(spec.seed),
            "--runs",
            str(runs),
            "--fleet",
            f"sweep-{self.token}-{spec.index}",
            "--quiet",
        ]
        if self.no_dashboard:
            cmd.append("--no-dashboard")
        if self.duration is not None:
            cmd += ["--duration", f"{self.duration:.12g}"]
        if spec.policy is not None:
            cmd += ["--staleness", spec.policy]
        return cmd + list(self.extra_args)

    def start(self, spec: RunSpec) -> RunHandle:
        runs = self.root / spec.tag
        runs.mkdir(parents=True, exist_ok=True)
        log = runs / "up.log"
        with log.open("wb") as fh:
            proc = subprocess.Popen(
                self.command(spec, runs),
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=self.env,
            )
        handle = _UpHandle(spec, proc, runs, log, self.timeout_s)
        self.started.append(handle)
        return handle

    def stop(self, handles: Sequence[RunHandle]) -> None:
        """Stop ``handles`` and any other run of this runner still going, by pid."""
        live = {id(h): h for h in [*handles, *self.started] if isinstance(h, _UpHandle)}
        procs = []
        for h in live.values():
            if h.proc.poll() is None:
                h.stopped = True
                procs.append(h.proc)
        stop_all(procs, grace_s=self.GRACE_S)
