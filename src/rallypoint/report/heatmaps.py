"""Heatmaps of a loss × delay sweep, with the predicted delay margin drawn across them.

Loss (in per cent) is on the x axis and delay (in milliseconds) on the y axis, one
equally sized cell per swept value: sweeps are usually geometric (0, 10, 20, 50, 100 ms),
and to scale the small delays would shrink to slivers too thin to read. The axis label
says "not to scale", and the predicted delay margin is put where it really lies: between
two swept delays the dashed line (gid ``"delay-margin"``) sits where linear interpolation
between their rows puts it, and is labelled with its value on the plot. A margin beyond
the largest (or below the smallest) swept delay is not drawn as a line at all, since any
place on the axis would claim a value it does not have; an arrow off the edge of the grid
and a sentence under it (gid ``"delay-margin"`` too) give its value instead.

The margin's caption under the grid (the legend of the line, or that sentence) is broken
into lines at its clauses and centred on the figure, not on the axes (which the colourbar
pushes left); should a line still be wider than the figure (a 1 × 1 or 2 × 2 grid is only
six inches wide), its font shrinks until it fits (:func:`caption_artists` are the captions;
the tests check that every text of the figure lies inside it).

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Colormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.text import Text
from matplotlib.transforms import blended_transform_factory
from numpy.typing import NDArray

__all__ = [
    "MARGIN_GID",
    "HeatmapSpec",
    "caption_artists",
    "colorbar_label",
    "delay_label",
    "margin_position",
    "margin_text",
    "plot_heatmap",
    "save_figure",
]

MARGIN_GID = "delay-margin"
MARGIN_COLOR = "crimson"
DPI = 110
_LOG_FLOOR = 1e-16
CAPTION_SIZE = 9
#: the smallest font a caption shrinks to so that it fits the figure's width
MIN_CAPTION_SIZE = 6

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
    """One quantity on the grid: ``values[delay_index, loss_index]`` (NaN = no data).

    ``colorbar`` names the quantity; ``unit`` (e.g. ``"m"``, ``"s"``, ``"–"`` for a
    fraction) is appended in brackets unless ``colorbar`` already ends with one.
    """

    title: str
    colorbar: str
    values: FloatGrid
    text: Callable[[float, int, int], str]
    log: bool = False
    vmin: float | None = None
    vmax: float | None = None
    cmap: str = "viridis"
    unit: str | None = None


def colorbar_label(spec: HeatmapSpec) -> str:
    """The colourbar's label: ``spec.colorbar`` with ``[unit]`` unless it has one already."""
    if spec.unit is None or spec.colorbar.rstrip().endswith("]"):
        return spec.colorbar
    return f"{spec.colorbar} [{spec.unit}]"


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


def _cell_texts(ax: Axes, spec: HeatmapSpec, cmap: Colormap, norm: Normalize) -> None:
    n_delay, n_loss = spec.values.shape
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


def margin_text(margin_s: float, margin_periods: int | None, policy: str | None = None) -> str:
    """``predicted delay margin 410 ms (41 periods)``; with ``policy``, ``predicted delay
    margin (aligned) 260 ms (26 periods)``: a policy sweep has one margin per policy."""
    named = f" ({policy})" if policy else ""
    text = f"predicted delay margin{named} {delay_label(margin_s)}"
    if margin_periods is not None:
        text += f" ({margin_periods} period{'' if margin_periods == 1 else 's'})"
    return text


def _draw_margin(
    ax: Axes,
    delays_s: Sequence[float],
    n_loss: int,
    margin_s: float,
    margin_periods: int | None,
    policy: str | None = None,
) -> None:
    """The margin as a labelled line inside the swept range, else an off-grid arrow."""
    y, side = margin_position(delays_s, margin_s)
    label = margin_text(margin_s, margin_periods, policy)
    if side == 0:
        line = ax.axhline(
            y,
            color=MARGIN_COLOR,
            linestyle="--",
            linewidth=2.0,
        )
        line.set_gid(MARGIN_GID)
        ax.text(
            n_loss - 0.5,
            y,
            f" {delay_label(margin_s)} ",
            ha="right",
            va="bottom",
            fontsize=9,
            fontweight="bold",
            color=MARGIN_COLOR,
            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none"},
        )
        # Under the grid, centred on the figure: one line for the margin, one for "where".
        line.set_label(label + ",\ninterpolated between the swept delays")
        fig = ax.get_figure()
        assert isinstance(fig, Figure)
        legend = ax.legend(
            loc="upper center",
            bbox_to_anchor=(0.5, -0.16),
            bbox_transform=blended_transform_factory(fig.transFigure, ax.transAxes),
            frameon=False,
            fontsize=CAPTION_SIZE,
        )
        legend.set_gid(MARGIN_GID)
        return
    above = side > 0
    if above:
        where = f"above the largest swept delay ({delay_label(delays_s[-1])})"
        verdict = "every swept delay is within it"
    else:
        where = f"below the smallest swept delay ({delay_label(delays_s[0])})"
        verdict = "every swept delay exceeds it"
    # An arrow leaving the grid along the delay axis through its top (bottom) edge, "further
    # this way", with the value beside it like an off-scale tick; the title is lifted to
    # make room for it.
    sign = 1.0 if above else -1.0
    y_edge = 1.0 if above else 0.0
    ax.annotate(
        "",
        xy=(0.0, y_edge + sign * 0.13),
        xytext=(0.0, y_edge),
        xycoords="axes fraction",
        arrowprops={"arrowstyle": "-|>", "color": MARGIN_COLOR, "linewidth": 2.0},
        annotation_clip=False,
    )
    ax.annotate(
        delay_label(margin_s),
        xy=(0.0, y_edge + sign * 0.065),
        xycoords="axes fraction",
        xytext=(-6, 0),
        textcoords="offset points",
        ha="right",
        va="center",
        fontsize=9,
        fontweight="bold",
        color=MARGIN_COLOR,
        annotation_clip=False,
    )
    fig = ax.get_figure()
    assert isinstance(fig, Figure)
    msg = ax.text(
        0.5,
        -0.2,
        f"{'↑' if above else '↓'} {label}:\nbeyond the grid, {where};\n{verdict}",
        transform=blended_transform_factory(fig.transFigure, ax.transAxes),
        ha="center",
        va="top",
        fontsize=CAPTION_SIZE,
        color=MARGIN_COLOR,
    )
    msg.set_gid(MARGIN_GID)


def plot_heatmap(
    spec: HeatmapSpec,
    losses: Sequence[float],
    delays_s: Sequence[float],
    *,
    margin_s: float | None,
    margin_periods: int | None = None,
    subtitle: str = "",
    margin_policy: str | None = None,
) -> Figure:
    """The heatmap as a Figure (with an Agg canvas attached, ready for ``savefig``).

    ``spec.values[delay_index, loss_index]``; ``margin_s`` (None: not known) is drawn as
    the module docstring says, and named as ``margin_policy``'s margin if that is given.
    """
    n_loss, n_delay = len(losses), len(delays_s)
    if spec.values.shape != (n_delay, n_loss):
        raise ValueError(
            f"plot_heatmap: values have shape {spec.values.shape}; expected "
            f"(delays, losses) = ({n_delay}, {n_loss})"
        )
    fig = Figure(figsize=(1.9 + 1.25 * max(n_loss, 2) + 1.6, 2.3 + 0.9 * max(n_delay, 2)), dpi=DPI)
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
    cbar.set_label(colorbar_label(spec))
    _cell_texts(ax, spec, cmap, norm)
    ax.set_xticks(range(n_loss), [f"{p * 100:g}" for p in losses])
    ax.set_yticks(range(n_delay), [f"{d * 1e3:g}" for d in delays_s])
    if margin_s is not None:
        _draw_margin(ax, delays_s, n_loss, margin_s, margin_periods, margin_policy)
    ax.set_xlim(-0.5, n_loss - 0.5)
    ax.set_ylim(-0.5, n_delay - 0.5)
    ax.set_xlabel("message loss probability, every link [%]")
    ax.set_ylabel("message delay [ms]\n(swept values, not to scale)")
    lifted = margin_s is not None and margin_position(delays_s, margin_s)[1] > 0
    ax.set_title(
        spec.title + (f"\n{subtitle}" if subtitle else ""), fontsize=11, pad=22 if lifted else 6
    )
    fig.tight_layout()
    if _fit_captions(fig):
        fig.tight_layout()
    return fig


def caption_artists(fig: Figure) -> list[Text | Legend]:
    """The margin's captions under the grid: the line's legend or the off-grid sentence."""
    found: list[Text | Legend] = []
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is not None and legend.get_gid() == MARGIN_GID:
            found.append(legend)
        found += [t for t in ax.texts if t.get_gid() == MARGIN_GID]
    return found


def _fit_captions(fig: Figure) -> bool:
    """Shrink every caption wider than the figure until it fits; True if one was shrunk."""
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    width = fig.bbox.width
    shrunk = False
    for artist in caption_artists(fig):
        texts = artist.get_texts() if isinstance(artist, Legend) else [artist]
        size: float = CAPTION_SIZE
        while artist.get_window_extent(renderer).width > 0.98 * width and size > MIN_CAPTION_SIZE:
            size -= 0.5
            for t in texts:
                t.set_fontsize(size)
            shrunk = True
    return shrunk


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG (atomically) and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return path
