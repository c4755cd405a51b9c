"""The road view's geometry: lanes, an x ruler with a grid, the stop point, where labels go.

A Rerun 2-D view has no axes, so the road draws its own scale: a faint vertical grid line
at every "nice" x (1, 2 or 5 × 10ⁿ, up to a dozen across the road) and its value under the
last lane. Labels are drawn centred on their point, so a vehicle's number sits on an
invisible anchor a little above the vehicle (``layout.LABEL_LIFT`` lanes), never on the point or
its estimate. Rows below the last lane (``layout.RULER_ROW``, ``STOP_ROW``, in lane
spacings): the ruler's values, then the predicted stop point's value under its line.
Under random faults the stop point's predicted 90 % interval is two thin solid lines at
its 5 % and 95 % points beside the dashed stop line (one static entity, whatever N is),
and the stop point's label gives the interval too.
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from rallypoint.dashboard import layout
from rallypoint.dashboard.layout import LayoutFacts

__all__ = ["interval_text", "log_road_static", "nice_ticks"]

GRID_COLOR = (255, 255, 255, 22)
RULER_COLOR = (225, 225, 225, 255)


def nice_ticks(lo: float, hi: float, target: int = 12) -> NDArray[np.float64]:
    """Round positions (multiples of 1, 2 or 5 × 10ⁿ) in [lo, hi], at most about ``target``."""
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return np.array([lo], dtype=np.float64)
    raw = span / max(target, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    count = math.floor((hi - first) / step + 1e-9) + 1
    ticks = first + step * np.arange(count, dtype=np.float64)
    # Rounded to the step's digits, so a label reads "0.3", not "0.30000000000000004".
    ticks = np.round(ticks, max(0, 1 - math.floor(math.log10(step))))
    return np.where(np.abs(ticks) < step * 1e-9, 0.0, ticks)  # no "-0"


def _label(value: float) -> str:
    return f"{value:g}"


def interval_text(lo: float, hi: float) -> str:
    """``[40.051, 40.333]``: enough decimals that the interval's width shows two digits."""
    width = hi - lo
    decimals = 2 - math.floor(math.log10(width)) if width > 0 and math.isfinite(width) else 4
    decimals = min(max(decimals, 0), 9)
    return f"[{lo:.{decimals}f}, {hi:.{decimals}f}]"


def log_road_static(rec: rr.RecordingStream, facts: LayoutFacts) -> None:
    """Lanes, grid and ruler, and the dashed stop point with its value (all static)."""
    s = facts.lane_spacing
    lanes = facts.lanes()
    lo, hi = facts.x_extent()
    top = float(lanes[0]) - 0.5 * s if facts.n else 0.0  # grid and stop line start here
    last = float(lanes[-1]) if facts.n else 0.0
    rec.log(
        layout.ROAD_LANES,
        rr.LineStrips2D(
            [np.array([[lo, y], [hi, y]]) for y in lanes],
            colors=[(255, 255, 255, 28)],
            radii=rr.Radius.ui_points(0.75),
            draw_order=0.0,
        ),
        static=True,
    )
    ticks = nice_ticks(*(facts.x_range or (lo, hi)))
    ruler_y = last + layout.RULER_ROW * s
    rec.log(
        layout.ROAD_GRID,
        rr.LineStrips2D(
            [np.array([[x, top], [x, last + 0.35 * s]]) for x in ticks],
            colors=[GRID_COLOR],
            radii=rr.Radius.ui_points(0.5),
            draw_order=-1.0,
        ),
        static=True,
    )
    labels = [_label(x) for x in ticks]
    labels[0] = f"x = {labels[0]} m"  # the unit once, at the left end
    rec.log(
        layout.ROAD_RULER,
        rr.Points2D(
            np.column_stack([ticks, np.full(ticks.size, ruler_y)]),
            labels=labels,
            colors=[RULER_COLOR],
            radii=rr.Radius.ui_points(0.0),
            show_labels=True,
            draw_order=1.0,
        ),
        static=True,
    )
    if facts.predicted_stop is not None:
        stop = facts.predicted_stop
        rec.log(
            layout.ROAD_STOP,
            rr.LineStrips2D(
                _dashes(stop, top, last + 0.35 * s),  # clear of the ruler's values
                colors=[layout.STOP_COLOR],
                radii=rr.Radius.ui_points(1.5),
                labels=["predicted stop point"],
                show_labels=False,
                draw_order=1.0,
            ),
            static=True,
        )
        label = f"stop point {stop:.4g}"
        if facts.stop_interval is not None:
            lo_x, hi_x = facts.stop_interval
            rec.log(
                layout.ROAD_STOP_BAND,
                rr.LineStrips2D(
                    [np.array([[x, top], [x, last + 0.35 * s]]) for x in (lo_x, hi_x)],
                    colors=[layout.STOP_BAND_COLOR],
                    radii=rr.Radius.ui_points(0.75),
                    labels=["stop point, 5 %", "stop point, 95 %"],
                    show_labels=False,
                    draw_order=0.9,
                ),
                static=True,
            )
            label += f", 90 % in {interval_text(lo_x, hi_x)}"
        rec.log(
            layout.ROAD_STOP_LABEL,
            rr.Points2D(
                [[stop, last + layout.STOP_ROW * s]],
                labels=[label],
                colors=[layout.STOP_COLOR],
                radii=rr.Radius.ui_points(0.0),
                show_labels=True,
                draw_order=1.0,
            ),
            static=True,
        )


def _dashes(x: float, y0: float, y1: float, pieces: int = 24) -> list[NDArray[np.float64]]:
    edges = np.linspace(y0, y1, 2 * pieces + 1)
    return [np.array([[x, edges[2 * p]], [x, edges[2 * p + 1]]]) for p in range(pieces)]
