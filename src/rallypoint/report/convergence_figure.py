"""The convergence figure: fleet spread and speeds against the run's convergence criteria.

Two stacked log-scale panels sharing time, one unit each: the position spread (and, for a
leader-follower run, the tracking error ``max_i |x_i - x_0|``) in metres with the spread
tolerance, and ``max_i |v_i|`` in metres per second with the speed tolerance. The settling
time of :func:`rallypoint.model.metrics.settling_time` is a vertical line across both, so
the figure shows the same verdict as ``summary.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rallypoint.model.metrics import Tolerances, settling_time
from rallypoint.model.trajectory import Trajectory
from rallypoint.report.figure_style import (
    LABEL_SIZE,
    LOG_FLOOR,
    NOTE_SIZE,
    REFERENCE_ZORDER,
    TICK_SIZE,
    TITLE_SIZE,
    check_trajectory,
    finite,
    new_figure,
    note,
    sample_indices,
    save_png,
    style_axis,
    time_limits,
)

__all__ = ["SETTLING_GID", "SPEED_TOLERANCE_GID", "SPREAD_TOLERANCE_GID", "plot_summary_metrics"]

# Lets tests (and anyone post-processing the figure) find the criterion lines.
SPREAD_TOLERANCE_GID = "tolerance-spread"
SPEED_TOLERANCE_GID = "tolerance-speed"
SETTLING_GID = "settling-time"

_THRESHOLD_COLOR = "0.15"
_SETTLED_COLOR = "tab:green"


def _threshold(ax: Axes, value: float, label: str, gid: str) -> None:
    line = ax.axhline(
        value,
        color=_THRESHOLD_COLOR,
        linestyle=":",
        linewidth=1.6,
        label=label,
        zorder=REFERENCE_ZORDER,
    )
    line.set_gid(gid)


def _mark_settling(axes: tuple[Axes, Axes], t_settle: float, t_end: float) -> None:
    for k, ax in enumerate(axes):
        line = ax.axvline(
            t_settle,
            color=_SETTLED_COLOR,
            linestyle="--",
            linewidth=1.6,
            label="settling time (within the criteria from then on)" if k == 0 else "_settling",
            zorder=REFERENCE_ZORDER,
        )
        line.set_gid(SETTLING_GID)
        # The shaded span is "inside the criteria from here on", the verdict at a glance.
        ax.axvspan(t_settle, t_end, color=_SETTLED_COLOR, alpha=0.07, linewidth=0)
    axes[0].annotate(
        f"settled at {t_settle:.2f} s",
        xy=(t_settle, 1.0),
        xycoords=("data", "axes fraction"),
        xytext=(-4, -4),
        textcoords="offset points",
        ha="right",
        va="top",
        fontsize=NOTE_SIZE + 1,
        color="darkgreen",
    )


def convergence_figure(
    traj: Trajectory, *, title: str, tolerances: Tolerances | None = None
) -> Figure:
    """Build the convergence figure without saving it (``tolerances`` default: the defaults
    of ``[criteria]``)."""
    check_trajectory(traj)
    tol = tolerances if tolerances is not None else Tolerances()
    idx = sample_indices(traj.t.shape[0])
    t = np.asarray(traj.t, dtype=np.float64)[idx]
    fig = new_figure()
    ax_x, ax_v = fig.subplots(2, 1, sharex=True)
    spread = np.maximum(finite(traj.spread[idx]), LOG_FLOOR)
    speed = np.maximum(finite(traj.max_speed[idx]), LOG_FLOOR)
    ax_x.plot(
        t,
        spread,
        color="tab:blue",
        linewidth=1.6,
        label=r"spread $\mathrm{max}_i\,x_i - \mathrm{min}_i\,x_i$",
    )
    if traj.x0 is not None:
        x = finite(traj.x[idx])
        x0 = finite(np.asarray(traj.x0)[idx])
        err = np.maximum(np.abs(x - x0[:, None]).max(axis=1), LOG_FLOOR)
        ax_x.plot(
            t,
            err,
            color="tab:purple",
            linewidth=1.4,
            label=r"tracking error $\mathrm{max}_i\,|x_i - x_0|$",
        )
        spread_label = f"tolerance (spread and tracking error) {tol.spread:g} m"
    else:
        spread_label = f"spread tolerance {tol.spread:g} m"
    _threshold(ax_x, tol.spread, spread_label, SPREAD_TOLERANCE_GID)
    ax_v.plot(
        t,
        speed,
        color="tab:orange",
        linewidth=1.6,
        label=r"fastest vehicle $\mathrm{max}_i\,|v_i|$",
    )
    _threshold(ax_v, tol.speed, f"speed tolerance {tol.speed:g} m/s", SPEED_TOLERANCE_GID)
    t_settle = settling_time(traj, tol)
    if t_settle is not None:
        _mark_settling((ax_x, ax_v), t_settle, float(t[-1]))
    else:
        note(ax_v, "not settled: the last sample is outside the criteria")
    ylabel_x = "spread, tracking error [m]" if traj.x0 is not None else "position spread [m]"
    for ax, ylabel in ((ax_x, ylabel_x), (ax_v, "speed [m/s]")):
        ax.set_yscale("log")
        style_axis(ax, f"{ylabel}, log scale")
        ax.grid(True, which="minor", alpha=0.12, linewidth=0.4)
        # Converging curves fall to the right, so the lower left stays empty.
        ax.legend(loc="lower left", fontsize=TICK_SIZE + 1, framealpha=0.9)
    ax_v.set_xlabel("time [s]", fontsize=LABEL_SIZE)
    time_limits(ax_x, t)
    fig.suptitle(title, fontsize=TITLE_SIZE)
    return fig


def plot_summary_metrics(
    traj: Trajectory,
    path: str | Path,
    *,
    title: str = "convergence",
    tolerances: Tolerances | None = None,
) -> Path:
    """Write the convergence figure as a PNG and return its path.

    Top: fleet spread (leader-follower, ``traj.x0`` set: also the tracking error
    ``max_i |x_i - x_0|``) [m]; bottom: ``max_i |v_i|`` [m/s]; both log scale, exact zeros
    drawn at 1e-12. Dotted lines are the ``tolerances`` (pass the scenario's
    ``[criteria]``; default: the defaults), the dashed green line the settling time of
    :func:`rallypoint.model.metrics.settling_time` when the run settled.
    """
    return save_png(convergence_figure(traj, title=title, tolerances=tolerances), path)
