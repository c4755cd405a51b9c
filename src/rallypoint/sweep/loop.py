"""The sweep itself: run every run of the grid, a few at once, and say how it ended.

Up to ``jobs`` runs go at once. Everything that touches processes happens in the calling
thread (a poll loop, no worker threads), so a Ctrl-C lands in one place and every child is
stopped by its pid through the runner (:mod:`rallypoint.sweep.run`).

After every finished run ``sweep.csv`` and ``sweep.json`` are rewritten atomically
(:mod:`rallypoint.sweep.outputs`), so an interrupted sweep keeps every run that
finished. The runner is a protocol: the tests drive the same loop with a fake one.

With a :class:`~rallypoint.sweep.prediction.SweepModel` the stop distribution of every
random cell is predicted before the first run starts (so it competes with no realtime
fleet for the CPU), each run is judged against its cell's 90 % interval as it finishes,
and at the end a run that did not converge is told apart (:func:`judge`): diverged (its
delay beyond the policy's margin), not settled in time (settling under its delay longer
than the duration), or not converged.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from rallypoint.model.errors import RallypointError
from rallypoint.sweep.grid import RunSpec, SweepMeta, format_delay
from rallypoint.sweep.margin import Margin, MarginSource
from rallypoint.sweep.outputs import grid_order, write_outputs
from rallypoint.sweep.prediction import SweepModel
from rallypoint.sweep.progress import Progress
from rallypoint.sweep.results import (
    DIVERGED,
    Calibration,
    CellStats,
    RunOutcome,
    RunRecord,
    aggregate,
    calibration,
    record_from_outcome,
)
from rallypoint.sweep.run import RunHandle, Runner

__all__ = ["SweepAbortError", "SweepResult", "judge", "run_sweep", "spec_of"]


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
    #: the share of runs inside their predicted 90 % interval (all policies)
    calibration: Calibration | None = None


class SweepAbortError(RallypointError):
    """`up` rejected its input (exit 2): every other run would too."""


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
    model: SweepModel | None = None,
) -> SweepResult:
    """Run the grid with up to ``meta.jobs`` runs at once; files are rewritten as runs finish.

    Ctrl-C (KeyboardInterrupt in this thread) stops every running child by pid, keeps the
    finished runs, and returns with ``interrupted=True``. A run that `up` rejects as bad
    input (exit 2) stops the sweep the same way with ``abort_error`` set. ``model``: the
    predictions every run is judged against (module docstring).
    """
    t0 = time.monotonic()
    specs = meta.specs()
    per_cell = len(meta.seeds)
    cell_left = {s.cell: per_cell for s in specs}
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
            model=model,
        )

    def record(spec: RunSpec, out: RunOutcome) -> RunRecord:
        stop = model.stop(spec) if model is not None else None
        return record_from_outcome(spec, out, out_dir, default_policy=meta.staleness, stop=stop)

    def cells_done() -> int:
        return sum(1 for v in cell_left.values() if v == 0)

    try:
        flush()
        if model is not None:
            _predict(model, progress)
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
                    policy = f" staleness={spec.policy}" if spec.policy is not None else ""
                    abort = (
                        f"rallypoint up rejected the run{policy} loss={spec.loss:g} delay="
                        f"{format_delay(spec.delay_s)} seed={spec.seed}: "
                        f"{out.error or 'exit 2'}"
                    )
                    raise SweepAbortError(abort)
                if out.interrupted:
                    raise KeyboardInterrupt
                rec = record(spec, out)
                records.append(rec)
                cell_left[spec.cell] -= 1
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
                    records.append(record(spec, out))
                    cell_left[spec.cell] -= 1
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
    if model is not None:
        # After a Ctrl-C only what needs no eigenproblem (the margin): stop promptly.
        records[:] = [judge(r, meta, model, margin, settle=not interrupted) for r in records]
    flush(complete=complete)
    cells = aggregate(records, meta.losses, meta.delays_s, meta.policy_axis)
    return SweepResult(
        records=sorted(records, key=lambda r: grid_order(meta, r)),
        cells=cells,
        margin=margin,
        complete=complete,
        interrupted=interrupted,
        wall_time_s=time.monotonic() - t0,
        abort_error=abort,
        calibration=calibration(records),
    )


def _predict(model: SweepModel, progress: TextIO | None) -> None:
    """The model's stop distributions, saying so on ``progress``."""
    if model.samples == 0:
        return
    if progress is not None:
        progress.write(
            f"predicting the stop distribution of every random cell ({model.samples} "
            "lockstep runs each) ...\n"
        )
        progress.flush()
    got = model.predict()
    if progress is not None:
        progress.write(f"predicted {got} cell{'s' if got != 1 else ''} in {model.seconds:.1f} s\n")
        progress.flush()


def spec_of(meta: SweepMeta, rec: RunRecord) -> RunSpec:
    """A run's spec back from its row (enough to find its cell's scenario)."""
    li, di = meta.losses.index(rec.loss), meta.delays_s.index(rec.delay_s)
    swept = meta.policies is not None
    pi = meta.policy_axis.index(rec.staleness) if rec.staleness in meta.policy_axis else 0
    policy = rec.staleness if swept else None
    return RunSpec(0, rec.loss, rec.delay_s, rec.seed, li, di, policy, pi)


def judge(
    rec: RunRecord,
    meta: SweepMeta,
    model: SweepModel,
    margin: Margin | None,
    *,
    settle: bool = True,
) -> RunRecord:
    """A finished run told apart by the model, once the delay margin is known.

    Beyond its policy's delay margin there is no stop point to predict (the run is not
    judged against an interval, ``stop_in_interval`` None) and a run that did not converge
    "diverged"; within it, a run that did not converge is "not settled in time" when the
    settling estimate under its delay exceeds the duration (the model's :class:`Settling
    <rallypoint.sweep.prediction.Settling>`), else it stays "not converged" (as it does
    without ``settle``: the estimate is not computed).
    """
    unconverged = not rec.converged and rec.status == "not converged"
    if rec.status == "failed" or not (unconverged or rec.stop_in_interval is not None):
        return rec  # nothing to tell apart
    try:
        spec = spec_of(meta, rec)
        periods = model.delay_periods(spec)
        own = margin.for_policy(rec.staleness).periods if margin is not None else None
        changes: dict[str, Any] = {}
        beyond = own is not None and periods > own
        if beyond and rec.stop_in_interval is not None:
            changes["stop_in_interval"] = None
        if unconverged:
            if beyond:
                changes["status"] = DIVERGED
                changes["status_reason"] = (
                    f"beyond the delay margin: {periods} periods > {own} ({rec.staleness})"
                )
            elif settle:
                settling = model.settling(spec)
                verdict = settling.verdict() if settling is not None else None
                if settling is not None:
                    changes["settling_estimate_s"] = settling.settling_s
                if verdict is not None:
                    changes["status"], changes["status_reason"] = verdict
    except (RallypointError, ValueError):
        return rec
    return replace(rec, **changes) if changes else rec
