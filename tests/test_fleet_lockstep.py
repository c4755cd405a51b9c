"""The fleet as real processes over Zenoh, lockstep clock: equal to the reference, step by step.

Every vehicle is its own OS process; the physics process holds the truth; the launcher
records the truth it hears over Zenoh into truth.npz, which is compared here with the
centralised sampled reference of the same scenario (docs/algorithm.md §6) at every step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import assert_no_children_left, config, up

pytestmark = pytest.mark.slow


def _reference(name: str, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    res = resolve(load_scenario(config(name), {"timing.duration": duration}))
    sim = simulate_sampled(
        res.law, res.topology, res.initial, duration, profile=res.profile, record_every=1
    )
    return sim.trajectory.x, sim.trajectory.v, sim.trajectory.x0


@pytest.mark.parametrize(
    ("name", "duration"),
    # (paper-leader-follower's rally point first jumps at 30 s: the one-process host follows
    # it there, tests/test_fleet_in_process.py; here the leader process and its reference.)
    [("paper-leaderless", 6.0), ("paper-leader-follower", 4.0), ("paper-conventional", 6.0)],
)
def test_lockstep_fleet_equals_reference_at_every_step(
    tmp_path: Path, name: str, duration: float
) -> None:
    run = up(tmp_path, name, "--clock", "lockstep", "--duration", str(duration))
    s = run.summary
    assert s["died"] == [], run.stderr
    assert s["steps_seen"] == s["steps_expected"] + 1
    truth = run.truth()
    x_ref, v_ref, _ = _reference(name, duration)
    assert truth["x"].shape == x_ref.shape
    np.testing.assert_array_equal(truth["k"], np.arange(x_ref.shape[0]))
    np.testing.assert_allclose(truth["x"], x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], v_ref, rtol=0, atol=1e-9)
    # (paper-leader-follower: every vehicle's step waits for the leader process's reference
    # of that step, so equality with the reference is the leader's too.)
    if name == "paper-conventional":
        assert s["converged"] is False and run.code == 1
        # drifts exactly as the reference: mean speed grows like mean(d)·t
        t = truth["k"] * s["sample_period"]
        vbar = truth["v"].mean(axis=1)
        slope = np.polyfit(t, vbar, 1)[0]
        assert slope == pytest.approx(np.mean([2.0, 5.0, 3.0, 9.0, 4.0]), rel=1e-6)
    for v in s["processes"]["vehicles"].values():
        assert v["final"] and v["steps_with_stale_inputs"] == 0
        # issue 14: a running vehicle process never loads numpy (its own sys.modules, in
        # its final health report)
        assert v["numpy_loaded"] == 0
    assert s["rejects_total"] == 0
    assert set(s["exit_codes"].values()) == {0}  # a clean finish: every child exits by itself
    assert_no_children_left(s)


def test_lockstep_fleet_through_the_launchers_router_equals_reference(tmp_path: Path) -> None:
    # The topology `up` picks above MESH_MAX vehicles: the launcher routes, all are clients.
    run = up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "3",
        "--topology",
        "router",
        "--no-dashboard",
    )
    s = run.summary
    assert s["zenoh_topology"] == "router" and s["died"] == [], run.stderr
    x_ref, v_ref, _ = _reference("paper-leaderless", 3.0)
    truth = run.truth()
    np.testing.assert_allclose(truth["x"], x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], v_ref, rtol=0, atol=1e-9)
    assert_no_children_left(s)
