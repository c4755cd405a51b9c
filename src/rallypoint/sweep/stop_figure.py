"""``stop_calibration.png``: each cell's measured stop errors against its predicted interval.

One column per cell with a predicted stop distribution (its impairment random, the fleet
with a stop point), in grid order (loss, then delay), one panel per policy. The column's bar
is the predicted 90 % interval [p05, p95] and its tick the predicted mean; the dots are the
cell's runs, filled where the run's stop is inside the interval, a cross where it is not
(beyond the delay margin: grey, not judged). Every value is drawn as the stop error
against the undelayed discrete Lemma 1 point (the distribution's ``predicted``), the same
for every cell of a fleet. The title gives the calibration: the share of judged runs
inside their interval, against the nominal 90 % and its binomial spread.

A run far outside the plotted range (a diverged one) is drawn on the panel's edge as a
triangle with its value, so that one run cannot flatten every interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rallypoint.model.stop_distribution import StopDistribution
from rallypoint.report.figure_style import (
    NOTE_SIZE,
    REFERENCE_ZORDER,
    TITLE_SIZE,
    new_figure,
    note,
    save_png,
    style_axis,
)
from rallypoint.sweep.grid import SweepMeta, format_delay
from rallypoint.sweep.prediction import CellKey, SweepModel
from rallypoint.sweep.results import RunRecord, calibration

__all__ = ["INTERVAL_GID", "STOP_FIGURE", "stop_figure", "write_stop_figure"]

STOP_FIGURE = "stop_calibration.png"
#: the gid of each cell's interval bar (tests find them by it)
INTERVAL_GID = "stop-interval"
INSIDE_COLOR = "#2e7d32"
OUTSIDE_COLOR = "#c62828"
UNJUDGED_COLOR = "0.55"
BAR_COLOR = "#90caf9"
#: a run further than this many interval widths beyond every interval is drawn on the edge
CLIP_WIDTHS = 4.0


def _cell_label(loss: float, delay_s: float) -> str:
    return f"{loss * 100:g} %\n{format_delay(delay_s)}"


def _limits(lows: list[float], highs: list[float], points: list[float]) -> tuple[float, float]:
    """The y range: every interval, and the runs within CLIP_WIDTHS widths of them."""
    lo, hi = min(lows), max(highs)
    span = max(hi - lo, 1e-12)
    inner = [p for p in points if lo - CLIP_WIDTHS * span <= p <= hi + CLIP_WIDTHS * span]
    lo, hi = min([lo, *inner]), max([hi, *inner])
    pad = 0.08 * max(hi - lo, 1e-12)
    return lo - pad, hi + pad


def _panel(
    ax: Axes,
    policy: str,
    cells: list[tuple[CellKey, StopDistribution]],
    records: Sequence[RunRecord],
) -> None:
    runs = {k: [r for r in records if (r.staleness, r.loss, r.delay_s) == k] for k, _ in cells}
    ref = cells[0][1].predicted
    lows = [d.p05 - ref for _, d in cells]
    highs = [d.p95 - ref for _, d in cells]
    points = [
        r.reached_agreement - ref
        for rs in runs.values()
        for r in rs
        if r.reached_agreement is not None and math.isfinite(r.reached_agreement)
    ]
    y0, y1 = _limits(lows, highs, points)
    for x, (key, dist) in enumerate(cells):
        bar = ax.bar(
            x,
            dist.p95 - dist.p05,
            bottom=dist.p05 - ref,
            width=0.5,
            color=BAR_COLOR,
            edgecolor="#1e88e5",
            linewidth=1.0,
            label="predicted 90 % interval [p05, p95]" if x == 0 else "_nolegend_",
        )
        for patch in bar.patches:
            patch.set_gid(INTERVAL_GID)
        ax.hlines(
            dist.mean - ref,
            x - 0.25,
            x + 0.25,
            colors="#0d47a1",
            linewidth=2.0,
            label="predicted mean" if x == 0 else "_nolegend_",
            zorder=REFERENCE_ZORDER,
        )
        mine = runs[key]
        offsets = np.linspace(-0.15, 0.15, len(mine)) if len(mine) > 1 else np.zeros(len(mine))
        for dx, r in zip(offsets, mine, strict=True):
            if r.reached_agreement is None or not math.isfinite(r.reached_agreement):
                continue
            y = r.reached_agreement - ref
            color = (
                UNJUDGED_COLOR
                if r.stop_in_interval is None
                else INSIDE_COLOR
                if r.stop_in_interval
                else OUTSIDE_COLOR
            )
            marker, size = ("o", 7) if r.stop_in_interval is not False else ("X", 9)
            if y > y1 or y < y0:  # off the panel: on its edge, with the value
                edge = y1 if y > y1 else y0
                ax.plot(x + dx, edge, marker="^" if y > y1 else "v", color=color, ms=8, zorder=4)
                ax.annotate(
                    f"{y:.3g}",
                    (x + dx, edge),
                    xytext=(4, -10 if y > y1 else 4),
                    textcoords="offset points",
                    fontsize=NOTE_SIZE,
                    color=color,
                )
                continue
            ax.plot(x + dx, y, marker=marker, color=color, ms=size, mec="white", mew=0.6, zorder=4)
    ax.axhline(0.0, color="0.3", linewidth=0.8, linestyle=":", zorder=1)
    ax.set_ylim(y0, y1)
    ax.set_xlim(-0.6, len(cells) - 0.4)
    ax.set_xticks(range(len(cells)), [_cell_label(k[1], k[2]) for k, _ in cells])
    cal = calibration(records, policy)
    ax.set_title(f"{policy}: {cal.line()}", fontsize=TITLE_SIZE - 2, loc="left")
    style_axis(ax, "stop − undelayed stop point [m]")
    # Legend entries for the runs, drawn once per panel.
    ax.plot([], [], "o", color=INSIDE_COLOR, label="run inside its interval")
    ax.plot([], [], "X", color=OUTSIDE_COLOR, label="run outside")
    if any(r.stop_in_interval is None for rs in runs.values() for r in rs):
        ax.plot([], [], "o", color=UNJUDGED_COLOR, label="not judged (beyond the delay margin)")
    ax.legend(loc="best", fontsize=NOTE_SIZE, framealpha=0.85)


def write_stop_figure(
    out_dir: Path, meta: SweepMeta, records: Sequence[RunRecord], model: SweepModel | None
) -> Path | None:
    """Write :data:`STOP_FIGURE` (module docstring); None when no cell has a prediction."""
    fig = stop_figure(meta, records, model)
    return save_png(fig, out_dir / STOP_FIGURE) if fig is not None else None


def stop_figure(
    meta: SweepMeta, records: Sequence[RunRecord], model: SweepModel | None
) -> Figure | None:
    """The figure (module docstring); None when no cell has a prediction."""
    if model is None:
        return None
    dists = model.distributions()
    by_policy: list[tuple[str, list[tuple[CellKey, StopDistribution]]]] = []
    for policy in meta.policy_axis:
        cells = [
            ((policy, x, d), dists[(policy, x, d)])
            for x in meta.losses
            for d in meta.delays_s
            if (policy, x, d) in dists
        ]
        if cells:
            by_policy.append((policy, cells))
    if not by_policy:
        return None
    fig = new_figure()
    axes = fig.subplots(len(by_policy), 1, squeeze=False)[:, 0]
    for ax, (policy, cells) in zip(axes, by_policy, strict=True):
        _panel(ax, policy, cells, records)
    axes[-1].set_xlabel("cell: message loss, delay", fontsize=12)
    total = calibration(records)
    duration = "default duration" if meta.duration is None else f"{meta.duration:g} s"
    fig.suptitle(
        f"{meta.scenario}: measured stop against the predicted 90 % interval "
        f"({meta.clock}, {duration})"
        + (f"\nall policies: {total.line()}" if len(by_policy) > 1 else ""),
        fontsize=TITLE_SIZE - 1,
    )
    note(
        axes[-1],
        f"prediction: Monte Carlo of {model.samples} lockstep runs per cell, run seeds "
        f"{model.first_seed}..{model.first_seed + model.samples - 1} (none of the sweep's)",
    )
    return fig
