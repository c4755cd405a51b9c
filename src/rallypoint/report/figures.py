"""Paper-style PNG figures of a recorded fleet trajectory (states, disturbances, comparisons).

The layouts follow the paper's Section 5 figures: stacked position/velocity panels with
dashed estimates (Figs. 5-6, 10), one panel per vehicle for disturbances (Figs. 9, 11),
and a side-by-side stationary vs conventional comparison (Figs. 2-3 vs 6). The
convergence figure lives in :mod:`rallypoint.report.convergence_figure`, the shared
styling in :mod:`rallypoint.report.figure_style`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from rallypoint.model.metrics import Tolerances
from rallypoint.model.trajectory import FloatArray, Trajectory
from rallypoint.report.convergence_figure import plot_summary_metrics
from rallypoint.report.figure_style import (
    LABEL_SIZE,
    MAX_LEGEND_VEHICLES,
    MAX_PLOT_SAMPLES,
    NOTE_SIZE,
    REFERENCE_ZORDER,
    TICK_SIZE,
    TITLE_SIZE,
    IndexArray,
    check_trajectory,
    finite,
    new_figure,
    note,
    sample_indices,
    save_png,
    style_axis,
    time_limits,
    vehicle_colors,
    vehicle_indices,
)

__all__ = [
    "MAX_PLOT_SAMPLES",
    "PREDICTED_STOP_GID",
    "TRUE_VALUE_GID",
    "plot_compare",
    "plot_disturbances",
    "plot_states",
    "plot_summary_metrics",
    "write_run_figures",
]

MAX_DISTURBANCE_PANELS = 10
PREDICTED_STOP_GID = "predicted-stop"
# The value tag of a constant true disturbance, at the right end of its line.
TRUE_VALUE_GID = "true-value"
# Head- and footroom of a disturbance panel, as a fraction of its data range: the true line
# of a constant disturbance is often the extreme, and must not sit on the border.
_DISTURBANCE_PAD = 0.12

_TRUE_STYLE = "true (solid)"
_ESTIMATE_STYLE = "estimate (dashed)"

# ---------------------------------------------------------------- states panels


def _rally_point_steps(traj: Trajectory) -> tuple[FloatArray, FloatArray] | None:
    """The rally point reduced to its change points: exact for steps-post, and tiny."""
    if traj.x0 is None:
        return None
    x0 = finite(traj.x0)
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


def predicted_stop_label(value: float) -> str:
    """Legend text of the predicted stop point line, with its value."""
    return f"predicted stop point {value:.3f} m"


def _draw_state_panels(
    ax_x: Axes,
    ax_v: Axes,
    traj: Trajectory,
    *,
    predicted_stop: float | None,
) -> str | None:
    """Fill a position and a velocity axis; return a note when vehicles were left out."""
    idx = sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    vehicles = vehicle_indices(traj.n_vehicles)
    colors = vehicle_colors(len(vehicles))
    _draw_true_and_estimate(ax_x, t, finite(traj.x[idx]), finite(traj.x_hat[idx]), vehicles, colors)
    _draw_true_and_estimate(ax_v, t, finite(traj.v[idx]), finite(traj.v_hat[idx]), vehicles, colors)
    if predicted_stop is not None:
        line = ax_x.axhline(
            predicted_stop,
            color="black",
            linestyle="--",
            linewidth=1.4,
            label=predicted_stop_label(predicted_stop),
            zorder=REFERENCE_ZORDER,
        )
        line.set_gid(PREDICTED_STOP_GID)
        # Named on the line as well: the legend may be a column away (comparison figure).
        ax_x.annotate(
            predicted_stop_label(predicted_stop),
            xy=(1.0, predicted_stop),
            xycoords=("axes fraction", "data"),
            xytext=(-6, 4),
            textcoords="offset points",
            ha="right",
            va="bottom",
            fontsize=NOTE_SIZE + 1,
            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none"},
            zorder=REFERENCE_ZORDER + 1,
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
            label="rally point $x_0$",
            zorder=REFERENCE_ZORDER,
        )
    style_axis(ax_x, "position [m]")
    style_axis(ax_v, "velocity [m/s]", xlabel="time [s]")
    time_limits(ax_x, t)
    if len(vehicles) < traj.n_vehicles:
        return f"showing {len(vehicles)} of {traj.n_vehicles} vehicles (evenly chosen)"
    return None


def _style_legend_handles() -> list[Line2D]:
    """Proxy entries explaining the line styles (not added to any axis)."""
    return [
        Line2D([], [], color="0.3", linewidth=1.6, label=_TRUE_STYLE),
        Line2D([], [], color="0.3", linewidth=1.0, linestyle="--", label=_ESTIMATE_STYLE),
    ]


def _legend_outside(ax: Axes, n_vehicles: int, extra: Sequence[Axes] = ()) -> None:
    """One legend right of ``ax``: its vehicles and reference lines, those of ``extra``."""
    handles, labels = ax.get_legend_handles_labels()
    for other in extra:
        for h, lab in zip(*other.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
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
        fontsize=TICK_SIZE,
        frameon=False,
    )


def _check_predicted_stop(predicted_stop: float | None) -> None:
    if predicted_stop is not None and not math.isfinite(predicted_stop):
        raise ValueError(f"predicted_stop is {predicted_stop!r}; expected a finite number")


# ---------------------------------------------------------------- states (Figs. 5-6, 10)


def _states_figure(traj: Trajectory, *, title: str, predicted_stop: float | None = None) -> Figure:
    """Build the two-panel positions/velocities figure without saving it."""
    check_trajectory(traj)
    _check_predicted_stop(predicted_stop)
    fig = new_figure()
    ax_x, ax_v = fig.subplots(2, 1, sharex=True)
    msg = _draw_state_panels(ax_x, ax_v, traj, predicted_stop=predicted_stop)
    _legend_outside(ax_x, traj.n_vehicles)
    if msg is not None:
        note(ax_v, msg)
    fig.suptitle(title, fontsize=TITLE_SIZE)
    return fig


def plot_states(
    traj: Trajectory, path: str | Path, *, title: str, predicted_stop: float | None = None
) -> Path:
    """Write the positions/velocities figure (paper Figs. 5-6, 10) as a PNG and return its path.

    Top panel: positions ``x_i`` (solid) and estimates ``x̂_i`` (dashed, same colour);
    bottom panel: velocities ``v_i`` and ``v̂_i``. ``predicted_stop`` draws a dashed black
    horizontal line labelled with its value; a leader-follower run (``traj.x0`` set) draws
    the rally point as a dashed black step line. More than 10 vehicles: no per-vehicle
    legend; more than 50: 50 evenly chosen vehicles are drawn and a note says so.
    """
    return save_png(_states_figure(traj, title=title, predicted_stop=predicted_stop), path)


# ---------------------------------------------------------------- disturbances (Figs. 9, 11)


def _pad_and_tag(ax: Axes, true: FloatArray, estimate: FloatArray) -> None:
    """Keep both curves off the border and, for a constant truth, tag its value."""
    both = np.concatenate((true[np.isfinite(true)], estimate[np.isfinite(estimate)]))
    if both.size:
        lo, hi = float(both.min()), float(both.max())
        pad = _DISTURBANCE_PAD * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.5
        ax.set_ylim(lo - pad, hi + pad)
    ax.yaxis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]))
    ok = true[np.isfinite(true)]
    if ok.size and float(np.ptp(ok)) == 0.0:
        value = float(ok[0])
        tag = ax.annotate(
            f"{value:.4g}",
            xy=(1.0, value),
            xycoords=("axes fraction", "data"),
            xytext=(4, 0),
            textcoords="offset points",
            ha="left",
            va="center",
            fontsize=NOTE_SIZE + 1,
            fontweight="bold",
        )
        tag.set_gid(TRUE_VALUE_GID)


def _disturbances_figure(traj: Trajectory, *, title: str) -> Figure:
    """Build the one-panel-per-vehicle disturbance figure without saving it."""
    check_trajectory(traj)
    n = traj.n_vehicles
    shown = min(n, MAX_DISTURBANCE_PANELS)
    # Up to five panels stack top to bottom like the paper; more go in two columns.
    ncols = 1 if shown <= 5 else 2
    nrows = math.ceil(shown / ncols)
    fig = new_figure()
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, squeeze=False)).ravel()
    idx = sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    d = finite(traj.d[idx])
    d_hat = finite(traj.d_hat[idx])
    for i in range(shown):
        ax = axes[i]
        ax.plot(t, d[:, i], color="black", linewidth=1.5, label=r"true $d_i$")
        ax.plot(
            t, d_hat[:, i], color="red", linewidth=1.2, linestyle="--", label=r"estimate $\hat d_i$"
        )
        _pad_and_tag(ax, d[:, i], d_hat[:, i])
        is_bottom = i + ncols >= shown
        style_axis(ax, f"$d_{{{i + 1}}}$ [m/s²]", xlabel="time [s]" if is_bottom else None)
        if is_bottom:
            ax.tick_params(labelbottom=True)
        if i == 0:
            # One legend is enough: every panel uses the same two styles.
            ax.legend(loc="upper right", fontsize=NOTE_SIZE, ncols=2, framealpha=0.9)
    for ax in axes[shown:]:
        ax.set_visible(False)
    time_limits(axes[0], t)
    if shown < n:
        note(axes[shown - 1], f"showing the first {shown} of {n} vehicles")
    fig.suptitle(title, fontsize=TITLE_SIZE)
    return fig


def plot_disturbances(traj: Trajectory, path: str | Path, *, title: str) -> Path:
    """Write the disturbances figure (paper Figs. 9, 11) as a PNG and return its path.

    One small panel per vehicle: true ``d_i`` black solid, estimate ``d̂_i`` red dashed; a
    constant true disturbance has its value written at the right end of its line. More than
    10 vehicles: the first 10 are drawn and a note says so.
    """
    return save_png(_disturbances_figure(traj, title=title), path)


# ---------------------------------------------------------------- comparison (Figs. 2-3 vs 6)


def _compare_figure(
    a: Trajectory,
    b: Trajectory,
    *,
    labels: tuple[str, str] = ("stationary", "conventional"),
    title: str,
    predicted_stop: float | None = None,
) -> Figure:
    """Build the side-by-side comparison figure without saving it."""
    check_trajectory(a, f"compare[{labels[0]}]")
    check_trajectory(b, f"compare[{labels[1]}]")
    _check_predicted_stop(predicted_stop)
    fig = new_figure()
    # Shared time per column only: the baseline drifts, so its y range is its own (and so
    # each column carries its own y labels).
    axes = fig.subplots(2, 2, sharex="col", squeeze=False)
    for col, (traj, label) in enumerate(zip((a, b), labels, strict=True)):
        msg = _draw_state_panels(
            axes[0, col],
            axes[1, col],
            traj,
            predicted_stop=predicted_stop if col == 0 else None,
        )
        axes[0, col].set_title(label, fontsize=LABEL_SIZE + 1)
        if msg is not None:
            note(axes[1, col], msg)
    _legend_outside(axes[0, 1], max(a.n_vehicles, b.n_vehicles), extra=[axes[0, 0]])
    fig.suptitle(title, fontsize=TITLE_SIZE)
    return fig


def plot_compare(
    a: Trajectory,
    b: Trajectory,
    path: str | Path,
    *,
    labels: tuple[str, str] = ("stationary", "conventional"),
    title: str,
    predicted_stop: float | None = None,
) -> Path:
    """Write a side-by-side comparison of two runs (columns ``a | b``) as a PNG.

    Rows are positions and velocities (with dashed estimates); each column shares its
    time axis, the y axes are independent because the conventional baseline drifts.
    ``predicted_stop`` (the stop point of run ``a``) is drawn dashed in ``a``'s position
    panel only: the baseline has no stop point.
    """
    return save_png(
        _compare_figure(a, b, labels=labels, title=title, predicted_stop=predicted_stop), path
    )


# ---------------------------------------------------------------- all figures of a run


def write_run_figures(
    traj: Trajectory,
    out_dir: str | Path,
    *,
    name: str,
    predicted_stop: float | None = None,
    compare: Trajectory | None = None,
    tolerances: Tolerances | None = None,
) -> list[Path]:
    """Write ``states.png``, ``disturbances.png``, ``convergence.png`` into ``out_dir``.

    With ``compare`` (the conventional baseline of the same scenario) also ``compare.png``
    with ``traj`` on the left. ``name`` titles every figure; ``tolerances`` (the scenario's
    ``[criteria]``, default: the defaults) are drawn on the convergence figure. Returns the
    written paths in that order; ``out_dir`` is created if missing.
    """
    out = Path(out_dir)
    paths = [
        plot_states(
            traj,
            out / "states.png",
            title=f"{name}: positions and velocities of every vehicle (solid: true, "
            "dashed: the vehicle's own estimate)",
            predicted_stop=predicted_stop,
        ),
        plot_disturbances(
            traj,
            out / "disturbances.png",
            title=f"{name}: unknown disturbance of each vehicle (black) and its estimate (red)",
        ),
        plot_summary_metrics(
            traj,
            out / "convergence.png",
            title=f"{name}: convergence to stationary consensus against the criteria",
            tolerances=tolerances,
        ),
    ]
    if compare is not None:
        paths.append(
            plot_compare(
                traj,
                compare,
                out / "compare.png",
                labels=("stationary consensus (stops)", "conventional consensus (drifts)"),
                title=f"{name}: stationary consensus vs the conventional baseline "
                "(paper §5.2), same scenario",
                predicted_stop=predicted_stop,
            )
        )
    return paths
