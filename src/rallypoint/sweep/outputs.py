"""The files a sweep writes: ``sweep.csv``, ``sweep.json`` and the heatmaps.

:func:`write_outputs` (re)writes ``sweep.csv`` (one row per finished run) and
``sweep.json`` (the same plus the per-cell aggregates and the predicted delay margin)
atomically, so an interrupted sweep keeps every run that finished; :func:`write_heatmaps`
draws the three heatmaps once the sweep has ended.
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
from rallypoint.sweep.grid import SweepMeta
from rallypoint.sweep.margin import Margin
from rallypoint.sweep.results import CSV_COLUMNS, CellStats, RunRecord, aggregate

__all__ = ["HEATMAP_FILES", "write_heatmaps", "write_outputs"]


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
            unit="m",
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
