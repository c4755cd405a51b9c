"""The physics' control input: one decode (fast record or general codec), the vehicle id
bound to the key, every trust rule kept (runtime/trust.py), a lost vehicle's control ignored.

Without processes: a realtime PhysicsNode whose clock is set by hand, fed payloads as the
participant's raw handler would be; a DecodeError is what the participant counts per key.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from rallypoint.fleet.in_process import run_in_process
from rallypoint.runtime.clock import RealtimeClock
from rallypoint.runtime.memory_bus import MemoryTransport
from rallypoint.runtime.physics_node import PhysicsNode
from rallypoint.wire.codec import encode
from rallypoint.wire.fast import pack_control
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import ControlMsg, DecodeError
from tests.test_physics_actuation import _physics
from tests.test_untrusted_wire import _assert_reference, _resolved

KEYS = Keys("unit")


def _node_at(k: int) -> PhysicsNode:
    node = _physics()
    ts = node.run.sample_period
    epoch = time.time_ns() - round((k + 0.25) * ts * 1e9)
    node._clock = RealtimeClock(epoch, ts)
    node._period_k = k
    return node


@pytest.mark.parametrize("encoding", ["fast", "general"])
def test_a_control_on_its_own_key_is_applied_in_either_encoding(encoding: str) -> None:
    node = _node_at(10)
    payload = (
        pack_control(2, 10, 0.1, 1.25)
        if encoding == "fast"
        else encode(ControlMsg(vehicle=2, k=10, t=0.1, u=1.25))
    )
    node._on_control(payload, KEYS.control(2), time.monotonic_ns())
    assert [u for _, u in node.switches[1]] == [1.25]
    assert all(not sw for i, sw in enumerate(node.switches) if i != 1)
    assert node.applied_k[1] == 10


@pytest.mark.parametrize(
    ("payload", "key", "reason"),
    [
        (pack_control(3, 10, 0.1, 1.0), KEYS.control(2), "key"),  # names another vehicle
        (encode(ControlMsg(vehicle=3, k=10, t=0.1, u=1.0)), KEYS.control(2), "key"),
        (pack_control(99, 10, 0.1, 1.0), KEYS.control(99), "key"),  # no vehicle of ours
        (pack_control(2, 10, 0.1, 1.0), "rallypoint/other/vehicle/2/control", "key"),
        (pack_control(2, 10, 0.1, 1.0), "rallypoint/unit/vehicle/²/control", "key"),
        (pack_control(2, 10**9, 0.1, 1.0), KEYS.control(2), "stamp"),  # far ahead
        (pack_control(2, 10, 0.1, 1e300), KEYS.control(2), "bound"),  # finite, out of bounds
        (pack_control(2, 10, 0.1, 1.0)[:-1], KEYS.control(2), "size"),  # truncated
        (b"\xc1\x02" + pack_control(2, 10, 0.1, 1.0)[2:], KEYS.control(2), "version"),
    ],
)
def test_a_control_that_breaks_a_rule_is_rejected_with_its_reason(
    payload: bytes, key: str, reason: str
) -> None:
    node = _node_at(10)
    with pytest.raises(DecodeError) as info:
        node._on_control(payload, key, time.monotonic_ns())
    assert info.value.reason == reason
    assert all(not sw for sw in node.switches) and node.loop_latency_ns == []


def test_a_lost_vehicles_control_is_ignored_and_counted() -> None:
    node = _node_at(10)
    node.lost[2] = 5
    node._on_control(pack_control(2, 10, 0.1, 1.0), KEYS.control(2), time.monotonic_ns())
    node._on_control(pack_control(1, 10, 0.1, 2.0), KEYS.control(1), time.monotonic_ns())
    assert node.controls_from_lost == 1
    assert node.switches[1] == [] and [u for _, u in node.switches[0]] == [2.0]


def test_forged_fast_controls_on_a_vehicles_key_are_counted_there_and_change_nothing() -> None:
    """A rogue on the bus puts fast controls naming vehicle 3 on vehicle 2's key, and
    in-window controls on a key of no vehicle: the lockstep fleet still equals the
    reference, and the physics counts the rejects on those keys."""
    res = _resolved("paper-leaderless", 2.0)

    async def rogue(bus: MemoryTransport, keys: Keys) -> None:
        wrong_id = bus.publisher(keys.control(2))
        nobody = bus.publisher(keys.control(9))
        i = 0
        while True:
            wrong_id.put(pack_control(3, i % 50, 0.0, 50.0))
            nobody.put(pack_control(9, i % 50, 0.0, 50.0))
            i += 1
            await asyncio.sleep(0.002)

    run = asyncio.run(run_in_process(res, rogue=rogue, timeout_s=120))
    _assert_reference(res, run)
    assert run.physics is not None and run.physics._part is not None
    by_key = run.physics._part.rejects_by_key()
    assert by_key.get("vehicle/2/control", 0) > 10, by_key
    assert by_key.get("vehicle/9/control", 0) > 10, by_key
    assert run.physics._part.rejects.as_dict().get("key", 0) > 20
