"""The grid behind `rallypoint sweep`: parse the axes, run every cell, aggregate, write files.

A *cell* is one (loss, delay) point of the grid; a *run* is one cell at one seed, i.e. one
real fleet started as ``rallypoint up`` in a subprocess with its own ``--fleet`` name and its
own runs folder. Up to ``jobs`` runs go at once. Everything that touches processes happens
in the calling thread (a poll loop, no worker threads), so a Ctrl-C lands in one place and
every child is stopped by its pid (:func:`rallypoint.runtime.procs.stop_all`: SIGINT, then
SIGTERM, then SIGKILL, one pid at a time, never a group).

After every finished run ``sweep.csv`` and ``sweep.json`` are rewritten atomically, so an
interrupted sweep keeps every run that finished. The runner is a protocol: the tests drive
the same loop with a fake one.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol, TextIO

from rallypoint.report.summary import json_safe, write_json
from rallypoint.runtime.procs import stop_all

__all__ = [
    "CSV_COLUMNS",
    "CellStats",
    "DesignProbe",
    "FixedMargin",
    "Margin",
    "Progress",
    "RunOutcome",
    "RunRecord",
    "RunSpec",
    "SweepAbortError",
    "SweepMeta",
    "SweepResult",
    "UpRunner",
    "aggregate",
    "expand_grid",
    "format_delay",
    "parse_delay",
    "parse_delays",
    "parse_losses",
    "record_from_outcome",
    "run_sweep",
]

# ---------------------------------------------------------------- parsing the axes

_DURATION = re.compile(r"^\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us|µs)?\s*$")
_UNIT_SECONDS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, None: 1.0}


def parse_delay(text: str) -> float:
    """Seconds >= 0 from ``"20ms"``, ``"0.05s"``, ``"250us"`` or a bare number of seconds.

    Raises ``ValueError`` with a one-line message otherwise.
    """
    match = _DURATION.match(text)
    seconds = float(match.group(1)) * _UNIT_SECONDS[match.group(2)] if match else math.nan
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"expected a delay >= 0 like 0, 20ms, 0.05s or 250us, got {text!r}")
    return seconds


def _items(text: str, what: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise ValueError(f"expected a comma-separated list of {what}, got {text!r}")
    return items


def _sorted_unique(values: list[float], what: str, text: str) -> list[float]:
    if len(set(values)) != len(values):
        raise ValueError(f"{what} list {text!r} has a repeated value")
    return sorted(values)


def parse_losses(text: str) -> list[float]:
    """``"0,0.1,0.3"`` as sorted loss probabilities, each in [0, 1); ``ValueError`` if not."""
    out: list[float] = []
    for item in _items(text, "loss probabilities in [0, 1)"):
        try:
            val = float(item)
        except ValueError:
            raise ValueError(f"expected a loss probability in [0, 1), got {item!r}") from None
        if not (0.0 <= val < 1.0):
            raise ValueError(f"expected a loss probability in [0, 1), got {item!r}")
        out.append(val)
    return _sorted_unique(out, "loss", text)


def parse_delays(text: str) -> list[float]:
    """``"0,20ms,0.05s"`` as sorted delays in seconds; ``ValueError`` if not."""
    out = [parse_delay(item) for item in _items(text, "delays like 0, 20ms or 0.05s")]
    return _sorted_unique(out, "delay", text)


def format_delay(seconds: float) -> str:
    """A delay for a command line or a label: ``"0"``, ``"20ms"``, ``"1.5s"``."""
    if seconds == 0:
        return "0"
    if seconds < 1.0:
        return f"{seconds * 1e3:.6g}ms"
    return f"{seconds:.9g}s"


# ---------------------------------------------------------------- the grid


@dataclass(frozen=True)
class RunSpec:
    """One run: a grid cell at one seed. ``cell`` indexes (loss, delay) in the grid."""

    index: int
    loss: float
    delay_s: float
    seed: int
    loss_index: int
    delay_index: int

    @property
    def tag(self) -> str:
        """A file-name-safe name, unique within the sweep."""
        return f"loss{self.loss:g}_delay{format_delay(self.delay_s)}_seed{self.seed}"


def expand_grid(
    losses: Sequence[float], delays_s: Sequence[float], seeds: Sequence[int]
) -> list[RunSpec]:
    """Every (loss, delay, seed), cell by cell (loss outer, delay inner), seeds innermost."""
    specs: list[RunSpec] = []
    for li, loss in enumerate(losses):
        for di, delay in enumerate(delays_s):
            for seed in seeds:
                specs.append(RunSpec(len(specs), loss, delay, seed, li, di))
    return specs


# ---------------------------------------------------------------- one run's outcome


@dataclass
class RunOutcome:
    """What a runner reports for a finished run."""

    exit_code: int
    summary: dict[str, Any] | None = None
    run_dir: Path | None = None
    error: str | None = None
    interrupted: bool = False
    wall_s: float = 0.0


@dataclass
class RunRecord:
    """One row of sweep.csv: a finished run, the numbers the sweep reports about it."""

    loss: float
    delay_s: float
    seed: int
    status: str  # "converged", "not converged" or "failed" (no summary)
    converged: bool
    settling_time: float | None
    final_spread: float | None
    stop_error: float | None
    measured_loss: float | None
    mean_delay_s: float | None
    sent: int | None
    delivered: int | None
    dropped: int | None
    exit_code: int
    wall_s: float
    run_dir: str | None
    error: str | None = None


CSV_COLUMNS = tuple(f.name for f in fields(RunRecord))


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x) if math.isfinite(x) else None


def _int(x: Any) -> int | None:
    return int(x) if isinstance(x, int) and not isinstance(x, bool) else None


def record_from_outcome(spec: RunSpec, out: RunOutcome, root: Path | None = None) -> RunRecord:
    """The row for a finished run; ``run_dir`` relative to ``root`` when it is inside it."""
    s = out.summary or {}
    net = s.get("network")
    totals: dict[str, Any] = {}
    if isinstance(net, dict) and isinstance(net.get("totals"), dict):
        totals = net["totals"]
    converged = bool(s.get("converged")) if out.summary is not None else False
    status = "converged" if converged else "not converged"
    if out.summary is None:
        status = "failed"
    run_dir: str | None = None
    if out.run_dir is not None:
        try:
            run_dir = str(out.run_dir.relative_to(root)) if root is not None else str(out.run_dir)
        except ValueError:
            run_dir = str(out.run_dir)
    return RunRecord(
        loss=spec.loss,
        delay_s=spec.delay_s,
        seed=spec.seed,
        status=status,
        converged=converged,
        settling_time=_num(s.get("settling_time")),
        final_spread=_num(s.get("final_spread")),
        stop_error=_num(s.get("stop_error")),
        measured_loss=_num(totals.get("measured_loss")),
        mean_delay_s=_num(totals.get("mean_delay_s")),
        sent=_int(totals.get("sent")),
        delivered=_int(totals.get("delivered")),
        dropped=_int(totals.get("dropped")),
        exit_code=out.exit_code,
        wall_s=round(out.wall_s, 3),
        run_dir=run_dir,
        error=out.error,
    )


# ---------------------------------------------------------------- aggregates over seeds


@dataclass
class CellStats:
    """One grid cell over its seeds (only runs that finished count)."""

    loss: float
    delay_s: float
    runs: int
    converged: int
    failed: int
    converged_fraction: float | None
    settling_time_mean: float | None
    settling_time_max: float | None
    final_spread_mean: float | None
    final_spread_max: float | None
    stop_error_abs_mean: float | None
    stop_error_abs_max: float | None
    measured_loss_mean: float | None
    mean_delay_s_mean: float | None
    seeds: list[int] = field(default_factory=list)


def _mean(xs: Iterable[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return sum(vals) / len(vals) if vals else None


def _max(xs: Iterable[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return max(vals) if vals else None


def aggregate(
    records: Iterable[RunRecord], losses: Sequence[float], delays_s: Sequence[float]
) -> list[CellStats]:
    """Per-cell statistics, every cell of the grid (loss outer, delay inner), even empty ones.

    Settling time is averaged over the converged runs only (a run that never settles has
    none); the other means are over every run of the cell that produced a summary.
    """
    by_cell: dict[tuple[float, float], list[RunRecord]] = {}
    for rec in records:
        by_cell.setdefault((rec.loss, rec.delay_s), []).append(rec)
    out: list[CellStats] = []
    for loss in losses:
        for delay in delays_s:
            recs = sorted(by_cell.get((loss, delay), []), key=lambda r: r.seed)
            ok = [r for r in recs if r.status != "failed"]
            conv = [r for r in recs if r.converged]
            stop = [abs(r.stop_error) if r.stop_error is not None else None for r in ok]
            out.append(
                CellStats(
                    loss=loss,
                    delay_s=delay,
                    runs=len(recs),
                    converged=len(conv),
                    failed=len(recs) - len(ok),
                    converged_fraction=len(conv) / len(recs) if recs else None,
                    settling_time_mean=_mean(r.settling_time for r in conv),
                    settling_time_max=_max(r.settling_time for r in conv),
                    final_spread_mean=_mean(r.final_spread for r in ok),
                    final_spread_max=_max(r.final_spread for r in ok),
                    stop_error_abs_mean=_mean(stop),
                    stop_error_abs_max=_max(stop),
                    measured_loss_mean=_mean(r.measured_loss for r in ok),
                    mean_delay_s_mean=_mean(r.mean_delay_s for r in ok),
                    seeds=[r.seed for r in recs],
                )
            )
    return out


# ---------------------------------------------------------------- the predicted delay margin


@dataclass(frozen=True)
class Margin:
    """The predicted delay margin (hold-last) of ``rallypoint design``."""

    periods: int | None
    sample_period: float | None
    error: str | None = None

    @property
    def seconds(self) -> float | None:
        """periods × T_s, or None if either is unknown."""
        if self.periods is None or self.sample_period is None:
            return None
        return self.periods * self.sample_period


class MarginSource(Protocol):
    """Where the margin comes from (a `design` subprocess, or a constant in tests)."""

    def poll(self) -> Margin | None:
        """The margin once known, else None."""

    def stop(self) -> None:
        """Give up (Ctrl-C): stop whatever is computing it."""


@dataclass
class FixedMargin:
    """A margin known up front."""

    margin: Margin

    def poll(self) -> Margin | None:
        return self.margin

    def stop(self) -> None:
        pass


class DesignProbe:
    """``rallypoint design CONFIG --json`` in a subprocess, read when it finishes."""

    def __init__(self, config: str, log_dir: Path, env: dict[str, str] | None = None) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self._out_path = log_dir / "design.json"
        self._err_path = log_dir / "design.log"
        with self._out_path.open("wb") as out, self._err_path.open("wb") as err:
            self.proc: subprocess.Popen[bytes] = subprocess.Popen(
                [sys.executable, "-m", "rallypoint.cli.main", "design", config, "--json"],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                env=env,
            )
        self._result: Margin | None = None

    def poll(self) -> Margin | None:
        if self._result is not None:
            return self._result
        code = self.proc.poll()
        if code is None:
            return None
        if code != 0:
            self._result = Margin(None, None, error=_last_line(self._err_path) or f"exit {code}")
            return self._result
        try:
            doc = json.loads(self._out_path.read_text())
        except (OSError, ValueError) as exc:
            self._result = Margin(None, None, error=f"unreadable design JSON: {exc}")
            return self._result
        periods = doc.get("delay_margin_periods")
        self._result = Margin(
            periods=periods if isinstance(periods, int) and not isinstance(periods, bool) else None,
            sample_period=_num(doc.get("sample_period")),
        )
        return self._result

    def stop(self) -> None:
        stop_all([self.proc], grace_s=2.0)


# ---------------------------------------------------------------- runners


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


def _last_line(path: Path, limit: int = 300) -> str | None:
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
            error = _last_line(self.log) or f"rallypoint up exited {code}"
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
    --runs ROOT/<tag> --fleet <unique> --quiet [--no-dashboard] [--duration T]`` in a
    subprocess, its stdout and stderr in ``ROOT/<tag>/up.log``.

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


def up_supports(flag: str) -> bool:
    """Whether this installation's ``rallypoint up`` has ``flag`` (e.g. ``--no-dashboard``)."""
    import argparse

    from rallypoint.cli import up_cmd

    parser = argparse.ArgumentParser(prog="rallypoint")
    sub = parser.add_subparsers()
    up_cmd.add_parser(sub)
    return any(flag in a.option_strings for a in sub.choices["up"]._actions)


# ---------------------------------------------------------------- progress


class Progress:
    """A one-line bar over cells on ``stream``: ``[#####.....] 7/16 cells, 2 running, 0:42``.

    On a terminal the line is redrawn in place (``\\r``); otherwise a line is written only
    when a run finishes, so logs stay short.
    """

    def __init__(self, stream: TextIO | None, cells: int, runs: int, width: int = 30) -> None:
        self.stream = stream
        self.cells = cells
        self.runs = runs
        self.width = width
        self.t0 = time.monotonic()
        self._last = ""
        self._last_done = -1
        isatty = getattr(stream, "isatty", None)
        self.tty = bool(isatty()) if callable(isatty) else False

    def line(self, cells_done: int, runs_done: int, running: int) -> str:
        """The bar's text (no line ending)."""
        filled = round(self.width * cells_done / self.cells) if self.cells else self.width
        bar = "#" * filled + "." * (self.width - filled)
        secs = int(time.monotonic() - self.t0)
        text = f"[{bar}] {cells_done}/{self.cells} cells"
        if self.runs != self.cells:
            text += f", {runs_done}/{self.runs} runs"
        return f"{text}, {running} running, {secs // 60}:{secs % 60:02d}"

    def update(self, cells_done: int, runs_done: int, running: int) -> None:
        """Redraw (terminal) or append a line if a run finished since the last one."""
        if self.stream is None:
            return
        text = self.line(cells_done, runs_done, running)
        if self.tty:
            if text != self._last:
                self.stream.write("\r" + text.ljust(len(self._last)))
                self.stream.flush()
        elif runs_done != self._last_done:
            self.stream.write(text + "\n")
            self.stream.flush()
        self._last = text
        self._last_done = runs_done

    def close(self) -> None:
        """End the bar's line (terminal)."""
        if self.stream is not None and self.tty and self._last:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------- the sweep


@dataclass
class SweepMeta:
    """What the sweep was: written at the top of sweep.json."""

    scenario: str
    config: str
    clock: str
    duration: float | None
    losses: list[float]
    delays_s: list[float]
    seeds: list[int]
    jitter_s: float
    jobs: int
    sample_period: float | None = None


@dataclass
class SweepResult:
    """How a sweep ended."""

    records: list[RunRecord]
    cells: list[CellStats]
    margin: Margin | None
    complete: bool
    interrupted: bool
    wall_time_s: float
    abort_error: str | None = None


class SweepAbortError(Exception):
    """`up` rejected its input (exit 2): every other run would too."""


def _csv_text(records: Sequence[RunRecord]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for rec in records:
        row = asdict(rec)
        writer.writerow(["" if row[c] is None else _csv_cell(row[c]) for c in CSV_COLUMNS])
    return buf.getvalue()


def _csv_cell(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        return repr(x) if math.isfinite(x) else ""
    return str(x)


def write_outputs(
    out_dir: Path,
    meta: SweepMeta,
    records: Sequence[RunRecord],
    margin: Margin | None,
    *,
    complete: bool,
    interrupted: bool,
    wall_time_s: float,
    error: str | None = None,
) -> list[CellStats]:
    """(Re)write sweep.csv (one row per finished run, grid order) and sweep.json."""
    ordered = sorted(
        records,
        key=lambda r: (meta.losses.index(r.loss), meta.delays_s.index(r.delay_s), r.seed),
    )
    cells = aggregate(ordered, meta.losses, meta.delays_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / "sweep.csv.tmp"
    tmp.write_text(_csv_text(ordered))
    tmp.replace(out_dir / "sweep.csv")
    doc: dict[str, Any] = {
        **asdict(meta),
        "delay_margin_periods": margin.periods if margin else None,
        "delay_margin_s": margin.seconds if margin else None,
        "delay_margin_error": margin.error if margin else None,
        "complete": complete,
        "interrupted": interrupted,
        "error": error,
        "runs_expected": len(meta.losses) * len(meta.delays_s) * len(meta.seeds),
        "runs_finished": len(ordered),
        "wall_time_s": round(wall_time_s, 3),
        "runs": [asdict(r) for r in ordered],
        "cells": [asdict(c) for c in cells],
    }
    write_json(out_dir / "sweep.json", json_safe(doc))
    return cells


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to protect
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_sweep(
    meta: SweepMeta,
    runner: Runner,
    out_dir: Path,
    *,
    margin_source: MarginSource,
    progress: TextIO | None = None,
    poll_s: float = 0.05,
    on_record: Callable[[RunRecord], None] | None = None,
) -> SweepResult:
    """Run the grid with up to ``meta.jobs`` runs at once; files are rewritten as runs finish.

    Ctrl-C (KeyboardInterrupt in this thread) stops every running child by pid, keeps the
    finished runs, and returns with ``interrupted=True``. A run that `up` rejects as bad
    input (exit 2) stops the sweep the same way with ``abort_error`` set.
    """
    t0 = time.monotonic()
    specs = expand_grid(meta.losses, meta.delays_s, meta.seeds)
    per_cell = len(meta.seeds)
    cell_left = {(s.loss_index, s.delay_index): per_cell for s in specs}
    pending = list(reversed(specs))
    running: dict[int, tuple[RunSpec, RunHandle]] = {}
    records: list[RunRecord] = []
    margin: Margin | None = None
    bar = Progress(progress, len(cell_left), len(specs))
    interrupted = False
    abort: str | None = None

    def flush(complete: bool = False) -> None:
        write_outputs(
            out_dir,
            meta,
            records,
            margin,
            complete=complete,
            interrupted=interrupted,
            wall_time_s=time.monotonic() - t0,
            error=abort,
        )

    def cells_done() -> int:
        return sum(1 for v in cell_left.values() if v == 0)

    try:
        flush()
        while pending or running:
            while pending and len(running) < max(1, meta.jobs):
                spec = pending.pop()
                running[spec.index] = (spec, runner.start(spec))
            finished = False
            for idx, (spec, handle) in list(running.items()):
                out = handle.poll()
                if out is None:
                    continue
                del running[idx]
                finished = True
                if out.exit_code == 2 and out.summary is None:
                    abort = (
                        f"rallypoint up rejected the run loss={spec.loss:g} delay="
                        f"{format_delay(spec.delay_s)} seed={spec.seed}: "
                        f"{out.error or 'exit 2'}"
                    )
                    raise SweepAbortError(abort)
                if out.interrupted:
                    raise KeyboardInterrupt
                rec = record_from_outcome(spec, out, out_dir)
                records.append(rec)
                cell_left[(spec.loss_index, spec.delay_index)] -= 1
                if on_record is not None:
                    on_record(rec)
            if margin is None:
                margin = margin_source.poll()
            if finished:
                flush()
            bar.update(cells_done(), len(records), len(running))
            if running and not finished:
                time.sleep(poll_s)
        while margin is None:
            margin = margin_source.poll()
            if margin is None:
                time.sleep(poll_s)
    except (KeyboardInterrupt, SweepAbortError) as exc:
        interrupted = isinstance(exc, KeyboardInterrupt)
        with _sigint_ignored():  # a second Ctrl-C must not cut the cleanup short
            runner.stop([h for _, h in running.values()])
            for spec, handle in list(running.values()):
                # A run that had already finished on its own before the stop is kept.
                out = handle.poll()
                if out is not None and not out.interrupted and out.exit_code != 2:
                    records.append(record_from_outcome(spec, out, out_dir))
                    cell_left[(spec.loss_index, spec.delay_index)] -= 1
            running.clear()
            if margin is None:
                margin = margin_source.poll()
                if margin is None:
                    margin_source.stop()
                    margin = margin_source.poll()
    finally:
        bar.update(cells_done(), len(records), len(running))
        bar.close()
    complete = not interrupted and abort is None
    flush(complete=complete)
    cells = aggregate(records, meta.losses, meta.delays_s)
    return SweepResult(
        records=sorted(
            records,
            key=lambda r: (meta.losses.index(r.loss), meta.delays_s.index(r.delay_s), r.seed),
        ),
        cells=cells,
        margin=margin,
        complete=complete,
        interrupted=interrupted,
        wall_time_s=time.monotonic() - t0,
        abort_error=abort,
    )


# ---------------------------------------------------------------- heatmaps

HEATMAP_FILES = ("heatmap_converged.png", "heatmap_settling.png", "heatmap_stop_error.png")


def write_heatmaps(
    out_dir: Path, meta: SweepMeta, cells: Sequence[CellStats], margin: Margin | None
) -> list[Path]:
    """heatmap_converged.png (fraction converged), heatmap_settling.png (mean settling time
    of the converged runs), heatmap_stop_error.png (mean |stop-point error|), each with the
    predicted delay margin drawn across."""
    import numpy as np

    from rallypoint.report.heatmaps import HeatmapSpec, plot_heatmap, save_figure

    n_loss, n_delay = len(meta.losses), len(meta.delays_s)
    grid: dict[tuple[int, int], CellStats] = {}
    for c in cells:
        grid[(meta.delays_s.index(c.delay_s), meta.losses.index(c.loss))] = c

    def values(get: Callable[[CellStats], float | None]) -> Any:
        arr = np.full((n_delay, n_loss), np.nan)
        for (di, li), c in grid.items():
            v = get(c)
            if v is not None:
                arr[di, li] = v
        return arr

    def cell(di: int, li: int) -> CellStats | None:
        return grid.get((di, li))

    def conv_text(v: float, di: int, li: int) -> str:
        c = cell(di, li)
        return f"{c.converged}/{c.runs}" if c is not None and c.runs else "–"

    def settle_text(v: float, di: int, li: int) -> str:
        c = cell(di, li)
        if c is None or not c.runs:
            return "–"
        return f"{v:.1f} s" if math.isfinite(v) else "no settling"

    def stop_text(v: float, di: int, li: int) -> str:
        return f"{v:.1e}" if math.isfinite(v) else "–"

    seeds = len(meta.seeds)
    subtitle = (
        f"{meta.scenario}, {meta.clock}, "
        f"{'default duration' if meta.duration is None else f'{meta.duration:g} s'}, "
        f"{seeds} seed{'s' if seeds != 1 else ''} per cell"
    )
    specs = [
        HeatmapSpec(
            "fraction of runs that converged",
            "converged fraction",
            values(lambda c: c.converged_fraction),
            conv_text,
            vmin=0.0,
            vmax=1.0,
            cmap="RdYlGn",
        ),
        HeatmapSpec(
            "settling time (mean over converged runs)",
            "settling time [s]",
            values(lambda c: c.settling_time_mean),
            settle_text,
            cmap="viridis_r",
        ),
        HeatmapSpec(
            "stop-point error |reached − predicted| (mean)",
            "|stop error|",
            values(lambda c: c.stop_error_abs_mean),
            stop_text,
            log=True,
            cmap="magma_r",
        ),
    ]
    paths = []
    for name, spec in zip(HEATMAP_FILES, specs, strict=True):
        fig = plot_heatmap(
            spec,
            meta.losses,
            meta.delays_s,
            margin_s=margin.seconds if margin else None,
            margin_periods=margin.periods if margin else None,
            subtitle=subtitle,
        )
        paths.append(save_figure(fig, out_dir / name))
    return paths
