"""Tests for the paper-style PNG figures (rallypoint.report.figures)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg
from matplotlib.axes import Axes
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from rallypoint.model.metrics import Tolerances, settling_time
from rallypoint.model.trajectory import Trajectory
from rallypoint.report import (
    plot_compare,
    plot_disturbances,
    plot_states,
    plot_summary_metrics,
    write_run_figures,
)
from rallypoint.report.convergence_figure import (
    SETTLING_GID,
    SPEED_TOLERANCE_GID,
    SPREAD_TOLERANCE_GID,
)
from rallypoint.report.convergence_figure import convergence_figure as _convergence_figure
from rallypoint.report.figures import (
    MAX_PLOT_SAMPLES,
    PREDICTED_STOP_GID,
    TRUE_VALUE_GID,
    _compare_figure,
    _disturbances_figure,
    _states_figure,
    predicted_stop_label,
)

STOP = 40.0


def make_trajectory(
    *,
    k: int = 2000,
    n: int = 5,
    t_end: float = 20.0,
    drift: float = 0.0,
    rally: bool = False,
) -> Trajectory:
    """Damped cosines converging to STOP (or drifting quadratically), estimates converging."""
    t = np.linspace(0.0, t_end, k)
    start = np.linspace(-30.0, 20.0, n)
    phase = np.linspace(0.0, 2.0, n)
    x = STOP + (start - STOP) * np.exp(-0.4 * t)[:, None] * np.cos(0.8 * t[:, None] + phase)
    x = x + drift * t[:, None] ** 2
    v = np.gradient(x, t, axis=0)
    fade = np.exp(-1.5 * t)[:, None]
    x_hat = x + 5.0 * fade
    v_hat = v - 3.0 * fade
    d = np.tile(np.arange(1.0, n + 1.0), (k, 1))
    d_hat = d * (1.0 - np.exp(-t)[:, None])
    x0 = np.where((t // 5.0) % 2 == 0, 10.0, -10.0) if rally else None
    return Trajectory(t=t, x=x, v=v, x_hat=x_hat, v_hat=v_hat, d=d, d_hat=d_hat, u=-d, x0=x0)


def read_png(path: Path) -> np.ndarray:
    img = np.asarray(mpimg.imread(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img


def non_white_fraction(img: np.ndarray) -> float:
    return float((img[:, :, :3].min(axis=2) < 0.9).mean())


def lines_with_label(ax: Axes, label: str) -> list[Line2D]:
    return [ln for ln in ax.get_lines() if ln.get_label() == label]


def lines_with_gid(ax: Axes, gid: str) -> list[Line2D]:
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


# A unit in brackets at the end, or before a trailing remark: "speed [m/s], log scale".
UNIT = re.compile(r"\[[^\]]+\]")


def assert_units_on_every_axis(fig: Figure) -> None:
    """Every visible panel: a y label with a unit; an x label with a unit where time is
    labelled (shared-x panels label the bottom row only, which must exist)."""
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert visible
    for ax in visible:
        assert UNIT.search(ax.get_ylabel()), f"y label {ax.get_ylabel()!r} has no [unit]"
        if ax.get_xlabel():
            assert UNIT.search(ax.get_xlabel()), f"x label {ax.get_xlabel()!r} has no [unit]"
    assert any(ax.get_xlabel() == "time [s]" for ax in visible)
    # Every panel shows time ticks or shares them with a labelled panel of its column.
    for ax in visible:
        shared = ax.get_shared_x_axes().get_siblings(ax)
        assert any(o.get_xlabel() == "time [s]" for o in shared if o.get_visible())


# ---------------------------------------------------------------- files on disk


@pytest.mark.slow
def test_write_run_figures_writes_four_valid_pngs(tmp_path: Path) -> None:
    traj = make_trajectory()
    baseline = make_trajectory(drift=0.5)
    out = tmp_path / "run" / "figs"  # does not exist yet: must be created
    paths = write_run_figures(traj, out, name="demo", predicted_stop=STOP, compare=baseline)
    assert [p.name for p in paths] == [
        "states.png",
        "disturbances.png",
        "convergence.png",
        "compare.png",
    ]
    for p in paths:
        assert p.parent == out
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = read_png(p)
        assert abs(img.shape[1] - 1400) <= 2 and abs(img.shape[0] - 900) <= 2
        # Drawn content, not a blank canvas, but still mostly white paper.
        assert 0.01 < non_white_fraction(img) < 0.6, p.name
    # Coloured vehicle lines in the states figure, red estimates in the disturbances one.
    states = read_png(paths[0])[:, :, :3]
    assert float((states.max(axis=2) - states.min(axis=2) > 0.3).mean()) > 0.005
    dist = read_png(paths[1])[:, :, :3]
    red = (dist[:, :, 0] > 0.8) & (dist[:, :, 1] < 0.3) & (dist[:, :, 2] < 0.3)
    assert int(red.sum()) > 2000


@pytest.mark.slow
def test_write_run_figures_without_compare_writes_three(tmp_path: Path) -> None:
    paths = write_run_figures(make_trajectory(), tmp_path, name="demo")
    assert sorted(p.name for p in paths) == ["convergence.png", "disturbances.png", "states.png"]
    assert not (tmp_path / "compare.png").exists()


@pytest.mark.slow
def test_each_public_plot_returns_its_path(tmp_path: Path) -> None:
    traj = make_trajectory()
    got = [
        plot_states(traj, tmp_path / "a.png", title="t"),
        plot_disturbances(traj, tmp_path / "b.png", title="t"),
        plot_compare(traj, traj, tmp_path / "c.png", title="t"),
        plot_summary_metrics(traj, str(tmp_path / "d.png")),
    ]
    assert got == [tmp_path / n for n in ("a.png", "b.png", "c.png", "d.png")]
    assert all(p.stat().st_size > 10_000 for p in got)


# ---------------------------------------------------------------- states figure


def test_states_figure_lines_and_predicted_stop() -> None:
    n = 5
    traj = make_trajectory(n=n)
    fig = _states_figure(traj, title="Fig. 6", predicted_stop=STOP)
    ax_x, ax_v = fig.axes
    assert len(ax_x.get_lines()) == 2 * n + 1
    assert len(ax_v.get_lines()) == 2 * n
    (stop,) = lines_with_gid(ax_x, PREDICTED_STOP_GID)
    assert stop.get_label() == "predicted stop point 40.000 m"
    assert np.allclose(np.asarray(stop.get_ydata(), dtype=float), STOP)
    assert stop.get_linestyle() == "--"
    assert to_rgba(stop.get_color()) == to_rgba("black")
    # Vehicle 3: solid truth then dashed estimate in the same colour, data unchanged.
    (true3,) = lines_with_label(ax_x, "vehicle 3")
    est3 = ax_x.get_lines()[ax_x.get_lines().index(true3) + 1]
    assert true3.get_linestyle() == "-" and est3.get_linestyle() == "--"
    assert true3.get_color() == est3.get_color()
    assert est3.get_linewidth() < true3.get_linewidth()
    np.testing.assert_allclose(np.asarray(true3.get_ydata()), traj.x[:, 2])
    np.testing.assert_allclose(np.asarray(est3.get_ydata()), traj.x_hat[:, 2])
    colours = {to_rgba(ln.get_color()) for ln in ax_x.get_lines()[: 2 * n : 2]}
    assert len(colours) == n
    legend = ax_x.get_legend()
    assert legend is not None
    texts = [t.get_text() for t in legend.get_texts()]
    assert [f"vehicle {i}" for i in range(1, n + 1)] == texts[:n]
    assert predicted_stop_label(STOP) in texts
    assert ax_x.get_ylabel() == "position [m]"
    assert ax_v.get_ylabel() == "velocity [m/s]"
    assert ax_v.get_xlabel() == "time [s]"
    assert fig.get_suptitle() == "Fig. 6"


def test_states_figure_without_prediction_has_2n_lines() -> None:
    fig = _states_figure(make_trajectory(n=3), title="x")
    assert [len(ax.get_lines()) for ax in fig.axes] == [6, 6]


def test_rally_point_is_a_dashed_black_step_line_at_change_points() -> None:
    traj = make_trajectory(k=4001, t_end=20.0, rally=True)
    fig = _states_figure(traj, title="Fig. 10")
    ax_x = fig.axes[0]
    (rally,) = lines_with_label(ax_x, "rally point $x_0$")
    assert rally.get_drawstyle() == "steps-post"
    assert rally.get_linestyle() == "--"
    assert to_rgba(rally.get_color()) == to_rgba("black")
    xs = np.asarray(rally.get_xdata(), dtype=float)
    ys = np.asarray(rally.get_ydata(), dtype=float)
    # Square wave of period 10 s over 20 s: start, changes at 5, 10, 15, and the end.
    assert len(xs) == 5
    np.testing.assert_allclose(xs[[0, -1]], [0.0, 20.0])
    np.testing.assert_allclose(xs[1:4], [5.0, 10.0, 15.0], atol=0.01)
    np.testing.assert_allclose(ys, [10.0, -10.0, 10.0, -10.0, 10.0])
    assert len(ax_x.get_lines()) == 2 * traj.n_vehicles + 1


def test_many_vehicles_draw_fifty_without_vehicle_legend_and_say_so() -> None:
    n = 120
    fig = _states_figure(make_trajectory(k=300, n=n), title="big", predicted_stop=STOP)
    ax_x, ax_v = fig.axes
    assert len(ax_x.get_lines()) == 2 * 50 + 1
    assert len(ax_v.get_lines()) == 2 * 50
    labels = {ln.get_label() for ln in ax_x.get_lines()}
    assert "vehicle 1" in labels and f"vehicle {n}" in labels  # first and last kept
    legend = ax_x.get_legend()
    assert legend is not None
    texts = [t.get_text() for t in legend.get_texts()]
    assert not any(t.startswith("vehicle") for t in texts)
    assert predicted_stop_label(STOP) in texts
    notes = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any("50 of 120" in s for s in notes)


def test_eleven_vehicles_all_drawn_but_no_vehicle_legend() -> None:
    fig = _states_figure(make_trajectory(k=300, n=11), title="x")
    ax_x = fig.axes[0]
    assert len(ax_x.get_lines()) == 22
    legend = ax_x.get_legend()
    assert legend is not None
    assert not any(t.get_text().startswith("vehicle") for t in legend.get_texts())
    assert not any(t.get_text() for ax in fig.axes for t in ax.texts)


def test_long_runs_are_strided_but_keep_the_last_sample() -> None:
    k = 12_345
    traj = make_trajectory(k=k)
    fig = _states_figure(traj, title="long")
    for ax in fig.axes:
        for ln in ax.get_lines():
            xs = np.asarray(ln.get_xdata(), dtype=float)
            assert len(xs) <= MAX_PLOT_SAMPLES + 1
            assert len(xs) > MAX_PLOT_SAMPLES // 2
            assert xs[0] == traj.t[0] and xs[-1] == traj.t[-1]
    (true1,) = lines_with_label(fig.axes[0], "vehicle 1")
    assert float(np.asarray(true1.get_ydata())[-1]) == traj.x[-1, 0]


def test_short_runs_are_not_strided() -> None:
    traj = make_trajectory(k=MAX_PLOT_SAMPLES)
    fig = _states_figure(traj, title="x")
    assert np.asarray(fig.axes[0].get_lines()[0].get_xdata()).shape == (MAX_PLOT_SAMPLES,)


def test_non_finite_values_become_gaps() -> None:
    traj = make_trajectory(k=100)
    x = traj.x.copy()
    x[50:, 0] = np.inf
    bad = Trajectory(traj.t, x, traj.v, traj.x_hat, traj.v_hat, traj.d, traj.d_hat, traj.u)
    fig = _states_figure(bad, title="x")
    (true1,) = lines_with_label(fig.axes[0], "vehicle 1")
    ys = np.asarray(true1.get_ydata(), dtype=float)
    assert np.isnan(ys[50:]).all() and np.isfinite(ys[:50]).all()
    assert np.isfinite(fig.axes[0].get_ylim()).all()


# ---------------------------------------------------------------- disturbances figure


def test_disturbance_panels_black_truth_red_dashed_estimate() -> None:
    n = 5
    traj = make_trajectory(n=n)
    fig = _disturbances_figure(traj, title="Fig. 9")
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == n
    for i, ax in enumerate(visible):
        true, est = ax.get_lines()
        assert to_rgba(true.get_color()) == to_rgba("black") and true.get_linestyle() == "-"
        assert to_rgba(est.get_color()) == to_rgba("red") and est.get_linestyle() == "--"
        np.testing.assert_allclose(np.asarray(true.get_ydata()), traj.d[:, i])
        np.testing.assert_allclose(np.asarray(est.get_ydata()), traj.d_hat[:, i])
        assert f"d_{{{i + 1}}}" in ax.get_ylabel() and "[m/s²]" in ax.get_ylabel()
    assert visible[-1].get_xlabel() == "time [s]"


def test_disturbances_of_many_vehicles_show_first_ten_and_a_note() -> None:
    traj = make_trajectory(k=200, n=13)
    fig = _disturbances_figure(traj, title="x")
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 10
    last_true = visible[-1].get_lines()[0]
    np.testing.assert_allclose(np.asarray(last_true.get_ydata()), traj.d[:, 9])
    notes = [t.get_text() for ax in visible for t in ax.texts]
    assert any("10 of 13" in s for s in notes)


def test_seven_vehicles_use_two_columns_and_hide_the_spare_panel() -> None:
    fig = _disturbances_figure(make_trajectory(k=200, n=7), title="x")
    assert len(fig.axes) == 8
    assert sum(ax.get_visible() for ax in fig.axes) == 7


# ---------------------------------------------------------------- comparison figure


def test_compare_columns_share_time_not_position() -> None:
    a = make_trajectory(n=4)
    b = make_trajectory(n=4, drift=0.5, t_end=30.0)
    fig = _compare_figure(a, b, labels=("ours", "theirs"), title="Figs. 3 vs 6")
    assert len(fig.axes) == 4
    ax_xa, ax_xb, ax_va, ax_vb = fig.axes
    assert ax_xa.get_title() == "ours" and ax_xb.get_title() == "theirs"
    assert fig.get_suptitle() == "Figs. 3 vs 6"
    assert ax_xa.get_shared_x_axes().joined(ax_xa, ax_va)
    assert ax_xb.get_shared_x_axes().joined(ax_xb, ax_vb)
    assert not ax_xa.get_shared_x_axes().joined(ax_xa, ax_xb)
    assert not ax_xa.get_shared_y_axes().joined(ax_xa, ax_xb)
    assert ax_xa.get_xlim()[1] == pytest.approx(20.0)
    assert ax_xb.get_xlim()[1] == pytest.approx(30.0)
    # The drifting baseline reaches far above the stationary run's range.
    assert ax_xb.get_ylim()[1] > 400.0 > ax_xa.get_ylim()[1]
    assert all(len(ax.get_lines()) == 8 for ax in fig.axes)
    (b_true2,) = lines_with_label(ax_xb, "vehicle 2")
    np.testing.assert_allclose(np.asarray(b_true2.get_ydata()), b.x[:, 1])


def test_compare_rejects_a_bad_second_run_naming_it() -> None:
    a = make_trajectory(k=50)
    b = make_trajectory(k=50)
    bad = Trajectory(b.t, b.x, b.v[:-1], b.x_hat, b.v_hat, b.d, b.d_hat, b.u)
    with pytest.raises(ValueError, match=r"compare\[conventional\].*Trajectory\.v has shape"):
        _compare_figure(a, bad, title="x")


# ---------------------------------------------------------------- convergence figure


def test_convergence_plots_spread_and_speed_on_log_axes_with_units() -> None:
    traj = make_trajectory()
    fig = _convergence_figure(traj, title="conv")
    ax_x, ax_v = fig.axes
    assert ax_x.get_yscale() == ax_v.get_yscale() == "log"
    assert ax_x.get_shared_x_axes().joined(ax_x, ax_v)
    (spread,) = lines_with_label(ax_x, r"spread $\mathrm{max}_i\,x_i - \mathrm{min}_i\,x_i$")
    np.testing.assert_allclose(np.asarray(spread.get_ydata()), np.maximum(traj.spread, 1e-12))
    speed = ax_v.get_lines()[0]
    np.testing.assert_allclose(np.asarray(speed.get_ydata()), np.maximum(traj.max_speed, 1e-12))
    # One unit per axis, not "metric" over metres and metres per second.
    assert "[m]" in ax_x.get_ylabel() and "[m/s]" not in ax_x.get_ylabel()
    assert "[m/s]" in ax_v.get_ylabel()
    assert ax_v.get_xlabel() == "time [s]"


@pytest.mark.parametrize(
    "tol", [Tolerances(), Tolerances(spread=0.2, speed=3e-2, stop_error=1.0)], ids=str
)
def test_convergence_draws_the_tolerances_at_their_values(tol: Tolerances) -> None:
    fig = _convergence_figure(make_trajectory(), title="conv", tolerances=tol)
    ax_x, ax_v = fig.axes
    (spread_tol,) = lines_with_gid(ax_x, SPREAD_TOLERANCE_GID)
    (speed_tol,) = lines_with_gid(ax_v, SPEED_TOLERANCE_GID)
    assert list(spread_tol.get_ydata()) == pytest.approx([tol.spread] * 2)
    assert list(speed_tol.get_ydata()) == pytest.approx([tol.speed] * 2)
    assert f"{tol.spread:g} m" in str(spread_tol.get_label())
    assert f"{tol.speed:g} m/s" in str(speed_tol.get_label())
    # Both thresholds are inside the visible range (a line off the axis shows nothing).
    assert ax_x.get_ylim()[0] < tol.spread < ax_x.get_ylim()[1]
    assert ax_v.get_ylim()[0] < tol.speed < ax_v.get_ylim()[1]
    legend_texts = [t.get_text() for ax in (ax_x, ax_v) for t in ax.get_legend().get_texts()]
    assert str(spread_tol.get_label()) in legend_texts
    assert str(speed_tol.get_label()) in legend_texts


def test_convergence_marks_the_settling_time_of_the_metrics() -> None:
    traj = make_trajectory(t_end=40.0, k=4000)
    tol = Tolerances(spread=0.05, speed=0.05)
    expected = settling_time(traj, tol)
    assert expected is not None and 5.0 < expected < 35.0  # a real crossing, not t0 or the end
    fig = _convergence_figure(traj, title="conv", tolerances=tol)
    for ax in fig.axes:
        (mark,) = lines_with_gid(ax, SETTLING_GID)
        assert list(mark.get_xdata()) == pytest.approx([expected] * 2)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert f"settled at {expected:.2f} s" in texts
    # Tighter criteria settle later, and the mark moves with them.
    tight = Tolerances(spread=1e-4, speed=1e-4)
    later = settling_time(traj, tight)
    assert later is not None and later > expected
    fig = _convergence_figure(traj, title="conv", tolerances=tight)
    (mark,) = lines_with_gid(fig.axes[1], SETTLING_GID)
    assert float(np.asarray(mark.get_xdata())[0]) == pytest.approx(later)


def test_convergence_without_settling_says_so_and_draws_no_mark() -> None:
    traj = make_trajectory(drift=0.5)
    fig = _convergence_figure(traj, title="conv")
    assert not any(lines_with_gid(ax, SETTLING_GID) for ax in fig.axes)
    assert any("not settled" in t.get_text() for t in fig.axes[1].texts)


def test_convergence_adds_tracking_error_for_leader_follower() -> None:
    traj = make_trajectory(rally=True)
    assert traj.x0 is not None
    ax_x, _ = _convergence_figure(traj, title="conv").axes
    (err,) = lines_with_label(ax_x, r"tracking error $\mathrm{max}_i\,|x_i - x_0|$")
    np.testing.assert_allclose(
        np.asarray(err.get_ydata(), dtype=float), np.abs(traj.x - traj.x0[:, None]).max(axis=1)
    )
    assert "tracking error" in ax_x.get_ylabel()


def test_identical_vehicles_have_zero_spread_drawn_at_floor() -> None:
    traj = make_trajectory(k=100, n=1)
    ax_x, _ = _convergence_figure(traj, title="one").axes
    assert np.all(np.asarray(ax_x.get_lines()[0].get_ydata()) == 1e-12)


# ---------------------------------------------------------------- every figure


def test_every_panel_of_every_figure_has_units_on_both_axes() -> None:
    lf = make_trajectory(rally=True)
    figs = [
        _states_figure(make_trajectory(), title="s", predicted_stop=STOP),
        _states_figure(lf, title="s"),
        _disturbances_figure(make_trajectory(n=7), title="d"),
        _compare_figure(make_trajectory(), make_trajectory(drift=0.5), title="c"),
        _convergence_figure(make_trajectory(), title="c"),
        _convergence_figure(lf, title="c"),
    ]
    for fig in figs:
        assert_units_on_every_axis(fig)
        assert fig.get_suptitle()


def test_compare_draws_the_predicted_stop_in_the_stationary_column_only() -> None:
    a = make_trajectory()
    b = make_trajectory(drift=0.5)
    fig = _compare_figure(a, b, title="c", predicted_stop=STOP)
    ax_xa, ax_xb, _, ax_vb = fig.axes
    (stop,) = lines_with_gid(ax_xa, PREDICTED_STOP_GID)
    assert list(stop.get_ydata()) == pytest.approx([STOP, STOP])
    assert stop.get_linestyle() == "--"
    assert stop.get_label() == predicted_stop_label(STOP)
    assert not lines_with_gid(ax_xb, PREDICTED_STOP_GID)
    # Labelled on the line, since the legend sits beside the other column.
    assert predicted_stop_label(STOP) in [t.get_text() for t in ax_xa.texts]
    legend = ax_xb.get_legend()
    assert legend is not None
    assert predicted_stop_label(STOP) in [t.get_text() for t in legend.get_texts()]
    # Independent y ranges, so each column names its own axes.
    assert ax_xb.get_ylabel() == "position [m]" and ax_vb.get_ylabel() == "velocity [m/s]"
    with pytest.raises(ValueError, match="predicted_stop is inf"):
        _compare_figure(a, b, title="c", predicted_stop=float("inf"))


@pytest.mark.slow
def test_write_run_figures_passes_the_stop_point_to_compare_and_tolerances_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rallypoint.report.figures as figures

    seen: dict[str, object] = {}
    real_compare, real_conv = figures._compare_figure, figures.plot_summary_metrics

    def spy_compare(*args: object, **kw: object) -> Figure:
        seen["compare"] = kw.get("predicted_stop")
        return real_compare(*args, **kw)  # type: ignore[arg-type]

    def spy_conv(*args: object, **kw: object) -> Path:
        seen["tolerances"] = kw.get("tolerances")
        return real_conv(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(figures, "_compare_figure", spy_compare)
    monkeypatch.setattr(figures, "plot_summary_metrics", spy_conv)
    tol = Tolerances(spread=0.3)
    figures.write_run_figures(
        make_trajectory(k=300),
        tmp_path,
        name="n",
        predicted_stop=STOP,
        compare=make_trajectory(k=300, drift=0.5),
        tolerances=tol,
    )
    assert seen == {"compare": STOP, "tolerances": tol}


# ---------------------------------------------------------------- disturbances: off the border


def test_disturbance_truth_is_off_the_border_and_tagged_with_its_value() -> None:
    traj = make_trajectory()
    fig = _disturbances_figure(traj, title="d")
    for i, ax in enumerate(fig.axes):
        lo, hi = ax.get_ylim()
        value = float(traj.d[0, i])
        both = np.concatenate((traj.d[:, i], traj.d_hat[:, i]))
        span = float(both.max() - both.min())
        # At least 10 % of the data range between every curve and either border.
        assert hi - both.max() >= 0.1 * span and both.min() - lo >= 0.1 * span
        tags = [t for t in ax.texts if t.get_gid() == TRUE_VALUE_GID]
        assert len(tags) == 1
        assert float(tags[0].get_text()) == pytest.approx(value)
        assert tags[0].xy[1] == pytest.approx(value)  # type: ignore[attr-defined]


def test_varying_disturbance_gets_no_value_tag() -> None:
    traj = make_trajectory(k=200, n=2)
    d = traj.d + np.sin(traj.t)[:, None]
    varying = Trajectory(traj.t, traj.x, traj.v, traj.x_hat, traj.v_hat, d, traj.d_hat, traj.u)
    fig = _disturbances_figure(varying, title="d")
    assert not [t for ax in fig.axes for t in ax.texts if t.get_gid() == TRUE_VALUE_GID]


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("field", ["x_hat", "d_hat", "u"])
def test_mismatched_shape_is_a_one_line_error_naming_the_field(field: str) -> None:
    traj = make_trajectory(k=20, n=3)
    arrays = {f: getattr(traj, f) for f in ("t", "x", "v", "x_hat", "v_hat", "d", "d_hat", "u")}
    arrays[field] = arrays[field][:, :2]
    bad = Trajectory(**arrays)
    with pytest.raises(
        ValueError, match=rf"Trajectory\.{field} has shape \(20, 2\); expected"
    ) as e:
        _states_figure(bad, title="x")
    assert "\n" not in str(e.value)


def test_bad_time_vector_and_rally_point_are_rejected() -> None:
    traj = make_trajectory(k=20, n=3)
    empty = Trajectory(
        np.zeros(0), traj.x[:0], traj.v[:0], traj.x_hat[:0], traj.v_hat[:0],
        traj.d[:0], traj.d_hat[:0], traj.u[:0],
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"Trajectory\.t has shape \(0,\)"):
        _disturbances_figure(empty, title="x")
    bad_x0 = Trajectory(
        traj.t, traj.x, traj.v, traj.x_hat, traj.v_hat, traj.d, traj.d_hat, traj.u,
        x0=np.zeros(19),
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"Trajectory\.x0 has shape \(19,\); expected \(K,\)"):
        _convergence_figure(bad_x0, title="x")


def test_non_finite_predicted_stop_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="predicted_stop is nan; expected a finite number"):
        plot_states(make_trajectory(k=20), tmp_path / "s.png", title="x", predicted_stop=np.nan)
    assert not (tmp_path / "s.png").exists()


# ---------------------------------------------------------------- speed
