"""Heatmaps of a loss × delay sweep, with the predicted delay margin drawn across them.

Loss is on the x axis and delay on the y axis, one cell per swept value (the axes are
categorical: ticks are the swept values, equally spaced whatever their spacing). The
predicted delay margin is a horizontal dashed line (gid ``"delay-margin"``): between two
swept delays it sits where linear interpolation between their rows puts it; beyond the
largest (or below the smallest) swept delay the axis gets one extra band, labelled with the
margin's value, and the line is drawn in it, so the picture says "the whole grid is inside
(or outside) the margin" without pretending a scale.

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from numpy.typing import NDArray

__all__ = [
    "MARGIN_GID",
    "HeatmapSpec",
    "delay_label",
    "margin_position",
    "plot_heatmap",
    "save_figure",
]

MARGIN_GID = "delay-margin"
DPI = 110
_LOG_FLOOR = 1e-16

FloatGrid = NDArray[np.float64]


def delay_label(seconds: float) -> str:
    """``0``, ``20 ms``, ``1.5 s``."""
    if seconds == 0:
        return "0"
    if seconds < 1.0:
        return f"{seconds * 1e3:.4g} ms"
    return f"{seconds:.4g} s"


def margin_position(delays_s: Sequence[float], margin_s: float) -> tuple[float, int]:
    """Where the margin goes on the categorical delay axis (rows at 0, 1, ..., n-1).

    Returns ``(y, side)``: ``side`` 0 inside the swept range (``y`` interpolated between
    rows), +1 above the largest delay (``y = n``, an extra band), -1 below the smallest
    (``y = -1``).
    """
    d = list(delays_s)
    if not d:
        raise ValueError("margin_position: no delays")
    if margin_s > d[-1]:
        return float(len(d)), 1
    if margin_s < d[0]:
        return -1.0, -1
    if len(d) == 1:
        return 0.0, 0
    return float(np.interp(margin_s, d, np.arange(len(d), dtype=float))), 0


@dataclass(frozen=True)
class HeatmapSpec:
    """One quantity on the grid: ``values[delay_index, loss_index]`` (NaN = no data)."""

    title: str
    colorbar: str
    values: FloatGrid
    text: Callable[[float, int, int], str]
    log: bool = False
    vmin: float | None = None
    vmax: float | None = None
    cmap: str = "viridis"


def _norm(spec: HeatmapSpec) -> Normalize:
    finite = spec.values[np.isfinite(spec.values)]
    if spec.log:
        pos = np.maximum(finite, _LOG_FLOOR)
        lo = spec.vmin if spec.vmin is not None else (float(pos.min()) if pos.size else 1e-3)
        hi = spec.vmax if spec.vmax is not None else (float(pos.max()) if pos.size else 1.0)
        if hi <= lo:
            lo, hi = lo / 10.0, hi * 10.0
        return LogNorm(vmin=lo, vmax=hi)
    lo = spec.vmin if spec.vmin is not None else (float(finite.min()) if finite.size else 0.0)
    hi = spec.vmax if spec.vmax is not None else (float(finite.max()) if finite.size else 1.0)
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    return Normalize(vmin=lo, vmax=hi)


def plot_heatmap(
    spec: HeatmapSpec,
    losses: Sequence[float],
    delays_s: Sequence[float],
    *,
    margin_s: float | None,
    margin_periods: int | None = None,
    subtitle: str = "",
) -> Figure:
    """The heatmap as a Figure (with an Agg canvas attached, ready for ``savefig``)."""
    n_loss, n_delay = len(losses), len(delays_s)
    if spec.values.shape != (n_delay, n_loss):
        raise ValueError(
            f"plot_heatmap: values have shape {spec.values.shape}; expected "
            f"(delays, losses) = ({n_delay}, {n_loss})"
        )
    fig = Figure(figsize=(1.6 + 1.25 * max(n_loss, 2) + 1.6, 1.8 + 0.9 * max(n_delay, 2)), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    cmap = colormaps[spec.cmap].with_extremes(bad="#d9d9d9")
    norm = _norm(spec)
    shown = np.maximum(spec.values, _LOG_FLOOR) if spec.log else spec.values
    mesh = ax.pcolormesh(
        np.arange(n_loss + 1) - 0.5,
        np.arange(n_delay + 1) - 0.5,
        np.ma.masked_invalid(shown),
        cmap=cmap,
        norm=norm,
        edgecolors="white",
        linewidth=1.5,
    )
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label(spec.colorbar)
    for di in range(n_delay):
        for li in range(n_loss):
            val = float(spec.values[di, li])
            if math.isfinite(val):
                rgba = cmap(norm(max(val, _LOG_FLOOR) if spec.log else val))
                dark = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] < 0.5
            else:
                dark = False
            ax.text(
                li,
                di,
                spec.text(val, di, li),
                ha="center",
                va="center",
                fontsize=9,
                color="white" if dark else "black",
            )
    ax.set_xticks(range(n_loss), [f"{p:g}" for p in losses])
    yticks = list(range(n_delay))
    ylabels = [delay_label(d) for d in delays_s]
    y_lo, y_hi = -0.5, n_delay - 0.5
    if margin_s is not None:
        y, side = margin_position(delays_s, margin_s)
        label = f"predicted delay margin {delay_label(margin_s)}"
        if margin_periods is not None:
            label += f" ({margin_periods} periods)"
        if side != 0:
            label += ", beyond the grid"
            yticks.append(round(y))
            ylabels.append(delay_label(margin_s))
            if side > 0:
                y_hi = y + 0.5
                band = (n_delay - 0.5, y_hi)
            else:
                y_lo = y - 0.5
                band = (y_lo, -0.5)
            ax.axhspan(*band, facecolor="none", edgecolor="#bdbdbd", hatch="//", linewidth=0)
            ax.text(
                (n_loss - 1) / 2,
                y + (0.25 if side > 0 else -0.25),
                "not swept",
                ha="center",
                va="center",
                fontsize=8,
                color="#737373",
            )
        line = ax.axhline(y, color="crimson", linestyle="--", linewidth=2.0, label=label)
        line.set_gid(MARGIN_GID)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False, fontsize=9)
    ax.set_yticks(yticks, ylabels)
    ax.set_xlim(-0.5, n_loss - 0.5)
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel("loss probability (per message, every link)")
    ax.set_ylabel("delay")
    ax.set_title(spec.title + (f"\n{subtitle}" if subtitle else ""), fontsize=11)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG (atomically) and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return path
