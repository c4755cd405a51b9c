"""Paper-style PNG figures of a recorded fleet trajectory (states, disturbances, comparisons).

The layouts follow the paper's Section 5 figures: stacked position/velocity panels with
dashed estimates (Figs. 5-6, 10), one panel per vehicle for disturbances (Figs. 9, 11),
and a side-by-side stationary vs conventional comparison (Figs. 2-3 vs 6).

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``), never
pyplot, so plotting keeps no global state, needs no display and is safe from threads.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import ArrayLike, NDArray

from rallypoint.model.trajectory import FloatArray, Trajectory

__all__ = [
    "plot_compare",
    "plot_disturbances",
    "plot_states",
    "plot_summary_metrics",
    "write_run_figures",
]

DPI = 110
FIG_SIZE_PX = (1400, 900)
# Beyond this many samples a line costs more to rasterise than the eye can resolve.
MAX_PLOT_SAMPLES = 5000
# A legend with more entries than this stops being readable.
MAX_LEGEND_VEHICLES = 10
MAX_DRAWN_VEHICLES = 50
MAX_DISTURBANCE_PANELS = 10
# Floor for log-scale metrics: an exact zero (identical vehicles) has no logarithm.
LOG_FLOOR = 1e-12

_LABEL_SIZE = 12
_TICK_SIZE = 10
_TITLE_SIZE = 14
_NOTE_SIZE = 9

IndexArray = NDArray[np.intp]

_PER_VEHICLE_FIELDS = ("x", "v", "x_hat", "v_hat", "d", "d_hat", "u")


# ---------------------------------------------------------------- input checks & sampling


def _check_trajectory(traj: Trajectory, what: str = "trajectory") -> None:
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


def _sample_indices(k: int) -> IndexArray:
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


def _vehicle_indices(n: int, limit: int = MAX_DRAWN_VEHICLES) -> IndexArray:
    """At most ``limit`` vehicle indices spread evenly over 0..n-1 (first and last included)."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


def _finite(a: ArrayLike) -> FloatArray:
    """Non-finite values become NaN so a diverged run draws gaps instead of breaking autoscale."""
    arr = np.asarray(a, dtype=np.float64)
    return np.where(np.isfinite(arr), arr, np.nan)


def _colors(n_drawn: int) -> list[tuple[float, float, float, float]]:
    """One colour per drawn vehicle: qualitative for a few, a continuous map for many."""
    from matplotlib import colormaps

    if n_drawn <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n_drawn)]
    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.95, n_drawn)]


# ---------------------------------------------------------------- figure plumbing


def _new_figure() -> Figure:
    fig = Figure(
        figsize=(FIG_SIZE_PX[0] / DPI, FIG_SIZE_PX[1] / DPI), dpi=DPI, layout="constrained"
    )
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", dpi=DPI)
    return out


def _style_axis(ax: Axes, ylabel: str, *, xlabel: str | None = None) -> None:
    ax.set_ylabel(ylabel, fontsize=_LABEL_SIZE)
    if xlabel is not None:
        ax.set_xlabel(xlabel, fontsize=_LABEL_SIZE)
    ax.tick_params(labelsize=_TICK_SIZE)
    ax.grid(True, alpha=0.3, linewidth=0.6)


def _note(ax: Axes, text: str) -> None:
    ax.text(
        0.995,
        0.015,
        text,
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=_NOTE_SIZE,
        color="0.35",
    )


def _rally_point_steps(traj: Trajectory) -> tuple[FloatArray, FloatArray] | None:
    """The rally point reduced to its change points: exact for steps-post, and tiny."""
    if traj.x0 is None:
        return None
    x0 = _finite(traj.x0)
    change = np.flatnonzero(np.diff(x0) != 0) + 1
    idx = np.unique(np.concatenate(([0], change, [x0.shape[0] - 1])))
    return np.asarray(traj.t, dtype=np.float64)[idx], x0[idx]


def _draw_true_and_estimate(
    ax: Axes,
    t: FloatArray,
    true: FloatArray,
    estimate: FloatArray,
    vehicles: IndexArray,
    colors: Sequence[tuple[float, float, float, float]],
) -> None:
    """Solid true state and thinner dashed estimate, same colour per vehicle."""
    many = len(vehicles) > MAX_LEGEND_VEHICLES
    for j, i in enumerate(vehicles):
        ax.plot(
            t,
            true[:, i],
            color=colors[j],
            linewidth=1.0 if many else 1.6,
            label=f"vehicle {i + 1}",
        )
        ax.plot(
            t,
            estimate[:, i],
            color=colors[j],
            linewidth=0.7 if many else 1.0,
            linestyle="--",
            label=f"_estimate {i + 1}",
        )


def _draw_state_panels(
    ax_x: Axes,
    ax_v: Axes,
    traj: Trajectory,
    *,
    predicted_stop: float | None,
    show_ylabels: bool = True,
) -> str | None:
    """Fill a position and a velocity axis; return a note when vehicles were left out."""
    idx = _sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    vehicles = _vehicle_indices(traj.n_vehicles)
    colors = _colors(len(vehicles))
    _draw_true_and_estimate(
        ax_x, t, _finite(traj.x[idx]), _finite(traj.x_hat[idx]), vehicles, colors
    )
    _draw_true_and_estimate(
        ax_v, t, _finite(traj.v[idx]), _finite(traj.v_hat[idx]), vehicles, colors
    )
    if predicted_stop is not None:
        ax_x.axhline(
            predicted_stop,
            color="black",
            linestyle="--",
            linewidth=1.4,
            label="predicted stop point",
        )
    steps = _rally_point_steps(traj)
    if steps is not None:
        ax_x.plot(
            steps[0],
            steps[1],
            color="black",
            linestyle="--",
            linewidth=1.4,
            drawstyle="steps-post",
            label="rally point",
        )
    _style_axis(ax_x, "position [m]" if show_ylabels else "")
    _style_axis(ax_v, "velocity [m/s]" if show_ylabels else "", xlabel="time [s]")
    t_end = float(t[-1])
    if t_end > float(t[0]):
        ax_x.set_xlim(float(t[0]), t_end)
    if len(vehicles) < traj.n_vehicles:
        return f"showing {len(vehicles)} of {traj.n_vehicles} vehicles (evenly chosen)"
    return None


def _style_legend_handles() -> list[Line2D]:
    """Proxy entries explaining the line styles (not added to any axis)."""
    return [
        Line2D([], [], color="0.3", linewidth=1.6, label="true (solid)"),
        Line2D([], [], color="0.3", linewidth=1.0, linestyle="--", label=r"estimate (dashed)"),
    ]


def _legend_outside(ax: Axes, n_vehicles: int) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if n_vehicles > MAX_LEGEND_VEHICLES:
        keep = [(h, lab) for h, lab in zip(handles, labels, strict=True) if "vehicle" not in lab]
        handles = [h for h, _ in keep]
        labels = [lab for _, lab in keep]
    for proxy in _style_legend_handles():
        handles.append(proxy)
        labels.append(str(proxy.get_label()))
    # Outside the axes: a legend over converging lines hides the part that matters.
    ax.legend(
        handles,
        labels,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=_TICK_SIZE,
        frameon=False,
    )


# ---------------------------------------------------------------- states (Figs. 5-6, 10)


def _states_figure(traj: Trajectory, *, title: str, predicted_stop: float | None = None) -> Figure:
    """Build the two-panel positions/velocities figure without saving it."""
    _check_trajectory(traj)
    if predicted_stop is not None and not math.isfinite(predicted_stop):
        raise ValueError(f"predicted_stop is {predicted_stop!r}; expected a finite number")
    fig = _new_figure()
    ax_x, ax_v = fig.subplots(2, 1, sharex=True)
    note = _draw_state_panels(ax_x, ax_v, traj, predicted_stop=predicted_stop)
    _legend_outside(ax_x, traj.n_vehicles)
    if note is not None:
        _note(ax_v, note)
    fig.suptitle(title, fontsize=_TITLE_SIZE)
    return fig


def plot_states(
    traj: Trajectory, path: str | Path, *, title: str, predicted_stop: float | None = None
) -> Path:
    """Write the positions/velocities figure (paper Figs. 5-6, 10) as a PNG and return its path.

    Top panel: positions ``x_i`` (solid) and estimates ``x̂_i`` (dashed, same colour);
    bottom panel: velocities ``v_i`` and ``v̂_i``. ``predicted_stop`` draws a dashed black
    horizontal line; a leader-follower run (``traj.x0`` set) draws the rally point as a
    dashed black step line. More than 10 vehicles: no per-vehicle legend; more than 50:
    50 evenly chosen vehicles are drawn and a note says so.
    """
    return _save(_states_figure(traj, title=title, predicted_stop=predicted_stop), path)


# ---------------------------------------------------------------- disturbances (Figs. 9, 11)


def _disturbances_figure(traj: Trajectory, *, title: str) -> Figure:
    """Build the one-panel-per-vehicle disturbance figure without saving it."""
    _check_trajectory(traj)
    n = traj.n_vehicles
    shown = min(n, MAX_DISTURBANCE_PANELS)
    # Up to five panels stack top to bottom like the paper; more go in two columns.
    ncols = 1 if shown <= 5 else 2
    nrows = math.ceil(shown / ncols)
    fig = _new_figure()
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, squeeze=False)).ravel()
    idx = _sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    d = _finite(traj.d[idx])
    d_hat = _finite(traj.d_hat[idx])
    for i in range(shown):
        ax = axes[i]
        ax.plot(t, d[:, i], color="black", linewidth=1.5, label="true $d_i$")
        ax.plot(
            t, d_hat[:, i], color="red", linewidth=1.2, linestyle="--", label=r"estimate $\hat d_i$"
        )
        is_bottom = i + ncols >= shown
        _style_axis(ax, f"$d_{{{i + 1}}}$ [m/s²]", xlabel="time [s]" if is_bottom else None)
        if i == 0:
            # One legend is enough: every panel uses the same two styles.
            ax.legend(loc="upper right", fontsize=_NOTE_SIZE, ncols=2, framealpha=0.9)
        if is_bottom:
            ax.tick_params(labelbottom=True)
    for ax in axes[shown:]:
        ax.set_visible(False)
    if float(t[-1]) > float(t[0]):
        axes[0].set_xlim(float(t[0]), float(t[-1]))
    if shown < n:
        _note(axes[shown - 1], f"showing the first {shown} of {n} vehicles")
    fig.suptitle(title, fontsize=_TITLE_SIZE)
    return fig


def plot_disturbances(traj: Trajectory, path: str | Path, *, title: str) -> Path:
    """Write the disturbances figure (paper Figs. 9, 11) as a PNG and return its path.

    One small panel per vehicle: true ``d_i`` black solid, estimate ``d̂_i`` red dashed.
    More than 10 vehicles: the first 10 are drawn and a note says so.
    """
    return _save(_disturbances_figure(traj, title=title), path)


# ---------------------------------------------------------------- comparison (Figs. 2-3 vs 6)


def _compare_figure(
    a: Trajectory,
    b: Trajectory,
    *,
    labels: tuple[str, str] = ("stationary", "conventional"),
    title: str,
) -> Figure:
    """Build the side-by-side comparison figure without saving it."""
    _check_trajectory(a, f"compare[{labels[0]}]")
    _check_trajectory(b, f"compare[{labels[1]}]")
    fig = _new_figure()
    # Shared time per column only: the baseline drifts, so its y range is its own.
    axes = fig.subplots(2, 2, sharex="col", squeeze=False)
    for col, (traj, label) in enumerate(zip((a, b), labels, strict=True)):
        note = _draw_state_panels(
            axes[0, col], axes[1, col], traj, predicted_stop=None, show_ylabels=col == 0
        )
        axes[0, col].set_title(label, fontsize=_LABEL_SIZE + 1)
        if note is not None:
            _note(axes[1, col], note)
    _legend_outside(axes[0, 1], max(a.n_vehicles, b.n_vehicles))
    fig.suptitle(title, fontsize=_TITLE_SIZE)
    return fig


def plot_compare(
    a: Trajectory,
    b: Trajectory,
    path: str | Path,
    *,
    labels: tuple[str, str] = ("stationary", "conventional"),
    title: str,
) -> Path:
    """Write a side-by-side comparison of two runs (columns ``a | b``) as a PNG.

    Rows are positions and velocities (with dashed estimates); each column shares its
    time axis, the y axes are independent because the conventional baseline drifts.
    """
    return _save(_compare_figure(a, b, labels=labels, title=title), path)


# ---------------------------------------------------------------- convergence metrics


def _convergence_figure(traj: Trajectory, *, title: str) -> Figure:
    """Build the log-scale convergence figure without saving it."""
    _check_trajectory(traj)
    idx = _sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    fig = _new_figure()
    ax = fig.subplots(1, 1)
    spread = np.maximum(_finite(traj.spread[idx]), LOG_FLOOR)
    speed = np.maximum(_finite(traj.max_speed[idx]), LOG_FLOOR)
    ax.plot(t, spread, color="tab:blue", linewidth=1.6, label=r"spread: max $x_i$ − min $x_i$ [m]")
    ax.plot(t, speed, color="tab:orange", linewidth=1.6, label=r"max $|v_i|$ [m/s]")
    if traj.x0 is not None:
        x = _finite(traj.x[idx])
        x0 = _finite(np.asarray(traj.x0)[idx])
        err = np.maximum(np.abs(x - x0[:, None]).max(axis=1), LOG_FLOOR)
        ax.plot(
            t, err, color="tab:green", linewidth=1.4, label=r"tracking error: max $|x_i - x_0|$ [m]"
        )
    ax.set_yscale("log")
    _style_axis(ax, "metric (log scale)", xlabel="time [s]")
    ax.grid(True, which="minor", alpha=0.12, linewidth=0.4)
    if float(t[-1]) > float(t[0]):
        ax.set_xlim(float(t[0]), float(t[-1]))
    # Converging curves fall to the right, so the lower left stays empty.
    ax.legend(loc="lower left", fontsize=_TICK_SIZE + 1)
    fig.suptitle(title, fontsize=_TITLE_SIZE)
    return fig


def plot_summary_metrics(traj: Trajectory, path: str | Path, *, title: str = "convergence") -> Path:
    """Write fleet spread and ``max_i |v_i|`` (log y) versus time as a PNG.

    A leader-follower run (``traj.x0`` set) also shows the tracking error
    ``max_i |x_i - x_0|``. Exact zeros are drawn at 1e-12 (log scale has no zero).
    """
    return _save(_convergence_figure(traj, title=title), path)


# ---------------------------------------------------------------- all figures of a run


def write_run_figures(
    traj: Trajectory,
    out_dir: str | Path,
    *,
    name: str,
    predicted_stop: float | None = None,
    compare: Trajectory | None = None,
) -> list[Path]:
    """Write ``states.png``, ``disturbances.png``, ``convergence.png`` into ``out_dir``.

    With ``compare`` (the conventional baseline of the same scenario) also ``compare.png``
    with ``traj`` on the left. ``name`` titles every figure. Returns the written paths in
    that order; ``out_dir`` is created if missing.
    """
    out = Path(out_dir)
    paths = [
        plot_states(
            traj,
            out / "states.png",
            title=f"{name}: positions and velocities (dashed: estimates)",
            predicted_stop=predicted_stop,
        ),
        plot_disturbances(
            traj,
            out / "disturbances.png",
            title=f"{name}: disturbances (black) and their estimates (red)",
        ),
        plot_summary_metrics(traj, out / "convergence.png", title=f"{name}: convergence"),
    ]
    if compare is not None:
        paths.append(
            plot_compare(
                traj,
                compare,
                out / "compare.png",
                title=f"{name}: stationary consensus vs conventional consensus",
            )
        )
    return paths
