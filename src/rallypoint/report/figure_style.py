"""What every run figure shares: input checks, down-sampling, sizes, fonts and axis styling.

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``), never
pyplot, so plotting keeps no global state, needs no display and is safe from threads.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from rallypoint.model.trajectory import FloatArray, Trajectory

__all__ = [
    "DPI",
    "FIG_SIZE_PX",
    "LABEL_SIZE",
    "LOG_FLOOR",
    "MAX_DRAWN_VEHICLES",
    "MAX_LEGEND_VEHICLES",
    "MAX_PLOT_SAMPLES",
    "NOTE_SIZE",
    "REFERENCE_ZORDER",
    "TICK_SIZE",
    "TITLE_SIZE",
    "IndexArray",
    "check_trajectory",
    "finite",
    "new_figure",
    "note",
    "sample_indices",
    "save_png",
    "style_axis",
    "time_limits",
    "vehicle_colors",
    "vehicle_indices",
]

DPI = 110
FIG_SIZE_PX = (1400, 900)
# Beyond this many samples a line costs more to rasterise than the eye can resolve.
MAX_PLOT_SAMPLES = 5000
# A legend with more entries than this stops being readable.
MAX_LEGEND_VEHICLES = 10
MAX_DRAWN_VEHICLES = 50
# Floor for log-scale metrics: an exact zero (identical vehicles) has no logarithm.
LOG_FLOOR = 1e-12

LABEL_SIZE = 12
TICK_SIZE = 10
TITLE_SIZE = 14
NOTE_SIZE = 9

# Reference lines (predicted stop point, rally point, tolerances) are drawn over the
# vehicles: once the fleet has converged the vehicle lines would otherwise hide them.
REFERENCE_ZORDER = 3.0

IndexArray = NDArray[np.intp]

_PER_VEHICLE_FIELDS = ("x", "v", "x_hat", "v_hat", "d", "d_hat", "u")


def check_trajectory(traj: Trajectory, what: str = "trajectory") -> None:
    """Raise a one-line ``ValueError`` if the arrays of ``traj`` do not share (K,) / (K, N)."""
    t = np.asarray(traj.t)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"{what}: Trajectory.t has shape {t.shape}; expected (K,) with K >= 1")
    k = t.shape[0]
    x = np.asarray(traj.x)
    if x.ndim != 2 or x.shape[0] != k or x.shape[1] == 0:
        raise ValueError(
            f"{what}: Trajectory.x has shape {x.shape}; expected (K, N) = ({k}, N>=1) matching t"
        )
    n = x.shape[1]
    for field in _PER_VEHICLE_FIELDS:
        shape = np.asarray(getattr(traj, field)).shape
        if shape != (k, n):
            raise ValueError(
                f"{what}: Trajectory.{field} has shape {shape}; expected (K, N) = ({k}, {n})"
            )
    if traj.x0 is not None and np.asarray(traj.x0).shape != (k,):
        raise ValueError(
            f"{what}: Trajectory.x0 has shape {np.asarray(traj.x0).shape}; expected (K,) = ({k},)"
        )


def sample_indices(k: int) -> IndexArray:
    """Time indices to draw: every sample up to ``MAX_PLOT_SAMPLES``, else a stride.

    The last sample is always kept because it is where the fleet stopped.
    """
    if k <= MAX_PLOT_SAMPLES:
        return np.arange(k)
    stride = math.ceil(k / MAX_PLOT_SAMPLES)
    idx = np.arange(0, k, stride)
    if idx[-1] != k - 1:
        idx = np.append(idx, k - 1)
    return idx


def vehicle_indices(n: int, limit: int = MAX_DRAWN_VEHICLES) -> IndexArray:
    """At most ``limit`` vehicle indices spread evenly over 0..n-1 (first and last included)."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


def finite(a: ArrayLike) -> FloatArray:
    """Non-finite values become NaN so a diverged run draws gaps instead of breaking autoscale."""
    arr = np.asarray(a, dtype=np.float64)
    return np.where(np.isfinite(arr), arr, np.nan)


def vehicle_colors(n_drawn: int) -> list[tuple[float, float, float, float]]:
    """One colour per drawn vehicle: qualitative for a few, a continuous map for many."""
    from matplotlib import colormaps

    if n_drawn <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n_drawn)]
    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.95, n_drawn)]


def new_figure() -> Figure:
    """A 1400 × 900 px figure with constrained layout and an Agg canvas attached."""
    fig = Figure(
        figsize=(FIG_SIZE_PX[0] / DPI, FIG_SIZE_PX[1] / DPI), dpi=DPI, layout="constrained"
    )
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG (creating the directory) and return the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", dpi=DPI)
    return out


def style_axis(ax: Axes, ylabel: str, *, xlabel: str | None = None) -> None:
    """Labels, tick size and a light grid, the same on every panel."""
    ax.set_ylabel(ylabel, fontsize=LABEL_SIZE)
    if xlabel is not None:
        ax.set_xlabel(xlabel, fontsize=LABEL_SIZE)
    ax.tick_params(labelsize=TICK_SIZE)
    ax.grid(True, alpha=0.3, linewidth=0.6)


def note(ax: Axes, text: str) -> None:
    """A small grey remark in the lower right corner of ``ax``."""
    ax.text(
        0.995,
        0.015,
        text,
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=NOTE_SIZE,
        color="0.35",
    )


def time_limits(ax: Axes, t: FloatArray) -> None:
    """Time axis from the first to the last sample, without autoscale's padding."""
    if float(t[-1]) > float(t[0]):
        ax.set_xlim(float(t[0]), float(t[-1]))
