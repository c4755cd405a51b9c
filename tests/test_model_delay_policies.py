"""Staleness policies under a fixed delay (docs/algorithm.md §6): stop points and margins.

The delayed reference (:func:`simulate_delayed`) is the ground truth; the delay-aware stop
point and the per-policy delay margin are computed from the augmented delayed system.
"""

from __future__ import annotations

import numpy as np
import pytest

from rallypoint.model.agreement import predicted_agreement_sampled
from rallypoint.model.delay_system import predicted_stop_point
from rallypoint.model.delayed import check_policy, simulate_delayed, spread_growth
from rallypoint.model.design import Controller, design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.margins import delay_margin_periods, delayed_radius
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from tests import worked_example as we

TS = 0.01
STOP_SAMPLED = 40.18578  # docs/algorithm.md §7 at T_s = 10 ms


def _final_mean(policy: str, delay: int, duration: float = 200.0) -> tuple[float, float]:
    topo, des, ini = we.leaderless()
    _, x, _ = simulate_delayed(
        SampledLaw.build(des, TS), topo, ini, duration, delay, record_every=1000, policy=policy
    )
    return float(x[-1].mean()), float(np.ptp(x[-1]))


@pytest.mark.parametrize("delay", [1, 2, 5, 10])
@pytest.mark.slow
def test_aligned_stops_where_the_undelayed_loop_does(delay: int) -> None:
    topo, des, ini = we.leaderless()
    undelayed = predicted_agreement_sampled(SampledLaw.build(des, TS), topo, ini)
    assert undelayed == pytest.approx(STOP_SAMPLED, abs=1e-5)
    stop, spread = _final_mean("aligned", delay)
    assert spread < 1e-6  # settled
    assert abs(stop - undelayed) < 1e-6
    # ...while hold, at the same delay, is moved by most of a unit per period.
    hold, _ = _final_mean("hold", delay)
    assert undelayed - hold > 0.5 * delay


@pytest.mark.parametrize("policy", ["hold", "predict", "aligned"])
@pytest.mark.parametrize("delay", [0, 1, 3, 10])
@pytest.mark.slow
def test_delay_aware_prediction_equals_the_delayed_reference(policy: str, delay: int) -> None:
    topo, des, ini = we.leaderless()
    law = SampledLaw.build(des, TS)
    predicted = predicted_stop_point(law, topo, ini, delay, policy)
    assert predicted is not None
    stop, spread = _final_mean(policy, delay)
    assert spread < 1e-6
    assert abs(predicted - stop) < 1e-6
    if delay == 0:
        assert predicted == pytest.approx(predicted_agreement_sampled(law, topo, ini), abs=1e-9)


@pytest.mark.slow
def test_delay_aware_prediction_with_sinusoidal_disturbances() -> None:
    # e^{S_d T_s} has eigenvalues e^{±iωT_s} and 1: the oscillating and constant parts of the
    # plant's disturbance are projected separately. The fleet keeps a within-period
    # oscillation of ~1e-5, so the check is to its size.
    topo = we.topology()
    des = design(topo, DisturbanceShape.constant_sinusoid(0.5))
    rng = np.random.default_rng(1)
    ini = InitialState(we.X0, we.V0, 3 * rng.normal(size=(5, des.nz)), np.zeros((5, 2 + des.nz)))
    law = SampledLaw.build(des, TS)
    for policy in ("hold", "aligned"):
        predicted = predicted_stop_point(law, topo, ini, 4, policy)
        assert predicted is not None
        _, x, _ = simulate_delayed(law, topo, ini, 300.0, 4, record_every=100, policy=policy)
        tail = x[len(x) // 2 :].mean(axis=1)
        assert abs(predicted - tail.mean()) < 2e-5, policy
        assert tail.max() - tail.min() < 1e-4


def test_ramp_has_no_exact_delay_aware_prediction() -> None:
    topo = we.topology()
    des = design(topo, DisturbanceShape.ramp())
    ini = InitialState(we.X0, we.V0, np.ones((5, 2)), np.zeros((5, 4)))
    assert predicted_stop_point(SampledLaw.build(des, TS), topo, ini, 2, "hold") is None


@pytest.mark.slow
def test_aligned_delay_margin_is_confirmed_by_the_delayed_reference() -> None:
    topo, des, ini = we.leaderless()
    margin = delay_margin_periods(des, topo, TS, policy="aligned")
    assert margin is not None and 5 <= margin <= 100
    assert delayed_radius(des, topo, TS, margin, "aligned") < 1.0
    assert delayed_radius(des, topo, TS, margin + 1, "aligned") > 1.0
    law = SampledLaw.build(des, TS)
    lo, hi = margin // 2, (3 * margin) // 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        _, x, _ = simulate_delayed(law, topo, ini, 200.0, mid, record_every=10, policy="aligned")
        lo, hi = (mid, hi) if spread_growth(x) < 0 else (lo, mid)
    print(f"aligned delay margin: predicted {margin} periods, measured boundary {lo}|{hi}")
    assert abs(lo - margin) <= 1
    # Aligned pays for its fixed stop point with part of hold's margin (docs/algorithm.md §6).
    hold = delay_margin_periods(des, topo, TS)
    assert hold is not None and margin < hold


def test_aligned_does_not_apply_to_leader_follower() -> None:
    with pytest.raises(ValueError, match="aligned"):
        check_policy("aligned", Controller.LEADER_FOLLOWER)
    with pytest.raises(ValueError, match="staleness policy"):
        check_policy("newest", Controller.LEADERLESS)
    topo, des, _ = we.leader_follower()
    assert delay_margin_periods(des, topo, TS, policy="aligned") is None


@pytest.mark.parametrize("delay", [1, 3, 10])
def test_hold_stop_point_in_closed_form(delay: int) -> None:
    # docs/algorithm-notes.md: the summed innovation is pinned, so the stop point moves by
    # (T_s/α_v)·Σ_k mean consensus term, and under hold that sum telescopes:
    # x_∞ = [x_u − (T_s/α_v)(1/N)Σ_j deg_j Σ_{m<d}(k_cx x̂_j[m] + k_cv v̂_j[m])]
    #       / [1 − (T_s/α_v) k_cx d mean(deg)].
    from rallypoint.model.delayed import DelayedFleet

    topo, des, ini = we.leaderless()
    law = SampledLaw.build(des, TS)
    x_u = predicted_agreement_sampled(law, topo, ini)
    assert x_u is not None
    fleet = DelayedFleet(law, topo, ini, delay)
    for _ in range(delay):
        fleet.advance(fleet.control())
    early = np.array(list(fleet.past))  # ê[0..d−1]: no neighbour heard yet
    deg = np.asarray(topo.adjacency.sum(axis=1)).ravel()
    g = TS / des.alpha_v
    shift = (deg * (des.k_cx * early[:, :, 0] + des.k_cv * early[:, :, 1])).sum() / topo.n
    closed = (x_u - g * shift) / (1.0 - g * des.k_cx * delay * deg.mean())
    predicted = predicted_stop_point(law, topo, ini, delay, "hold")
    assert predicted == pytest.approx(closed, abs=1e-9)
