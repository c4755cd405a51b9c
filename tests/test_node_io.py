"""Each node declares its inputs and outputs once (runtime/node_io.py), and does exactly that.

A whole leader-follower fleet runs in one process on the in-memory bus with every
endpoint's declarations recorded: each node publishes and subscribes its declared ports and
nothing else of the fleet's data (the run's own start/stop/liveliness plumbing aside, which
every participant shares).
"""

from __future__ import annotations

import asyncio
from collections import defaultdict

import pytest

from rallypoint.fleet.assemble import build_briefs
from rallypoint.fleet.in_process import run_in_process
from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.memory_bus import MemoryTransport
from rallypoint.runtime.node_io import leader_io, physics_io, vehicle_io
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.keys import Keys
from tests.fleet_run import config

#: what every participant declares whatever its role (runtime/participant.py)
PLUMBING = ("/run/start", "/run/stop")


def test_every_node_publishes_and_subscribes_its_declared_ports(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    declared: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    real_pub, real_sub = MemoryTransport.publisher, MemoryTransport.subscribe
    real_direct = MemoryTransport.subscribe_direct

    def pub(self: MemoryTransport, key: str, **kw: bool) -> object:
        declared[self.name]["out"].add(key)
        return real_pub(self, key, **kw)

    def sub(self: MemoryTransport, key: str, on: object) -> object:
        declared[self.name]["in"].add(key)
        return real_sub(self, key, on)  # type: ignore[arg-type]

    def direct(self: MemoryTransport, key: str, on: object) -> object:
        declared[self.name]["in"].add(key)
        return real_direct(self, key, on)  # type: ignore[arg-type]

    monkeypatch.setattr(MemoryTransport, "publisher", pub)
    monkeypatch.setattr(MemoryTransport, "subscribe", sub)
    monkeypatch.setattr(MemoryTransport, "subscribe_direct", direct)
    res = resolve(
        load_scenario(
            config("paper-leader-follower"), {"timing.duration": 1.0, "timing.clock": "lockstep"}
        )
    )
    run = asyncio.run(run_in_process(res, fleet="io"))
    assert set(run.exit_codes.values()) == {0}
    keys = Keys("io")
    info = RunInfo("io", res.topology.n, 0.01, 100, "lockstep", 1.0, {}, has_leader=True)
    physics, vehicles, leader = build_briefs(res, info)
    assert leader is not None
    ios = [physics_io(keys, physics), leader_io(keys, leader)]
    ios += [vehicle_io(keys, v) for v in vehicles]
    for io in ios:
        seen = declared[io.node]
        ins = {k for k in seen["in"] if not k.endswith(PLUMBING)}
        assert ins == {p.key for p in io.inputs}, io.node
        assert seen["out"] == {p.key for p in io.outputs}, io.node
    # what a step waits for: a vehicle that hears the leader needs the reference too
    v1 = next(io for io in ios if io.node == "vehicle-1")
    v3 = next(io for io in ios if io.node == "vehicle-3")
    assert "reference" in v1.needed() and "reference" not in v3.needed()
    assert v3.needed() == ("sensor", *(f"estimate:{j}" for j, _ in vehicles[2].neighbours))
