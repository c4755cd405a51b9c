"""The one-process reference for any per-vehicle law (model/law_reference.py, algorithm.md §6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rallypoint.model.law import Inputs, LawError, Share, Vehicle
from rallypoint.model.law_reference import simulate_law
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState, simulate_sampled
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology
from tests import worked_example as we

TS = 0.01
KP, KD, KC, KR = 0.8, 1.5, 0.6, 0.4


def _vehicles(
    topo: Topology, ini: InitialState, *, g1: float, g2: float, leader: bool
) -> list[Vehicle]:
    nz = ini.z.shape[1]
    return [
        Vehicle(
            id=i + 1,
            neighbours=tuple((j + 1, a) for j, a in sorted(topo.neighbours(i).items())),
            b=topo.b[i],
            sample_period=TS,
            g1=g1,
            g2=g2,
            leader=leader and topo.b[i] > 0,
            nz=nz,
            estimate0=tuple(float(e) for e in ini.observer[i]),
        )
        for i in range(topo.n)
    ]


class PdLaw:
    """A reading-fed PD consensus sharing its own dead-reckoned (x̂, v̂)."""

    shares: tuple[str, ...] = ("x", "v")

    def initial(self, vehicle: Vehicle) -> tuple[Share, Any]:
        est = (vehicle.estimate0[0] + vehicle.id, vehicle.estimate0[1] - 0.5 * vehicle.id)
        return est, est

    def step(self, vehicle: Vehicle, state: Any, inputs: Inputs) -> tuple[float, Share, Any]:
        xh, vh = state
        assert inputs.reading is not None and inputs.reading_age == 0
        pull = sum(h.a * (h.share[0] - xh) for h in inputs.heard)
        u = -KP * inputs.reading - KD * vh + KC * pull
        if inputs.reference is not None:
            u -= KR * (xh - inputs.reference)
        ts = vehicle.sample_period
        new = (xh + ts * vh, vh + ts * u)
        return u, new, new


def _by_hand(
    plant: SampledLaw, topo: Topology, ini: InitialState, steps: int, profile: RallyProfile | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PdLaw and the physics for all vehicles at once, with dense matrices."""
    adj = topo.adjacency.toarray()
    h = topo.reduced_laplacian.toarray()
    b = topo.b_vec
    lead = b > 0 if profile is not None else np.zeros(topo.n, dtype=bool)
    ids = np.arange(1, topo.n + 1)
    xh = ini.observer[:, 0] + ids
    vh = ini.observer[:, 1] - 0.5 * ids
    s = ini.plant.copy()
    xs, xhs, us = [s[:, 0].copy()], [xh.copy()], []
    g1, g2 = plant.design.g1, plant.design.g2
    for k in range(steps):
        x0 = profile.value(k * TS) if profile is not None else 0.0
        yr = h @ (g1 * s[:, 0] + g2 * s[:, 1]) - (b * g1 * x0 if profile is not None else 0.0)
        u = -KP * yr - KD * vh + KC * (adj @ xh - adj.sum(axis=1) * xh)
        u = u - np.where(lead, KR * (xh - x0), 0.0)
        xh, vh = xh + TS * vh, vh + TS * u
        s = s @ plant.Phi.T + u[:, None] * plant.Gamma_u
        xs.append(s[:, 0].copy())
        xhs.append(xh.copy())
        us.append(u)
    return np.array(xs), np.array(xhs), np.array(us), s


@pytest.mark.parametrize("leader", [False, True])
def test_a_law_equals_the_same_maths_by_hand(leader: bool) -> None:
    topo, des, ini = we.leader_follower() if leader else we.leaderless()
    plant = SampledLaw.build(des, TS)
    profile = RallyProfile.square(-5.0, 5.0, 1.0, 0.5, 4.0) if leader else None
    vehicles = _vehicles(topo, ini, g1=des.g1, g2=des.g2, leader=leader)
    sim = simulate_law(PdLaw(), vehicles, plant, topo, ini, 4.0, profile=profile)
    xs, xhs, us, final = _by_hand(plant, topo, ini, 400, profile)
    tr = sim.trajectory
    assert sim.steps == 400 and tr.x.shape == (401, 5)
    np.testing.assert_allclose(tr.x, xs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr.x_hat, xhs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr.u[:-1], us, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(tr.u[-1], tr.u[-2])  # the last control, still held
    np.testing.assert_allclose(sim.final_plant, final, rtol=1e-12, atol=1e-12)
    assert sim.final_observer.shape == (5, 2)
    np.testing.assert_array_equal(sim.final_observer[:, 0], tr.x_hat[-1])
    assert np.isnan(tr.d_hat).all()  # PdLaw shares no ẑ
    np.testing.assert_array_equal(tr.d[0], ini.z @ des.shape.C_d)
    assert (tr.x0 is not None) == leader
    if tr.x0 is not None:
        assert tr.x0[0] == -5.0 and tr.x0[100] == 5.0 and tr.x0[200] == -5.0
    # Sparser recording: the same rows, and always the last step.
    sparse = simulate_law(PdLaw(), vehicles, plant, topo, ini, 4.0, profile=profile, record_every=7)
    rows = [*range(0, 400, 7), 400]
    np.testing.assert_array_equal(sparse.trajectory.t, tr.t[rows])
    np.testing.assert_array_equal(sparse.trajectory.x, tr.x[rows])
    np.testing.assert_array_equal(sparse.trajectory.u, tr.u[rows])


class Faulty(PdLaw):
    """PdLaw until (vehicle, step) = ``at``, where it returns ``bad`` or raises."""

    def __init__(self, at: tuple[int, int], bad: Any = None, exc: Exception | None = None) -> None:
        self.at, self.bad, self.exc = at, bad, exc

    def step(self, vehicle: Vehicle, state: Any, inputs: Inputs) -> tuple[float, Share, Any]:
        u, share, state = super().step(vehicle, state, inputs)
        if (vehicle.id, inputs.k) != self.at:
            return u, share, state
        if self.exc is not None:
            raise self.exc
        return self.bad  # type: ignore[no-any-return]


def _run(law: Any) -> None:
    topo, des, ini = we.leaderless()
    vehicles = _vehicles(topo, ini, g1=des.g1, g2=des.g2, leader=False)
    simulate_law(law, vehicles, SampledLaw.build(des, TS), topo, ini, 1.0)


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ((float("nan"), (1.0, 2.0), None), "u = nan"),
        ((1.0, (1.0, float("inf")), None), "share holding inf"),
        ((1.0, (1.0,), None), "share of 1, expected a tuple of 2"),
        ((True, (1.0, 2.0), None), "u = True"),
    ],
)
def test_a_law_returning_garbage_stops_the_run_naming_vehicle_law_and_step(
    bad: Any, why: str
) -> None:
    with pytest.raises(LawError) as err:
        _run(Faulty((2, 17), bad=bad))
    e = err.value
    assert (e.vehicle, e.law, e.step) == (2, "Faulty", 17)
    assert str(e).startswith("vehicle 2: law Faulty failed at step 17: ")
    assert why in str(e)


def test_a_law_raising_stops_the_run_with_one_line() -> None:
    with pytest.raises(LawError) as err:
        _run(Faulty((4, 33), exc=RuntimeError("boom\n  on a second line")))
    e = err.value
    assert (e.vehicle, e.law, e.step) == (4, "Faulty", 33)
    assert str(e) == "vehicle 4: law Faulty failed at step 33: RuntimeError: boom on a second line"
    assert isinstance(e.__cause__, RuntimeError)


def test_a_law_failing_in_initial_is_named_too() -> None:
    class BadStart(PdLaw):
        def initial(self, vehicle: Vehicle) -> tuple[Share, Any]:
            if vehicle.id == 3:
                raise KeyError("gain")
            return super().initial(vehicle)

    with pytest.raises(
        LawError, match=r"^vehicle 3: law BadStart failed at step 0: initial: KeyError"
    ):
        _run(BadStart())


class Recorder:
    """Shares (100·stamp + id,) and records everything it hears; asks for lag 3."""

    shares: tuple[str, ...] = ("s",)
    lag = 3

    def __init__(self) -> None:
        self.log: list[tuple[int, int, Any, float | None]] = []

    def initial(self, vehicle: Vehicle) -> tuple[Share, Any]:
        return (float(vehicle.id),), None

    def step(self, vehicle: Vehicle, state: Any, inputs: Inputs) -> tuple[float, Share, Any]:
        self.log.append((vehicle.id, inputs.k, tuple(inputs.heard), inputs.reference))
        return 0.0, (100.0 * (inputs.k + 1) + vehicle.id,), state


def test_lagged_shares_arrive_with_their_stamps() -> None:
    topo, des, ini = we.leader_follower()
    vehicles = _vehicles(topo, ini, g1=des.g1, g2=des.g2, leader=True)
    law = Recorder()
    profile = RallyProfile.constant(7.0)
    sim = simulate_law(law, vehicles, SampledLaw.build(des, TS), topo, ini, 0.1, profile=profile)
    assert len(law.log) == 10 * 5
    # In vehicle order within a step, steps in order.
    assert [(i, k) for i, k, _, _ in law.log] == [(i, k) for k in range(10) for i in range(1, 6)]
    for i, k, heard, ref in law.log:
        assert ref == (7.0 if i in (1, 2) else None)
        assert [h.j for h in heard] == [j for j, _ in vehicles[i - 1].neighbours]
        for h in heard:
            assert h.share == (100.0 * k + h.j,) and h.age == 0
            assert h.a == dict(vehicles[i - 1].neighbours)[h.j]
            if k >= 3:
                assert h.lagged == (100.0 * (k - 3) + h.j,) and h.lagged_stamp == k - 3
            else:
                assert h.lagged is None and h.lagged_stamp == -1
    np.testing.assert_array_equal(sim.final_observer[:, 0], 1000.0 + np.arange(1, 6))
    assert np.isnan(sim.trajectory.x_hat).all() and np.isnan(sim.trajectory.v_hat).all()
    # u = 0 throughout: the plant coasts exactly as simulate_sampled's plant step does.
    expect = ini.plant
    for _ in range(10):
        expect = SampledLaw.build(des, TS).plant_step(expect, np.zeros(5))
    np.testing.assert_array_equal(sim.final_plant, expect)


def test_vehicles_must_be_the_topologys_in_order() -> None:
    topo, des, ini = we.leaderless()
    vehicles = _vehicles(topo, ini, g1=des.g1, g2=des.g2, leader=False)
    plant = SampledLaw.build(des, TS)
    with pytest.raises(ValueError, match=r"vehicles\[0\]\.id: expected 1, got 5"):
        simulate_law(PdLaw(), vehicles[::-1], plant, topo, ini, 0.1)
    with pytest.raises(ValueError, match="expected 5"):
        simulate_law(PdLaw(), vehicles[:4], plant, topo, ini, 0.1)


@pytest.mark.parametrize(
    ("config", "duration"),
    [("paper-leaderless", 20.0), ("paper-leader-follower", 34.0), ("paper-conventional", 6.0)],
)
@pytest.mark.slow
def test_the_stationary_law_equals_the_vectorised_reference(config: str, duration: float) -> None:
    sl = pytest.importorskip("rallypoint.model.stationary_law")
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve

    path = Path(__file__).resolve().parents[1] / "configs" / f"{config}.toml"
    res = resolve(load_scenario(path, {"timing.duration": duration}))
    conventional = res.law.design.controller.value == "conventional"
    law = (sl.ConventionalLaw if conventional else sl.StationaryLaw)(sl.params_of(res.law))
    vehicles = sl.vehicles_of(res.topology, res.law, res.initial, leader=res.profile is not None)
    got = simulate_law(
        law, vehicles, res.law, res.topology, res.initial, duration, profile=res.profile
    )
    ref = simulate_sampled(res.law, res.topology, res.initial, duration, profile=res.profile)
    a, b = got.trajectory, ref.trajectory
    assert got.steps == ref.steps == round(duration / res.law.sample_period)
    for name in ("t", "x", "v", "x_hat", "v_hat", "d", "d_hat"):
        np.testing.assert_allclose(
            getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12, err_msg=name
        )
    np.testing.assert_allclose(a.u[:-1], b.u[:-1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.final_plant, ref.final_plant, rtol=1e-12, atol=1e-12)
    names = list(law.shares)
    cols = [names.index("x"), names.index("v")] + [
        names.index(f"z{m + 1}") for m in range(res.shape.nz)
    ]
    np.testing.assert_allclose(
        got.final_observer[:, cols], ref.final_observer, rtol=1e-12, atol=1e-12
    )
    if b.x0 is not None:
        assert a.x0 is not None
        np.testing.assert_array_equal(a.x0, b.x0)
