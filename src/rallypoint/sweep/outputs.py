"""The files a sweep writes: ``sweep.csv``, ``sweep.json``, the heatmaps and the stop figure.

:func:`write_outputs` (re)writes ``sweep.csv`` (one row per finished run) and
``sweep.json`` (the same plus the per-cell aggregates, the predicted delay margin, each
random cell's predicted stop distribution and the calibration: the share of runs inside
their predicted 90 % interval) atomically, so an interrupted sweep keeps every run that
finished; :func:`write_heatmaps` draws the three heatmaps once the sweep has ended, and
:func:`rallypoint.sweep.stop_figure.write_stop_figure` each cell's measured stop errors
against its predicted interval.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rallypoint.report.summary import json_safe, write_json
from rallypoint.sweep.grid import SweepMeta, format_delay
from rallypoint.sweep.margin import Margin
from rallypoint.sweep.prediction import SweepModel
from rallypoint.sweep.results import CSV_COLUMNS, CellStats, RunRecord, aggregate, calibration

__all__ = ["HEATMAP_FILES", "grid_order", "heatmap_files", "write_heatmaps", "write_outputs"]


# ---------------------------------------------------------------- sweep.csv and sweep.json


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


def grid_order(meta: SweepMeta, rec: RunRecord) -> tuple[int, int, int, int]:
    """Where a run sits in the grid: policy, loss, delay, seed."""
    axis = meta.policy_axis
    pi = axis.index(rec.staleness) if rec.staleness in axis else len(axis)
    return (pi, meta.losses.index(rec.loss), meta.delays_s.index(rec.delay_s), rec.seed)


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
    model: SweepModel | None = None,
) -> list[CellStats]:
    """(Re)write sweep.csv (one row per finished run, grid order) and sweep.json.

    ``model``: the predictions (each cell's ``stop_distribution``, how they were made and
    what they cost, under ``stop_prediction``)."""
    ordered = sorted(records, key=lambda r: grid_order(meta, r))
    cells = aggregate(ordered, meta.losses, meta.delays_s, meta.policy_axis)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / "sweep.csv.tmp"
    tmp.write_text(_csv_text(ordered))
    tmp.replace(out_dir / "sweep.csv")
    doc: dict[str, Any] = {
        **asdict(meta),
        "delay_margin_periods": margin.periods if margin else None,
        "delay_margin_s": margin.seconds if margin else None,
        "delay_margin_error": margin.error if margin else None,
        # Each swept policy's own margin (the scenario's policy when none is swept).
        "delay_margins": {p: margin.for_policy(p).periods for p in meta.policy_axis}
        if margin
        else None,
        "delay_margins_s": {p: margin.for_policy(p).seconds for p in meta.policy_axis}
        if margin
        else None,
        "complete": complete,
        "interrupted": interrupted,
        "error": error,
        "runs_expected": meta.run_count(),
        "runs_finished": len(ordered),
        "wall_time_s": round(wall_time_s, 3),
        "stop_prediction": _prediction_doc(model),
        "calibration": {
            **calibration(ordered).as_dict(),
            "by_policy": {p: calibration(ordered, p).as_dict() for p in meta.policy_axis},
        },
        "runs": [asdict(r) for r in ordered],
        "cells": [{**asdict(c), "stop_distribution": _distribution_doc(model, c)} for c in cells],
    }
    write_json(out_dir / "sweep.json", json_safe(doc))
    return cells


def _prediction_doc(model: SweepModel | None) -> dict[str, Any] | None:
    if model is None:
        return None
    return {
        "samples": model.samples,
        "first_seed": model.first_seed,
        "cells_predicted": len(model.distributions()),
        "seconds": round(model.seconds, 3),
        "errors": {
            f"{p} loss={x:g} delay={format_delay(d)}": e for (p, x, d), e in model.errors.items()
        },
    }


def _distribution_doc(model: SweepModel | None, c: CellStats) -> dict[str, object] | None:
    dist = model.distribution((c.staleness, c.loss, c.delay_s)) if model is not None else None
    return dist.as_dict() if dist is not None else None


# ---------------------------------------------------------------- heatmaps

HEATMAP_FILES = ("heatmap_converged.png", "heatmap_settling.png", "heatmap_stop_error.png")


def heatmap_files(policy: str | None = None) -> tuple[str, ...]:
    """The three heatmaps' file names: :data:`HEATMAP_FILES`, or with ``_<policy>`` added."""
    if policy is None:
        return HEATMAP_FILES
    return tuple(name.replace(".png", f"_{policy}.png") for name in HEATMAP_FILES)


def write_heatmaps(
    out_dir: Path, meta: SweepMeta, cells: Sequence[CellStats], margin: Margin | None
) -> list[Path]:
    """heatmap_converged.png (fraction converged), heatmap_settling.png (mean settling time
    of the converged runs), heatmap_stop_error.png (mean |stop-point error|), each with the
    predicted delay margin drawn across.

    With the policy swept, one such set per policy (``heatmap_converged_aligned.png``, ...),
    each from that policy's cells with that policy's own margin; without, the scenario's
    policy and margin under the plain names.
    """
    paths: list[Path] = []
    for policy in meta.policy_axis:
        names = heatmap_files(policy if meta.policies is not None else None)
        mine = [c for c in cells if c.staleness == policy]
        own = margin.for_policy(policy) if margin is not None else None
        paths += _policy_heatmaps(out_dir, meta, mine, own, policy, names)
    return paths


def _policy_heatmaps(
    out_dir: Path,
    meta: SweepMeta,
    cells: Sequence[CellStats],
    margin: Margin | None,
    policy: str,
    names: Sequence[str],
) -> list[Path]:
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

    def why(c: CellStats) -> list[str]:
        # Why runs did not converge, where the model can tell (sweep/prediction.py).
        lines = []
        if c.diverged:
            lines.append(f"{c.diverged} diverged")
        if c.not_settled_in_time:
            est = c.settling_estimate_s
            lines.append("not settled in time")
            if est is not None:
                lines.append(f"(settling ≈ {est:.3g} s)")
        return lines

    def conv_text(v: float, di: int, li: int) -> str:
        c = cell(di, li)
        if c is None or not c.runs:
            return "–"
        return "\n".join([f"{c.converged}/{c.runs}", *why(c)])

    def settle_text(v: float, di: int, li: int) -> str:
        c = cell(di, li)
        if c is None or not c.runs:
            return "–"
        if math.isfinite(v):
            return f"{v:.1f} s"
        return "\n".join(why(c)) or "no settling"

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
            f"{policy}: fraction of runs that converged",
            "converged fraction",
            values(lambda c: c.converged_fraction),
            conv_text,
            vmin=0.0,
            vmax=1.0,
            cmap="RdYlGn",
        ),
        HeatmapSpec(
            f"{policy}: settling time (mean over converged runs)",
            "settling time [s]",
            values(lambda c: c.settling_time_mean),
            settle_text,
            cmap="viridis_r",
        ),
        HeatmapSpec(
            f"{policy}: stop-point error |reached − predicted| (mean)",
            "|stop error|",
            values(lambda c: c.stop_error_abs_mean),
            stop_text,
            log=True,
            cmap="magma_r",
            unit="m",
        ),
    ]
    paths = []
    for name, spec in zip(names, specs, strict=True):
        fig = plot_heatmap(
            spec,
            meta.losses,
            meta.delays_s,
            margin_s=margin.seconds if margin else None,
            margin_periods=margin.periods if margin else None,
            subtitle=subtitle,
            margin_policy=policy,
        )
        paths.append(save_figure(fig, out_dir / name))
    return paths
