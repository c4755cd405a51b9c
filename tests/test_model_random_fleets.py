"""Random connected fleets, every disturbance preset, g2 = 0 and ≠ 0 (issue: foundation).

Tolerances: the sampled reference must end with spread and max |v| below 1e-3 and its mean
within 1e-5 of the discrete Lemma 1 (exact for the sampled loop up to the O(T_s³)
within-period residual of the cancellation); the discrete prediction must approach the
continuous Lemma 1 linearly as T_s → 0 (halving T_s halves the gap, ±20 %).
"""

from __future__ import annotations

import itertools

import pytest

from rallypoint.model.agreement import predicted_agreement, predicted_agreement_sampled
from rallypoint.model.design import design
from rallypoint.model.metrics import Tolerances, assess
from rallypoint.model.reference import simulate_sampled
from rallypoint.model.sampled import SampledLaw
from tests.random_fleet import PRESETS, random_initial, random_topology

CASES = [
    (n, seed, preset, g2)
    for n, seed in ((3, 11), (8, 12), (17, 13), (30, 14))
    for preset in PRESETS
    for g2 in (0.0, 0.5)
]


@pytest.mark.parametrize(("n", "seed", "preset", "g2"), CASES)
@pytest.mark.slow
def test_reaches_predicted_stationary_consensus(n: int, seed: int, preset: str, g2: float) -> None:
    shape = PRESETS[preset]()
    topo = random_topology(n, seed)
    ini = random_initial(n, shape, seed)
    des = design(topo, shape, g2=g2)
    cert = des.certification
    assert cert.exhaustive and cert.controller_max_real < 0 and cert.observer_max_real < 0
    law = SampledLaw.build(des, 0.005)
    sim = simulate_sampled(law, topo, ini, 90.0, record_every=50)
    discrete = predicted_agreement_sampled(law, topo, ini)
    assert discrete is not None
    out = assess(sim.trajectory, Tolerances(spread=1e-3, speed=1e-3, stop_error=1e-5), discrete)
    assert out.final_spread < 1e-3
    assert out.final_max_speed < 1e-3
    assert out.stop_error is not None and out.stop_error < 1e-5
    assert out.converged


@pytest.mark.parametrize("preset", list(PRESETS))
def test_sampled_prediction_tends_to_lemma1(preset: str) -> None:
    shape = PRESETS[preset]()
    topo = random_topology(12, 5)
    ini = random_initial(12, shape, 5)
    des = design(topo, shape, g2=0.3)
    cont = predicted_agreement(des, topo, ini)
    assert cont is not None
    gaps = []
    for ts in (4e-3, 2e-3, 1e-3):
        disc = predicted_agreement_sampled(SampledLaw.build(des, ts), topo, ini)
        assert disc is not None
        gaps.append(abs(disc - cont))
    assert gaps[-1] < 5e-3
    for a, b in itertools.pairwise(gaps):
        assert b / a == pytest.approx(0.5, rel=0.2)
