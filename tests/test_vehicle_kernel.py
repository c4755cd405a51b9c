"""The plain-float per-vehicle kernel and the numpy SampledLaw are one law (issue 14).

Random gains, states and inputs drive both; they agree to 1e-12 (relative to the size of
the numbers involved). Also: the kernel built from a brief's lists is the kernel of the law,
and the pure-Python SeedSequence a vehicle seeds its impaired links with is numpy's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rallypoint.model.design import Controller, Gains
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.sampled import SampledLaw, relative_terms
from rallypoint.model.vehicle_kernel import VehicleKernel
from rallypoint.runtime.briefs import GainsSpec
from rallypoint.runtime.impairment import seed_sequence_state

TOL = 1e-12
num = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
pos = st.floats(min_value=0.05, max_value=5.0, allow_nan=False)


def _close(a: float, b: float, scale: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, scale)


@st.composite
def laws(draw: st.DrawFn) -> SampledLaw:
    nz = draw(st.integers(min_value=1, max_value=3))
    s_d = np.array([[draw(num) * 0.3 for _ in range(nz)] for _ in range(nz)]).reshape(nz, nz)
    c_d = np.array([draw(num) for _ in range(nz)])
    shape = DisturbanceShape("random", s_d, c_d)
    controller = draw(st.sampled_from(list(Controller)))
    gains = Gains(
        controller,
        shape,
        draw(pos),
        draw(num),
        draw(pos),
        -draw(pos),
        -draw(pos),
        np.array([draw(num) for _ in range(nz)]),
        np.array([draw(num) for _ in range(2 + nz)]),
    )
    ts = draw(st.sampled_from([0.001, 0.01, 0.05, 0.2]))
    return SampledLaw.build(gains, ts, draw(st.sampled_from(["held", "interval_mean"])))


@settings(max_examples=300, deadline=None)
@given(law=laws(), data=st.data())
@pytest.mark.slow
def test_the_kernel_is_the_sampled_law(law: SampledLaw, data: st.DataObject) -> None:
    kern = VehicleKernel.of_law(law)
    n = law.Phi.shape[0]
    est = tuple(data.draw(num) for _ in range(n))
    nbrs = [
        (data.draw(pos), data.draw(num), data.draw(num))
        for _ in range(data.draw(st.integers(0, 4)))
    ]
    b, x0, u_in, eps = data.draw(pos), data.draw(num), data.draw(num), data.draw(num)

    # relative terms: the kernel's and sampled.relative_terms (which the reference's
    # matrix form is tested against elsewhere)
    got = kern.relative_terms(est[0], est[1], nbrs, b, x0)
    want = relative_terms(law.design, est[0], est[1], nbrs, b, x0)
    scale = 10.0 * (1 + len(nbrs)) * max(1.0, law.design.g1 + abs(law.design.g2))
    assert all(_close(g, w, scale) for g, w in zip(got, want, strict=True))

    sx, sv, _ = got
    u = kern.control(est[1], est[2:], sx, sv)
    u_np = float(law.control(np.array(est[1]), np.array(est[2:]), sx, sv))
    assert _close(u, u_np, abs(u_np) + 100.0)

    nxt = kern.observer_step(est, u_in, eps)
    nxt_np = law.observer_step(np.array(est), u_in, eps)
    assert len(nxt) == n
    for g, w in zip(nxt, nxt_np.tolist(), strict=True):
        assert _close(g, w, abs(w) + 100.0)

    steps = data.draw(st.integers(0, 5))
    pred = kern.predict(est, u_in, steps)
    e = np.array(est)
    for _ in range(steps):
        e = law.Phi @ e + law.Gamma_u * u_in
    for g, w in zip(pred, e.tolist(), strict=True):
        assert _close(g, w, abs(w) + 100.0)

    # the plant step (physics) is the same Φ, Γ_u: the kernel's open-loop step equals it
    plant = law.plant_step(np.array(est), u_in)
    for g, w in zip(kern.observer_step(est, u_in, 0.0), plant.tolist(), strict=True):
        assert _close(g, w, abs(w) + 100.0)


@settings(max_examples=50, deadline=None)
@given(law=laws())
def test_a_briefs_kernel_is_the_kernel_of_its_law(law: SampledLaw) -> None:
    spec = GainsSpec.of(law)
    assert spec.kernel(law.sample_period) == VehicleKernel.of_law(law)
    assert VehicleKernel.of_law(spec.law(law.sample_period)) == VehicleKernel.of_law(law)


def test_a_kernel_refuses_numbers_that_do_not_fit() -> None:
    law_args = {
        "controller": "leaderless",
        "g1": 1.0,
        "g2": 0.0,
        "alpha_v": 1.0,
        "k_cx": -1.0,
        "k_cv": -1.0,
        "K_cd": [0.5],
        "Phi": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "Gamma_u": [0.0, 1.0, 0.0],
        "Gamma_eps": [0.1, 0.1, 0.1],
        "sample_period": 0.01,
    }
    VehicleKernel.build(**law_args)  # type: ignore[arg-type]
    for key, bad in [
        ("controller", "nope"),
        ("K_cd", [0.5, 0.5]),
        ("Phi", [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
        ("Gamma_eps", [0.1, math.nan, 0.1]),
        ("sample_period", 0.0),
    ]:
        try:
            VehicleKernel.build(**{**law_args, key: bad})  # type: ignore[arg-type]
        except ValueError:
            continue
        raise AssertionError(f"{key}={bad!r} was accepted")


@settings(max_examples=500, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2**80), min_size=1, max_size=8))
def test_the_pure_python_seed_sequence_is_numpys(entropy: list[int]) -> None:
    want = int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint64)[0])
    assert seed_sequence_state(entropy) == want


def _looped_observer_step(k: VehicleKernel, est: tuple[float, ...], u: float, eps: float):  # type: ignore[no-untyped-def]
    out = []
    for row, gu, ge in zip(k.Phi, k.Gamma_u, k.Gamma_eps, strict=True):
        acc = 0.0
        for p, e in zip(row, est, strict=True):
            acc += p * e
        out.append(acc + gu * u + ge * eps)
    return tuple(out)


def _looped_control(k: VehicleKernel, v_hat: float, z_hat, sx: float, sv: float) -> float:  # type: ignore[no-untyped-def]
    dz = 0.0
    for kz, z in zip(k.K_cd, z_hat, strict=True):
        dz += z * kz
    return -k.alpha_v * v_hat + k.k_cx * sx + k.k_cv * sv + dz


@pytest.mark.parametrize("nz", [0, 1, 2, 4])
def test_the_unrolled_kernel_is_the_looped_one_bit_for_bit(nz: int) -> None:
    # The kernel writes its sums out term by term (speed): same operations, same order.
    rng = np.random.default_rng(nz)
    n = 2 + nz
    k = VehicleKernel.build(
        controller="leaderless",
        g1=1.0,
        g2=0.3,
        alpha_v=float(rng.uniform(0.5, 2)),
        k_cx=float(rng.normal()),
        k_cv=float(rng.normal()),
        K_cd=rng.normal(size=nz).tolist(),
        Phi=rng.normal(size=(n, n)).tolist(),
        Gamma_u=rng.normal(size=n).tolist(),
        Gamma_eps=rng.normal(size=n).tolist(),
        sample_period=0.01,
    )
    for _ in range(200):
        est = tuple(float(a) for a in rng.normal(scale=1e3, size=n))
        u, eps, sx, sv = (float(a) for a in rng.normal(scale=50, size=4))
        assert k.observer_step(est, u, eps) == _looped_observer_step(k, est, u, eps)
        assert k.control(est[1], est[2:], sx, sv) == _looped_control(k, est[1], est[2:], sx, sv)
    with pytest.raises(ValueError):
        k.observer_step(est[:-1], 0.0, 0.0)  # a short estimate is refused, as zip(strict) did
