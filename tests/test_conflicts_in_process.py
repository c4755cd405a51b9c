"""An open fleet that says it was contradicted (issue 23, item 3), in one process.

On an open (``security = none``) fleet a second sender can race a process's stamps with
other values: nothing on the wire says which copy is genuine. The receivers count such
*conflicts* per key; the summary carries every process's counts (``conflicts_by_key``) and
the verdict fails naming the key, the count and the remedy, ahead of any convergence
criterion. A lockstep stall that conflicting or rejected messages caused says so.

The rogue is one more endpoint of the in-memory bus (``run_in_process(rogue=...)``), racing
the genuine stamps it hears from the truth; lockstep and realtime (under a virtual clock).
The same races over real Zenoh, one each: tests/test_fleet_conflicts.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from typing import Any

import pytest

from rallypoint.fleet.in_process import InProcessRun, run_in_process, run_virtual_realtime
from rallypoint.report.verdict import Verdict
from rallypoint.runtime.memory_bus import MemoryTransport
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import ControlMsg, DecodeError, EstimateMsg, Message, TruthMsg
from tests.fleet_run import config

REMEDY = "(a second sender on an open fleet: run with --secure)"


def _resolved(clock: str, duration: float = 2.0) -> Resolved:
    overrides = {"timing.duration": duration, "timing.clock": clock}
    return resolve(load_scenario(config("paper-leaderless"), overrides))


def _racing(key: Any, forged: Any) -> Any:
    """A rogue that hears the truth and publishes ``forged(k)`` on ``key(keys)`` for the
    stamps the fleet is at and the next two: in the receivers' window, ahead of or racing
    the genuine ones, with other values."""

    async def rogue(bus: MemoryTransport, keys: Keys) -> None:
        newest = {"k": 0}

        def on_truth(_key: str, payload: bytes, *_: object) -> None:
            with contextlib.suppress(DecodeError):
                newest["k"] = max(newest["k"], decode(payload, TruthMsg).k)

        bus.subscribe(keys.truth, on_truth)
        pub = bus.publisher(key(keys))
        while True:
            k = newest["k"]
            for stamp in range(k, k + 3):
                msg: Message = forged(stamp)
                pub.put(encode(msg))
            await asyncio.sleep(0.001)

    return rogue


def _estimates_of_3(x: float) -> Any:
    return _racing(
        lambda keys: keys.estimate(3),
        lambda k: EstimateMsg(vehicle=3, k=k, t=0.0, x=x, v=0.0, z=(0.0,), u=0.0),
    )


def _controls_of_3(u: float) -> Any:
    return _racing(lambda keys: keys.control(3), lambda k: ControlMsg(vehicle=3, k=k, t=0, u=u))


def _assert_contradicted(s: dict[str, Any], key: str, what: str) -> int:
    """The verdict names the key, its count and the remedy; exit 1; and the count is the
    sum of every receiving process's own count of that key."""
    n = s["conflicts_by_key"].get(key, 0)
    assert n > 0, s["conflicts_by_key"]
    assert s["verdict"] == "failed" and Verdict(s["verdict"], "").exit_code == 1
    assert f"{n} conflicting {what} on {key} {REMEDY}" in s["verdict_reason"], s["verdict_reason"]
    assert s["conflicts_total"] == sum(s["conflicts_by_key"].values()) >= n
    procs = s["processes"]
    per = [v["conflicts_by_key"].get(key, 0) for v in procs["vehicles"].values()]
    per.append(procs["physics"]["conflicts_by_key"].get(key, 0))
    assert sum(per) == n, per
    return n


def _vehicle_conflicts(run: InProcessRun, source: int) -> int:
    """What the vehicles' own counters say of one source (links in lockstep, mailbox in
    realtime), read from the nodes themselves."""
    total = 0
    for v in run.vehicles:
        total += v.box.counters(source).conflicts
        link = v.links.get(source)
        total += link.conflicts if link is not None else 0
    return total


def test_a_lockstep_estimate_race_fails_the_verdict_naming_the_key_and_its_count() -> None:
    run = asyncio.run(run_in_process(_resolved("lockstep"), rogue=_estimates_of_3(100.0)))
    s = run.summary
    n = _assert_contradicted(s, "vehicle/3/estimate", "estimates")
    assert n == _vehicle_conflicts(run, 3)
    # every neighbour of 3 counted them on 3's key, and nobody else
    neighbours = {str(v.spec.id) for v in run.vehicles if any(j == 3 for j, _ in v.neighbours)}
    counted = {i for i, v in s["processes"]["vehicles"].items() if v["conflicts_by_key"]}
    assert counted == neighbours
    assert s["cause"] == s["verdict_reason"] and s["died"] == []


@pytest.mark.slow
def test_a_realtime_estimate_race_fails_the_verdict_naming_the_key_and_its_count() -> None:
    run = run_virtual_realtime(_resolved("realtime"), rogue=_estimates_of_3(100.0))
    n = _assert_contradicted(run.summary, "vehicle/3/estimate", "estimates")
    assert n == _vehicle_conflicts(run, 3)


def test_a_realtime_control_race_is_counted_by_the_physics() -> None:
    run = run_virtual_realtime(_resolved("realtime"), rogue=_controls_of_3(5.0))
    n = _assert_contradicted(run.summary, "vehicle/3/control", "controls")
    assert run.physics is not None and run.physics.control_conflicts == {3: n}


@pytest.mark.slow
def test_a_lockstep_stall_from_a_control_race_says_so() -> None:
    # Forged controls racing vehicle 3's genuine ones push its plant beyond the run's value
    # bound: vehicle 3 rejects its sensor readings (reason "bound") and the lockstep fleet
    # stalls. The summary names the step, the conflicts and the rejects, not only
    # "physics exited with code 1".
    run = asyncio.run(
        run_in_process(
            _resolved("lockstep"),
            rogue=_controls_of_3(9e5),
            lockstep_timeout_s=2.0,
            fail_fast=False,
        )
    )
    s = run.summary
    assert s["died"], s["exit_codes"]
    assert re.fullmatch(r"(physics|vehicle-\d) exited with code 1", s["died"][0]), s["died"]
    n = _assert_contradicted(s, "vehicle/3/control", "controls")
    assert run.physics is not None and n == run.physics.links[3].conflicts
    cause = s["cause"]
    assert cause == s["verdict_reason"]
    m = re.match(r"(physics|vehicle-\d) stalled at step (\d+) \(exited with code 1\): ", cause)
    assert m is not None, cause
    assert int(m.group(2)) < s["steps_expected"]
    rejected = s["rejects_by_key"].get("vehicle/3/sensor", 0)
    assert rejected > 0 and f"{rejected} rejected sensor readings on vehicle/3/sensor" in cause
    assert s["processes"]["vehicles"]["3"]["rejected_by_key"] == {"vehicle/3/sensor": rejected}
