"""What the runs of a sweep report and what the sweep makes of it.

:class:`RunOutcome` is what a runner reports for a finished run; :class:`RunRecord` is its
row of ``sweep.csv`` (:func:`record_from_outcome`), with its cell's predicted stop
distribution and whether the run stopped inside its 90 % interval; :class:`CellStats` are
the per-cell aggregates over seeds (:func:`aggregate`), one per (policy, loss, delay);
:func:`calibration` the share of runs inside their interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from rallypoint.sweep.grid import RunSpec
from rallypoint.sweep.prediction import DIVERGED, NOT_SETTLED, StopPrediction

__all__ = [
    "CSV_COLUMNS",
    "DIVERGED",
    "NOT_SETTLED",
    "Calibration",
    "CellStats",
    "RunOutcome",
    "RunRecord",
    "aggregate",
    "calibration",
    "finite_or_none",
    "record_from_outcome",
]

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
    """One row of sweep.csv: a finished run, the numbers the sweep reports about it.

    ``staleness`` is the policy the run used: the swept one, else the scenario's.
    """

    staleness: str
    loss: float
    delay_s: float
    seed: int
    #: "converged"; "not converged", "not settled in time" (the duration is shorter than
    #: settling under this delay) or "diverged" (beyond the delay margin); "failed" (no summary)
    status: str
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
    #: process faults the launcher saw (``[[faults]]`` or otherwise), and vehicles the fleet
    #: went on without (``continue``): from summary.json's ``faults`` and ``lost_vehicles``
    process_faults: int | None = None
    vehicles_lost: int | None = None
    #: the fleet's mean position at the end of the run (summary.json's reached_agreement)
    reached_agreement: float | None = None
    #: the stop point's predicted distribution for this run's cell under its random faults
    #: (:mod:`rallypoint.sweep.prediction`): mean, standard deviation, 5 % and 95 % points;
    #: None where the cell's impairment is not random or the fleet has no stop point
    predicted_stop_mean: float | None = None
    predicted_stop_std: float | None = None
    predicted_stop_p05: float | None = None
    predicted_stop_p95: float | None = None
    #: reached_agreement within [p05, p95]; None without a prediction or a reached point
    stop_in_interval: bool | None = None
    #: the model's stop for this very seed: where a lockstep run of it ends (a realtime run
    #: only roughly)
    model_stop_same_seed: float | None = None
    #: why a run that did not converge did not (status "not settled in time" / "diverged")
    status_reason: str | None = None
    #: the settling estimate under this cell's delay, where it was needed (s)
    settling_estimate_s: float | None = None


CSV_COLUMNS = tuple(f.name for f in fields(RunRecord))


def finite_or_none(x: Any) -> float | None:
    """``x`` as a float if it is a finite number (not a bool), else None."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x) if math.isfinite(x) else None


def _int(x: Any) -> int | None:
    return int(x) if isinstance(x, int) and not isinstance(x, bool) else None


def record_from_outcome(
    spec: RunSpec,
    out: RunOutcome,
    root: Path | None = None,
    *,
    default_policy: str = "hold",
    stop: StopPrediction | None = None,
) -> RunRecord:
    """The row for a finished run; ``run_dir`` relative to ``root`` when it is inside it.

    ``default_policy`` (the scenario's) is recorded for a run whose policy is not swept;
    ``stop`` is the predicted stop distribution of the run's cell (and the model's stop for
    its seed), whose interval the reached point is judged against.
    """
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
    reached = finite_or_none(s.get("reached_agreement"))
    dist = stop.distribution if stop is not None else None
    return RunRecord(
        staleness=spec.policy if spec.policy is not None else default_policy,
        loss=spec.loss,
        delay_s=spec.delay_s,
        seed=spec.seed,
        status=status,
        converged=converged,
        settling_time=finite_or_none(s.get("settling_time")),
        final_spread=finite_or_none(s.get("final_spread")),
        stop_error=finite_or_none(s.get("stop_error")),
        measured_loss=finite_or_none(totals.get("measured_loss")),
        mean_delay_s=finite_or_none(totals.get("mean_delay_s")),
        sent=_int(totals.get("sent")),
        delivered=_int(totals.get("delivered")),
        dropped=_int(totals.get("dropped")),
        exit_code=out.exit_code,
        wall_s=round(out.wall_s, 3),
        run_dir=run_dir,
        error=out.error,
        process_faults=len(s["faults"]) if isinstance(s.get("faults"), list) else None,
        vehicles_lost=len(s["lost_vehicles"]) if isinstance(s.get("lost_vehicles"), dict) else None,
        reached_agreement=reached,
        predicted_stop_mean=dist.mean if dist is not None else None,
        predicted_stop_std=dist.std if dist is not None else None,
        predicted_stop_p05=dist.p05 if dist is not None else None,
        predicted_stop_p95=dist.p95 if dist is not None else None,
        stop_in_interval=stop.inside(reached) if stop is not None and reached is not None else None,
        model_stop_same_seed=stop.same_seed if stop is not None else None,
    )


# ---------------------------------------------------------------- aggregates over seeds


@dataclass
class CellStats:
    """One grid cell over its seeds (only runs that finished count)."""

    staleness: str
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
    #: the cell's predicted stop distribution (its first run's; None without one)
    predicted_stop_mean: float | None = None
    predicted_stop_std: float | None = None
    predicted_stop_p05: float | None = None
    predicted_stop_p95: float | None = None
    #: runs judged against that interval, and how many ended inside it
    stop_judged: int = 0
    stop_inside: int = 0
    #: runs that did not settle within the duration / diverged, and the first one's reason
    not_settled_in_time: int = 0
    diverged: int = 0
    status_reason: str | None = None
    #: the settling estimate under the cell's delay, where one was needed (s)
    settling_estimate_s: float | None = None


def _mean(xs: Iterable[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return sum(vals) / len(vals) if vals else None


def _first(xs: Iterable[float | None]) -> float | None:
    return next((x for x in xs if x is not None), None)


def _max(xs: Iterable[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return max(vals) if vals else None


def aggregate(
    records: Iterable[RunRecord],
    losses: Sequence[float],
    delays_s: Sequence[float],
    policies: Sequence[str] | None = None,
) -> list[CellStats]:
    """Per-cell statistics, every cell of the grid (policy outer, then loss, then delay),
    even empty ones. ``policies`` None: those the records name, in order of appearance
    (``hold`` if there are none).

    Settling time is averaged over the converged runs only (a run that never settles has
    none); the other means are over every run of the cell that produced a summary.
    """
    records = list(records)
    by_cell: dict[tuple[str, float, float], list[RunRecord]] = {}
    for rec in records:
        by_cell.setdefault((rec.staleness, rec.loss, rec.delay_s), []).append(rec)
    if policies is None:
        policies = list(dict.fromkeys(r.staleness for r in records)) or ["hold"]
    out: list[CellStats] = []
    for policy, loss, delay in ((p, x, d) for p in policies for x in losses for d in delays_s):
        recs = sorted(by_cell.get((policy, loss, delay), []), key=lambda r: r.seed)
        ok = [r for r in recs if r.status != "failed"]
        conv = [r for r in recs if r.converged]
        stop = [abs(r.stop_error) if r.stop_error is not None else None for r in ok]
        judged = [r for r in ok if r.stop_in_interval is not None]
        pred = next((r for r in ok if r.predicted_stop_p05 is not None), None)
        reasons = [r.status_reason for r in recs if r.status_reason]
        out.append(
            CellStats(
                staleness=policy,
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
                predicted_stop_mean=pred.predicted_stop_mean if pred else None,
                predicted_stop_std=pred.predicted_stop_std if pred else None,
                predicted_stop_p05=pred.predicted_stop_p05 if pred else None,
                predicted_stop_p95=pred.predicted_stop_p95 if pred else None,
                stop_judged=len(judged),
                stop_inside=sum(1 for r in judged if r.stop_in_interval),
                not_settled_in_time=sum(1 for r in recs if r.status == NOT_SETTLED),
                diverged=sum(1 for r in recs if r.status == DIVERGED),
                status_reason=reasons[0] if reasons else None,
                settling_estimate_s=_first(r.settling_estimate_s for r in recs),
            )
        )
    return out


@dataclass(frozen=True)
class Calibration:
    """How many runs ended inside their predicted 90 % interval (nominal: 90 %).

    The binomial spread assumes independent runs. Runs of one seed in different cells are
    not: a seed draws the same fault streams in every cell (the same uniforms, compared
    with each cell's loss), so across cells the outcomes are correlated; the seeds of one
    cell are independent.
    """

    runs: int
    inside: int
    nominal: float = 0.9

    @property
    def share(self) -> float | None:
        """inside / runs, None without a judged run."""
        return self.inside / self.runs if self.runs else None

    @property
    def expected_sd(self) -> float:
        """The binomial standard deviation of ``inside`` at the nominal rate."""
        return math.sqrt(self.runs * self.nominal * (1.0 - self.nominal))

    def as_dict(self) -> dict[str, Any]:
        """JSON: runs, inside, share, nominal and the binomial spread of ``inside``."""
        return {
            "runs": self.runs,
            "inside": self.inside,
            "share": self.share,
            "nominal": self.nominal,
            "expected_inside": self.nominal * self.runs,
            "expected_inside_sd": self.expected_sd,
        }

    def line(self) -> str:
        """``7 of 8 runs (88 %) inside their predicted 90 % interval (expected 7.2 ± 0.8)``."""
        if not self.runs:
            return "no run had a predicted interval"
        return (
            f"{self.inside} of {self.runs} run{'s' if self.runs != 1 else ''} "
            f"({100.0 * self.inside / self.runs:.0f} %) inside their predicted 90 % interval "
            f"(expected {self.nominal * self.runs:.1f} ± {self.expected_sd:.1f})"
        )


def calibration(records: Iterable[RunRecord], policy: str | None = None) -> Calibration:
    """The share of runs (of ``policy``, or all) whose stop is inside their 90 % interval."""
    judged = [
        r
        for r in records
        if r.stop_in_interval is not None and (policy is None or r.staleness == policy)
    ]
    return Calibration(len(judged), sum(1 for r in judged if r.stop_in_interval))
