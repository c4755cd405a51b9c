"""Sampled-loop limits (docs/algorithm.md §6), the conventional drift (§5), the continuous path."""

from __future__ import annotations

import numpy as np
import pytest

from rallypoint.model.continuous import closed_loop, propagate_exact, propagate_ivp
from rallypoint.model.design import design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.margins import (
    delay_margin_periods,
    delayed_radius,
    max_stable_sample_period,
    sampled_stability,
)
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState, simulate_sampled
from rallypoint.model.sampled import SampledLaw
from tests import worked_example as we


def _spread_growth(ts: float, duration: float) -> float:
    """log(spread at the end / spread two-thirds in): < 0 decaying, > 0 growing."""
    topo, des, ini = we.leaderless()
    sim = simulate_sampled(SampledLaw.build(des, ts), topo, ini, duration)
    s = sim.trajectory.spread
    return float(np.log(s[-1] / s[2 * len(s) // 3]))


def test_max_stable_sample_period_of_worked_example() -> None:
    _, des, _ = we.leaderless()
    t_max = max_stable_sample_period(des)
    assert 0.050 < t_max < 0.080
    assert sampled_stability(des, 0.99 * t_max).stable
    assert not sampled_stability(des, 1.01 * t_max).stable
    # The reference simulator agrees: decays just below, grows just above.
    assert _spread_growth(0.97 * t_max, 120.0) < -0.1
    assert _spread_growth(1.03 * t_max, 120.0) > 0.1


@pytest.mark.slow
def test_delay_margin_is_a_few_tens_of_periods() -> None:
    topo, des, _ = we.leaderless()
    dm = delay_margin_periods(des, topo, 0.01)
    assert dm is not None and 10 <= dm <= 100
    assert delayed_radius(des, topo, 0.01, dm) < 1.0
    assert delayed_radius(des, topo, 0.01, dm + 1) > 1.0


def test_delay_zero_matches_the_modal_radius() -> None:
    topo, des, _ = we.leaderless()
    modal = sampled_stability(des, 0.01)
    assert delayed_radius(des, topo, 0.01, 0) == pytest.approx(modal.radius, abs=1e-9)


def test_conventional_mean_speed_grows_like_mean_disturbance() -> None:
    topo = we.topology()
    des = design(topo, DisturbanceShape.constant(), controller="conventional")
    ini = InitialState(we.X0, we.V0, we.D_CONST.reshape(5, 1), np.zeros((5, 3)))
    sim = simulate_sampled(SampledLaw.build(des, 0.01), topo, ini, 20.0)
    tr = sim.trajectory
    vbar = tr.v.mean(axis=1)
    # v̄(t) = v̄(0) + mean(d)·t exactly (paper §5.2, observers at rest).
    np.testing.assert_allclose(vbar, we.V0.mean() + we.D_CONST.mean() * tr.t, atol=1e-9)
    assert tr.spread[-1] < 0.5 * tr.spread[0]  # it does agree with itself...
    assert np.abs(tr.v[-1]).min() > 80.0  # ...while speeding up forever


def test_exact_continuous_path_matches_solve_ivp() -> None:
    topo, des, ini = we.leaderless()
    loop = closed_loop(des, topo)
    q0 = loop.initial(ini)
    times = np.array([0.0, 10.0, 60.0])
    exact = propagate_exact(loop, q0, times)
    ivp = propagate_ivp(loop, q0, times)
    np.testing.assert_allclose(exact, ivp, atol=1e-6)
    plant, _ = loop.split(exact[-1])
    np.testing.assert_allclose(plant[:, 0], 40.16282, atol=1e-4)


def test_exact_continuous_leader_follower_square_wave() -> None:
    topo, des, ini = we.leader_follower()
    loop = closed_loop(des, topo)
    prof = RallyProfile.square(-10.0, 10.0, 30.0, 0.0, 90.0)
    times = np.array([0.0, 29.0, 31.0, 59.0, 90.0])
    exact = propagate_exact(loop, loop.initial(ini), times, prof)
    ivp = propagate_ivp(loop, loop.initial(ini), times, prof)
    np.testing.assert_allclose(exact, ivp, atol=1e-6)
    plant, _ = loop.split(exact[3])  # just before the second change: settled near -10
    np.testing.assert_allclose(plant[:, 0], -10.0, atol=0.05)


def test_sampled_leader_follower_tracks_the_square_wave() -> None:
    topo, des, ini = we.leader_follower()
    prof = RallyProfile.square(-10.0, 10.0, 30.0, 0.0, 90.0)
    sim = simulate_sampled(SampledLaw.build(des, 0.01), topo, ini, 90.0, profile=prof)
    tr = sim.trajectory
    assert tr.x0 is not None
    for t_end, target in ((59.99, -10.0), (89.99, 10.0)):
        k = int(np.searchsorted(tr.t, t_end))
        np.testing.assert_allclose(tr.x[k], target, atol=0.05)
        assert np.abs(tr.v[k]).max() < 0.02
