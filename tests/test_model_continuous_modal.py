"""The per-mode exact path (rallypoint.model.modal) against the dense expm of the whole loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rallypoint.model import modal
from rallypoint.model.continuous import ClosedLoop, closed_loop, propagate_exact
from rallypoint.model.design import design
from rallypoint.model.modal import ModalForm, modal_form
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState
from tests import worked_example as we
from tests.random_fleet import PRESETS, random_initial, random_topology


def _form(loop: ClosedLoop) -> ModalForm | None:
    assert loop.parts is not None
    return modal_form(loop.parts, loop.M, loop.m)


def _dense(
    loop: ClosedLoop, q0: np.ndarray, times: np.ndarray, prof: RallyProfile | None = None
) -> np.ndarray:
    """Without its parts a loop can only take the dense path."""
    return propagate_exact(dataclasses.replace(loop, parts=None), q0, times, prof)


def _assert_same(got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape
    if want.size:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_leaderless_worked_example_decouples_and_matches_dense() -> None:
    topo, des, ini = we.leaderless()
    loop = closed_loop(des, topo)
    form = _form(loop)
    # L (control law) and H (observer) do not commute: the Sylvester decoupling is needed.
    assert form is not None and form.y is not None and np.abs(form.y).max() > 1e-3
    q0 = loop.initial(ini)
    for times in (np.array([0.0, 10.0, 60.0]), np.arange(0.0, 60.1, 2.5)):
        modal_q = propagate_exact(loop, q0, times)
        _assert_same(modal_q, _dense(loop, q0, times))
    plant, _ = loop.split(modal_q[-1])
    np.testing.assert_allclose(plant[:, 0], 40.16282, atol=1e-4)


def test_leader_follower_square_wave_shares_one_basis_and_matches_dense() -> None:
    topo, des, ini = we.leader_follower()
    loop = closed_loop(des, topo)
    form = _form(loop)
    assert form is not None and form.y is None  # H in both: N independent blocks
    prof = RallyProfile.square(-10.0, 10.0, 30.0, 0.0, 90.0)
    # On, just before and just after the steps of x_0, and a uniform stretch.
    times = np.array([0.0, 5.0, 29.0, 30.0, 31.0, 45.0, 59.0, 60.0, 75.0, 90.0])
    q0 = loop.initial(ini)
    modal_q = propagate_exact(loop, q0, times, prof)
    _assert_same(modal_q, _dense(loop, q0, times, prof))
    plant, _ = loop.split(modal_q[6])
    np.testing.assert_allclose(plant[:, 0], -10.0, atol=0.05)


@pytest.mark.parametrize("controller", ["leaderless", "leader_follower", "conventional"])
@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_random_fleet_matches_dense(controller: str, preset: str) -> None:
    n, seed = 12, 7
    topo = random_topology(n, seed)
    shape = PRESETS[preset]()
    loop = closed_loop(design(topo, shape, controller=controller), topo)
    assert _form(loop) is not None
    # Steps of x_0 between the output times; only three distinct step lengths, so the
    # dense reference stays cheap.
    lf = controller == "leader_follower"
    prof = RallyProfile.square(-5.0, 5.0, 7.5, 2.0, 30.0) if lf else None
    q0 = loop.initial(random_initial(n, shape, seed))
    times = np.arange(0.0, 30.1, 2.5)
    _assert_same(propagate_exact(loop, q0, times, prof), _dense(loop, q0, times, prof))


def test_observers_not_at_rest_and_a_single_time() -> None:
    topo = random_topology(9, 3)
    shape = PRESETS["constant_sinusoid"]()
    loop = closed_loop(design(topo, shape), topo)
    base = random_initial(9, shape, 3)
    rng = np.random.default_rng(5)
    ini = InitialState(base.x, base.v, base.z, rng.uniform(-4.0, 4.0, base.observer.shape))
    q0 = loop.initial(ini)
    for times in (np.array([17.25]), np.array([0.0]), np.empty(0)):
        _assert_same(propagate_exact(loop, q0, times), _dense(loop, q0, times))


def _resonant_loop() -> tuple[ClosedLoop, InitialState]:
    """The worked example with α_v set to minus a real observer pole of mode 2 of H.

    The agreement mode of L then has the consensus pole −α_v, so the pair (agreement
    mode, observer mode 2) has no Sylvester solution.
    """
    topo, des, ini = we.leaderless()
    mu = np.linalg.eigvalsh(topo.reduced_laplacian.toarray())
    poles = np.linalg.eigvals(des.A_o + mu[1] * np.outer(des.K_o, des.C_o))
    real_pole = float(poles[np.abs(poles.imag) < 1e-12].real[0])
    return closed_loop(dataclasses.replace(des, alpha_v=-real_pole), topo), ini


def test_resonant_modes_fall_back_to_dense(monkeypatch: pytest.MonkeyPatch) -> None:
    loop, ini = _resonant_loop()
    assert _form(loop) is None
    # Either guard alone rejects it: ‖Y‖ explodes, and the probe of M catches the result.
    monkeypatch.setattr(modal, "DECOUPLING_LIMIT", np.inf)
    assert _form(loop) is None
    q0 = loop.initial(ini)
    times = np.array([0.0, 10.0, 60.0])
    np.testing.assert_array_equal(propagate_exact(loop, q0, times), _dense(loop, q0, times))


def test_parts_that_do_not_build_m_fall_back_to_dense() -> None:
    topo, des, ini = we.leaderless()
    loop = closed_loop(des, topo)
    bent = loop.M.copy()
    bent[1, 0] += 1e-3  # one entry of one vehicle's block: a different closed loop
    other = dataclasses.replace(loop, M=bent)
    assert _form(other) is None
    q0 = loop.initial(ini)
    times = np.array([0.0, 10.0, 60.0])
    got = propagate_exact(other, q0, times)
    np.testing.assert_array_equal(got, _dense(other, q0, times))
    assert np.abs(got - propagate_exact(loop, q0, times)).max() > 1e-4
