"""The attacks of issue 12, replayed on an open fleet (no authentication): the receivers'
stamp and value rules (runtime/trust.py) leave a lockstep result equal to the reference, and
every attempt is counted. The same fleet with the rules off would end, drift or freeze (the
runs in the issue); an in-window, in-bound forgery still gets through, as docs/wire.md says.

In process, on the memory bus: the rogue is one more endpoint publishing on the fleet's keys.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np
import pytest

from rallypoint.fleet.in_process import InProcessRun, run_in_process
from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.memory_bus import MemoryTransport
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    ControlMsg,
    EstimateMsg,
    Message,
    ReferenceMsg,
    StopMsg,
    TruthMsg,
)
from tests.fleet_run import config

HUGE = 2**62


def _resolved(name: str, duration: float) -> Resolved:
    return resolve(
        load_scenario(config(name), {"timing.duration": duration, "timing.clock": "lockstep"})
    )


def _rogue(
    key: Callable[[Keys], str], messages: Callable[[int], Message], every_s: float = 0.002
) -> Callable[[MemoryTransport, Keys], object]:
    async def rogue(bus: MemoryTransport, keys: Keys) -> None:
        pub = bus.publisher(key(keys))
        i = 0
        while True:
            pub.put(encode(messages(i)))
            i += 1
            await asyncio.sleep(every_s)

    return rogue


def _run(res: Resolved, rogue: Callable[[MemoryTransport, Keys], object]) -> InProcessRun:
    return asyncio.run(run_in_process(res, rogue=rogue, timeout_s=120))  # type: ignore[arg-type]


def _assert_reference(res: Resolved, run: InProcessRun) -> None:
    sim = simulate_sampled(
        res.law,
        res.topology,
        res.initial,
        res.scenario.timing.duration,
        profile=res.profile,
        record_every=1,
    )
    assert set(run.exit_codes.values()) == {0}, (run.exit_codes, run.stop_reasons)
    np.testing.assert_array_equal(run.k, np.arange(sim.trajectory.x.shape[0]))
    np.testing.assert_allclose(run.x, sim.trajectory.x, rtol=0, atol=1e-9)


def _vehicle_rejects(run: InProcessRun) -> int:
    return sum(v._part.rejects.total for v in run.vehicles if v._part is not None)


def test_a_forged_last_truth_does_not_end_the_run() -> None:
    res = _resolved("paper-conventional", 2.0)
    forged = TruthMsg.from_arrays(
        res.scenario.timing.steps, 0.0, np.zeros(5), np.zeros(5), np.zeros(5)
    )
    run = _run(res, _rogue(lambda k: k.truth, lambda _i: forged))
    # The whole run, not cut short as "done". The forgery is in the window only at the very
    # end: if it beat the genuine last truth there, the record says so (a conflict, which
    # fails the verdict), never silently.
    last = res.scenario.timing.steps
    genuine = run.x[last].tolist() != [0.0] * 5
    if not genuine:
        run.x[last] = np.nan
    assert genuine or run.truth_conflicts == 1
    sim = simulate_sampled(res.law, res.topology, res.initial, 2.0, record_every=1)
    np.testing.assert_array_equal(run.k, np.arange(last + 1))
    np.testing.assert_allclose(run.x[:last], sim.trajectory.x[:last], rtol=0, atol=1e-9)
    assert run.launcher_rejects > 10


def test_a_forged_reference_far_ahead_sets_no_rally_point() -> None:
    res = _resolved("paper-leader-follower", 3.0)
    run = _run(res, _rogue(lambda k: k.reference, lambda _i: ReferenceMsg(HUGE, 0.0, 999.0)))
    _assert_reference(res, run)
    assert res.profile is not None and run.reference_final == res.profile.final(3.0)
    assert run.launcher_rejects > 10
    assert run.physics is not None and run.physics._part is not None
    assert run.physics._part.rejects.as_dict().get("stamp", 0) > 10


def test_a_control_stamped_far_ahead_captures_no_actuator() -> None:
    res = _resolved("paper-leaderless", 2.0)
    run = _run(
        res, _rogue(lambda k: k.control(2), lambda _i: ControlMsg(vehicle=2, k=HUGE, t=0.0, u=50))
    )
    _assert_reference(res, run)
    assert run.physics is not None and run.physics._part is not None
    assert run.physics._part.rejects.as_dict().get("stamp", 0) > 10


@pytest.mark.parametrize(
    ("label", "k", "x"),
    [("far ahead", 10**6, 1e6), ("a finite 1e308", 0, 1e308)],
)
def test_forged_estimates_ahead_or_out_of_bounds_poison_no_mailbox(
    label: str, k: int, x: float
) -> None:
    res = _resolved("paper-leaderless", 2.0)

    def forged(i: int) -> EstimateMsg:
        return EstimateMsg(vehicle=3, k=k + i, t=0.0, x=x, v=0.0, z=(0.0,), u=0.0)

    run = _run(res, _rogue(lambda keys: keys.estimate(3), forged))
    _assert_reference(res, run)
    reason = "stamp" if label == "far ahead" else "bound"
    rejects = [v._part.rejects.as_dict().get(reason, 0) for v in run.vehicles if v._part]
    assert sum(rejects) > 10, rejects


def test_a_stop_without_the_runs_token_is_not_obeyed() -> None:
    res = _resolved("paper-leaderless", 2.0)
    run = _run(res, _rogue(lambda k: k.stop, lambda _i: StopMsg("impostor says stop"), 0.01))
    _assert_reference(res, run)
    assert "impostor says stop" not in run.stop_reasons.values()
    assert _vehicle_rejects(run) > 10


def test_a_forged_in_window_estimate_is_at_least_counted_as_a_conflict() -> None:
    # What the rules cannot stop on an open fleet: a plausible estimate at the current stamp
    # on a key the forger may publish on. When the genuine one comes second the two copies
    # disagree: counted as a conflict (the first copy stays: nothing says which is genuine).
    res = _resolved("paper-leaderless", 1.0)
    state = {"k": 0}

    async def rogue(bus: MemoryTransport, keys: Keys) -> None:
        pub = bus.publisher(keys.estimate(3))
        while True:
            for k in range(state["k"], state["k"] + 2):
                pub.put(encode(EstimateMsg(vehicle=3, k=k, t=0.0, x=1.0, v=0.0, z=(0.0,), u=0.0)))
            state["k"] += 1
            await asyncio.sleep(0.001)

    run = asyncio.run(run_in_process(res, rogue=rogue, timeout_s=120))
    conflicts = sum(sum(link.conflicts for link in v.links.values()) for v in run.vehicles)
    assert conflicts > 0
