"""docs/algorithm.md §7: every number of the worked example, to 1e-5."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from rallypoint.model.agreement import (
    observer_free_agreement,
    predicted_agreement,
    predicted_agreement_sampled,
)
from rallypoint.model.design import leader_follower_closed_form
from rallypoint.model.reference import simulate_sampled
from rallypoint.model.sampled import SampledLaw
from tests import worked_example as we


def test_spectra_and_gains() -> None:
    _, des, _ = we.leaderless()
    np.testing.assert_allclose(des.spectra.lam, [0, 0.82991, 2, 2.68889, 4.48119], atol=1e-5)
    np.testing.assert_allclose(
        des.spectra.mu, [0.24996, 1.10023, 2.54035, 3.22045, 4.889], atol=1e-5
    )
    np.testing.assert_allclose(des.K_c, [-1.0, -1.0], atol=1e-5)
    np.testing.assert_allclose(des.K_o, [-5.31946, -3.41159, -1.0], atol=1e-5)
    np.testing.assert_allclose(des.K_cd, [-1.0])


def test_continuous_stop_point_lemma1() -> None:
    topo, des, ini = we.leaderless()
    assert predicted_agreement(des, topo, ini) == pytest.approx(40.16282, abs=1e-5)
    assert observer_free_agreement(ini, 1.0) == pytest.approx(3.0, abs=1e-12)


@pytest.mark.parametrize(("ts", "expected"), [(0.01, 40.18578), (0.001, 40.16512)])
@pytest.mark.slow
def test_sampled_stop_point(ts: float, expected: float) -> None:
    topo, des, ini = we.leaderless()
    law = SampledLaw.build(des, ts)
    assert predicted_agreement_sampled(law, topo, ini) == pytest.approx(expected, abs=1e-5)
    sim = simulate_sampled(law, topo, ini, 60.0, record_every=500)
    np.testing.assert_allclose(sim.trajectory.x[-1], expected, atol=1e-5)
    assert np.abs(sim.trajectory.v[-1]).max() < 1e-6


def test_leader_follower_gains_closed_form_vs_care() -> None:
    _, des, _ = we.leader_follower()
    np.testing.assert_allclose(des.K_c, [-1.0, -3.00019], atol=1e-5)
    mu1 = des.spectra.mu1
    b = np.array([[0.0], [mu1]])
    p = sla.solve_continuous_are(np.array([[0.0, 1.0], [0.0, 0.0]]), b, np.eye(2), np.eye(1))
    care = -(b.T @ p).ravel()
    np.testing.assert_allclose(leader_follower_closed_form(mu1, 1.0, 1.0, 1.0), care, atol=1e-9)
    np.testing.assert_allclose(des.K_c, care, atol=1e-9)
    assert des.certification.closed_form_check is not None
    assert des.certification.closed_form_check < 1e-9
