"""``continue``: the fleet goes on without a lost vehicle (docs/runtime.md "Vehicle loss").

The real nodes on the in-memory bus (test double for the network), lockstep: vehicle 3 dies
at the start of a step, as a scripted kill does; the launcher's side tells the physics to go
on without it; the physics picks the step K and tells the vehicles, who drop vehicle 3 from
their sums and innovation while the physics drops its edges from the sensing. The run must
equal the reference with the same loss (``simulate_sampled(..., losses=...)``) at every step,
and the survivors must stop where ``stop_after_losses`` says.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rallypoint.fleet.in_process import run_in_process
from rallypoint.model.reference import simulate_sampled
from rallypoint.model.topology import Topology
from rallypoint.model.vehicle_loss import stop_after_losses, without_vehicles
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config

KILL_AT = 300  # vehicle 3 dies at the start of step 300 (t = 3 s)


def _resolved(name: str, duration: float) -> Resolved:
    values: dict[str, object] = {"timing.duration": duration, "timing.clock": "lockstep"}
    return resolve(load_scenario(config(name), values))


@pytest.mark.parametrize(
    ("name", "duration"),
    [("paper-leaderless", 8.0), ("ring-20", 8.0), ("paper-leader-follower", 12.0)],
)
@pytest.mark.slow
def test_fleet_going_on_without_a_killed_vehicle_equals_the_reference_with_that_loss(
    name: str, duration: float
) -> None:
    res = _resolved(name, duration)
    run = asyncio.run(run_in_process(res, kill={3: KILL_AT}))
    assert run.physics is not None
    # The fleet was waiting for vehicle 3's control of step KILL_AT: K is the step after.
    assert run.physics.lost == {3: KILL_AT + 1}
    survivors = [v for v in run.vehicles if v.spec.id != 3]
    neighbours_of_3 = [v for v in survivors if any(j == 3 for j, _ in v.neighbours)]
    assert neighbours_of_3, "the test needs vehicle 3 to have neighbours"
    assert all(v.dropped == {3: KILL_AT + 1} for v in neighbours_of_3)
    assert all(v.dropped == {} for v in survivors if v not in neighbours_of_3)
    codes = {k: c for k, c in run.exit_codes.items() if k != "vehicle-3"}
    assert set(codes.values()) == {0}, run.exit_codes
    sim = simulate_sampled(
        res.law,
        res.topology,
        res.initial,
        duration,
        profile=res.profile,
        record_every=1,
        losses={2: KILL_AT + 1},
    )
    np.testing.assert_array_equal(run.k, np.arange(sim.trajectory.x.shape[0]))
    np.testing.assert_allclose(run.x, sim.trajectory.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, sim.trajectory.v, rtol=0, atol=1e-9)
    # The loss changed the run: without it the fleet would be elsewhere.
    plain = simulate_sampled(
        res.law, res.topology, res.initial, duration, profile=res.profile, record_every=1
    )
    assert np.abs(plain.trajectory.x[-1] - sim.trajectory.x[-1]).max() > 1e-3


def test_the_reference_with_a_loss_zeroes_the_lost_actuator_and_cuts_only_its_edges() -> None:
    res = _resolved("paper-leaderless", 4.0)
    k_loss = 200
    sim = simulate_sampled(
        res.law, res.topology, res.initial, 4.0, record_every=1, losses={2: k_loss}
    )
    u = sim.trajectory.u
    assert np.all(u[k_loss - 1 :, 2] == 0.0)
    assert np.all(u[1 : k_loss - 1, 2] != 0.0)  # u[0] = 0: the observers start at zero
    before = simulate_sampled(res.law, res.topology, res.initial, 4.0, record_every=1)
    np.testing.assert_array_equal(sim.trajectory.x[:k_loss], before.trajectory.x[:k_loss])
    cut = res.topology.without_edges_of([2])
    assert cut.n == res.topology.n and cut.b == res.topology.b
    assert all(2 not in e[:2] for e in cut.edges)
    assert len(cut.edges) == len(res.topology.edges) - len(res.topology.neighbours(2))


@pytest.mark.slow
def test_survivors_stop_where_the_prediction_from_the_loss_step_says() -> None:
    res = _resolved("paper-leaderless", 150.0)
    losses = {2: 1001}
    predicted = stop_after_losses(res.law, res.topology, res.initial, losses)
    assert predicted is not None
    sim = simulate_sampled(
        res.law, res.topology, res.initial, 150.0, record_every=100, losses=losses
    )
    survivors = [k for k in range(res.topology.n) if k != 2]
    final = sim.trajectory.x[-1, survivors]
    assert np.ptp(final) < 1e-6
    assert final.mean() == pytest.approx(predicted, abs=1e-6)
    # and it is not the whole fleet's stop point, nor the loss-at-t=0 one
    whole = simulate_sampled(res.law, res.topology, res.initial, 150.0, record_every=1000)
    assert abs(float(whole.trajectory.x[-1].mean()) - predicted) > 1e-2


def test_without_vehicles_renumbers_and_keeps_the_survivors_edges() -> None:
    g = Topology.from_edges(5, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)], absolute=[2])
    reduced, keep = without_vehicles(g, [1, 3])  # 0-based: vehicles 2 and 4 lost
    assert keep.tolist() == [0, 2, 4]
    # only 5–1 survives, between the new ids of vehicles 1 and 5
    assert [(frozenset(e[:2]), e[2]) for e in reduced.edges] == [(frozenset({0, 2}), 1.0)]
    assert reduced.b == (0.0, 0.0, 0.0)


@pytest.mark.slow
def test_the_reference_with_an_outage_holds_what_was_heard_then_starts_a_fresh_observer() -> None:
    """``restart`` (hold-last while out, a fresh observer at R): the prediction's model."""
    res = _resolved("paper-leaderless", 60.0)
    k_out, k_back = 200, 260
    sim = simulate_sampled(
        res.law, res.topology, res.initial, 60.0, record_every=1, outages={2: (k_out, k_back)}
    )
    tr = sim.trajectory
    assert np.all(tr.u[k_out:k_back, 2] == tr.u[k_out - 1, 2])  # the physics holds u
    assert np.all(tr.x_hat[k_out:k_back, 2] == tr.x_hat[k_out, 2])  # neighbours hold x̂
    obs0 = np.asarray(res.initial.observer[2], dtype=np.float64)
    back = np.linalg.matrix_power(res.law.Phi, k_back) @ obs0
    assert tr.x_hat[k_back, 2] == pytest.approx(back[0], abs=1e-12)
    assert tr.u[k_back, 2] != tr.u[k_out - 1, 2]  # back in the loop
    plain = simulate_sampled(res.law, res.topology, res.initial, 60.0, record_every=1)
    np.testing.assert_array_equal(tr.x[:k_out], plain.trajectory.x[:k_out])
    assert np.ptp(tr.x[-1]) < 1e-3  # the whole fleet converges again
    assert abs(tr.x[-1].mean() - plain.trajectory.x[-1].mean()) > 1e-3  # somewhere else
