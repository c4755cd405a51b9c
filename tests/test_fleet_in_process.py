"""The real nodes as one lockstep fleet in one process, on the in-memory bus.

Same node code, participant, codec, mailboxes and impairment as the processes over Zenoh
(tests/test_fleet_lockstep.py runs those); here in seconds, with faults scripted at the
transport. Every result is held against the centralised sampled reference (docs/algorithm.md
§6) or the delayed one, at every step.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from rallypoint.fleet.in_process import InProcessRun, run_in_process
from rallypoint.model.delayed import simulate_delayed
from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.vehicle_node import VehicleNode
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config


def _resolved(name: str, duration: float, **overrides: object) -> Resolved:
    values: dict[str, object] = {"timing.duration": duration, "timing.clock": "lockstep"}
    values.update(overrides)
    return resolve(load_scenario(config(name), values))


def _reference(res: Resolved) -> tuple[np.ndarray, np.ndarray]:
    sim = simulate_sampled(
        res.law,
        res.topology,
        res.initial,
        res.scenario.timing.duration,
        profile=res.profile,
        record_every=1,
    )
    return sim.trajectory.x, sim.trajectory.v


def _run(res: Resolved, **kw: object) -> InProcessRun:
    return asyncio.run(run_in_process(res, **kw))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "duration"),
    [("paper-leaderless", 6.0), ("paper-leader-follower", 34.0), ("paper-conventional", 6.0)],
)
@pytest.mark.slow
def test_in_process_lockstep_fleet_equals_reference_at_every_step(
    name: str, duration: float
) -> None:
    res = _resolved(name, duration)
    run = _run(res)
    x_ref, v_ref = _reference(res)
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    np.testing.assert_array_equal(run.k, np.arange(x_ref.shape[0]))
    np.testing.assert_allclose(run.x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, v_ref, rtol=0, atol=1e-9)
    assert all(v.stale_steps == 0 for v in run.vehicles)
    if name == "paper-leader-follower":  # the rally point jumped at 30 s, and was followed
        assert res.profile is not None and res.profile.value(0.0) != res.profile.value(33.99)
        assert run.reference_final == res.profile.value(33.99)


def test_in_process_fleet_with_a_fixed_link_delay_equals_the_delayed_reference() -> None:
    res = _resolved("paper-leaderless", 5.0, **{"network.delay": 0.05})
    run = _run(res)
    periods = round(0.05 / res.scenario.timing.sample_period)
    _, x, v = simulate_delayed(res.law, res.topology, res.initial, 5.0, periods)
    np.testing.assert_allclose(run.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, v, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_duplicates_and_reordering_at_the_transport_change_nothing_in_lockstep() -> None:
    # Lockstep consumes stamps, not arrivals: a copy delivered twice or late is the same
    # message, so the run stays bit-identical to the reference.
    seen = {"dup": 0, "late": 0}

    def fault(key: str, payload: bytes, to: str) -> tuple[float, ...]:
        h = hash((key, payload, to)) % 20
        if h == 0:
            seen["dup"] += 1
            return (0.0, 0.001)
        if h == 1:
            seen["late"] += 1
            return (0.003,)
        return (0.0,)

    res = _resolved("paper-leaderless", 3.0)
    run = _run(res, fault=fault)
    x_ref, v_ref = _reference(res)
    assert seen["dup"] > 100 and seen["late"] > 100
    np.testing.assert_allclose(run.x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, v_ref, rtol=0, atol=1e-9)


def test_garbage_at_the_transport_is_counted_and_changes_nothing() -> None:
    # Every 50th delivery of an estimate arrives with a corrupted copy ahead of it.
    res = _resolved("paper-leaderless", 2.0)
    bad = {"n": 0}

    def fault(key: str, payload: bytes, to: str) -> tuple[float, ...]:
        return (0.0,)

    run_clean = _run(res, fault=fault)

    from rallypoint.runtime import memory_bus

    original = memory_bus.MemoryBus._deliver

    def corrupting(self: memory_bus.MemoryBus, sub: object, key: str, payload: bytes) -> None:
        if key.endswith("/estimate"):
            bad["n"] += 1
            if bad["n"] % 50 == 0:
                original(self, sub, key, payload[: len(payload) // 2])  # type: ignore[arg-type]
        original(self, sub, key, payload)  # type: ignore[arg-type]

    mp = pytest.MonkeyPatch()
    mp.setattr(memory_bus.MemoryBus, "_deliver", corrupting)
    try:
        run = _run(res)
    finally:
        mp.undo()
    rejects = sum(v._part.rejects.total for v in run.vehicles if v._part is not None)
    assert rejects == bad["n"] // 50 > 10
    np.testing.assert_array_equal(run.x, run_clean.x)


def test_an_exception_in_a_step_stops_the_fleet_loudly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # A bug in the runtime's own step code (not the law's: a law's failure is one line,
    # tests/test_law_failures.py): its traceback, printed once.
    real_inputs = VehicleNode._inputs

    def broken(self: VehicleNode, k: int) -> Any:
        if self.spec.id == 3 and k == 40:
            raise ZeroDivisionError("injected")
        return real_inputs(self, k)

    monkeypatch.setattr(VehicleNode, "_inputs", broken)
    res = _resolved("paper-leaderless", 2.0)
    with pytest.raises(RuntimeError, match="a node failed"):
        _run(res, timeout_s=30.0)
    err = capsys.readouterr().err
    assert "ZeroDivisionError: injected" in err and "Traceback" in err
    assert err.count("Traceback") == 1  # printed once, not once per later sample


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.slow
def test_lockstep_never_stalls_when_the_transport_drops_messages(seed: int) -> None:
    # 1 % of all deliveries vanish at the transport (not the impairment layer): every node
    # re-sends what it last published when the fleet goes quiet, receivers admit each stamp
    # once, so a loss costs a resend period and the run still equals the reference.
    rng = np.random.default_rng(seed)
    dropped = {"n": 0}

    def fault(key: str, payload: bytes, to: str) -> tuple[float, ...]:
        if to != "launcher" and rng.random() < 0.01:
            dropped["n"] += 1
            return ()
        return (0.0,)

    res = _resolved("paper-leaderless", 2.0)
    run = _run(res, fault=fault, lockstep_resend_s=0.05, lockstep_timeout_s=10.0)
    x_ref, v_ref = _reference(res)
    assert dropped["n"] > 20
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    np.testing.assert_allclose(run.x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, v_ref, rtol=0, atol=1e-9)
    resent = sum(v._part.resent for v in run.vehicles if v._part is not None)
    assert resent > 0


@pytest.mark.slow
def test_the_paper_law_as_a_plugin_stops_where_it_always_has() -> None:
    # Issue 20: the stationary law behind the law interface changes no number (40 s, 10 ms).
    run = _run(_resolved("paper-leaderless", 40.0))
    assert run.summary["reached_agreement"] == pytest.approx(40.1857569632003, abs=1e-12)
