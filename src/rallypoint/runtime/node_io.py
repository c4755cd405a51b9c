"""What each node reads and writes, declared once: keys, message types, and what a step needs.

A node's inputs and outputs are a contract with every other process of the fleet, including
processes written by someone else (docs/wire.md, "A vehicle of your own"). They are declared
here, per node, from its brief and the fleet's keys; the nodes subscribe and publish exactly
these (:class:`~rallypoint.runtime.vehicle_node.VehicleNode`,
:class:`~rallypoint.runtime.physics_node.PhysicsNode`,
:class:`~rallypoint.runtime.leader_node.LeaderNode` look their keys up by port name), and
tests/test_node_io.py checks a running fleet declares nothing else.

A port is ``needed`` when the node's step k waits for that input's stamp k (lockstep) or
counts it missing (realtime): the vehicle's sensor, its neighbours' shares and, for a
vehicle that hears the leader, the reference; the physics' controls (and the reference).
Other inputs (members, lost, command, truth for the leader's pace) steer the run but no
step waits for them.
"""

from __future__ import annotations

from dataclasses import dataclass

from rallypoint.runtime.briefs import LeaderBrief, PhysicsBrief, VehicleBrief
from rallypoint.wire.keys import Keys

__all__ = ["NodeIO", "Port", "leader_io", "physics_io", "vehicle_io"]


@dataclass(frozen=True)
class Port:
    """One input or output: its name in the node, its key (expression), its message type."""

    name: str
    key: str
    message: str
    needed: bool = False


@dataclass(frozen=True)
class NodeIO:
    """A node's declared inputs and outputs."""

    node: str
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]

    def key(self, name: str) -> str:
        """The key of the port called ``name`` (KeyError if the node declares none)."""
        for port in (*self.inputs, *self.outputs):
            if port.name == name:
                return port.key
        raise KeyError(f"{self.node} declares no port {name!r}")

    def needed(self) -> tuple[str, ...]:
        """The names of the inputs a step waits for."""
        return tuple(p.name for p in self.inputs if p.needed)


def vehicle_io(keys: Keys, spec: VehicleBrief) -> NodeIO:
    """Vehicle i: its sensor, each neighbour's share, the reference if it hears the leader,
    the physics' member list; out: its control, its share, its health (docs/wire.md)."""
    i = spec.id
    hears_leader = spec.run.has_leader and spec.b > 0
    inputs = [Port("sensor", keys.sensor(i), "SensorMsg", needed=True)]
    inputs += [
        Port(f"estimate:{j}", keys.estimate(j), "EstimateMsg | SharesMsg", needed=True)
        for j, _ in spec.neighbours
    ]
    if hears_leader:
        inputs.append(Port("reference", keys.reference, "ReferenceMsg", needed=True))
    inputs.append(Port("members", keys.members, "MembersMsg"))
    outputs = (
        Port("control", keys.control(i), "ControlMsg"),
        Port("estimate", keys.estimate(i), "EstimateMsg | SharesMsg"),
        Port("health", keys.health(i), "HealthMsg"),
    )
    return NodeIO(f"vehicle-{i}", tuple(inputs), outputs)


def physics_io(keys: Keys, spec: PhysicsBrief) -> NodeIO:
    """The physics: every control, the launcher's lost vehicles, the reference with a
    leader; out: each vehicle's sensor, the truth, its health, the member list."""
    inputs = [
        Port("controls", keys.all_controls, "ControlMsg", needed=True),
        Port("lost", keys.lost, "LostMsg"),
    ]
    if spec.run.has_leader:
        inputs.append(Port("reference", keys.reference, "ReferenceMsg", needed=True))
    outputs = [Port(f"sensor:{i}", keys.sensor(i), "SensorMsg") for i in range(1, spec.run.n + 1)]
    outputs += [
        Port("truth", keys.truth, "TruthMsg"),
        Port("health", keys.physics_health, "HealthMsg"),
        Port("members", keys.members, "MembersMsg"),
    ]
    return NodeIO("physics", tuple(inputs), tuple(outputs))


def leader_io(keys: Keys, spec: LeaderBrief) -> NodeIO:
    """The leader: commands (``rallypoint command``), the truth to keep lockstep's pace;
    out: the reference."""
    inputs = [Port("command", keys.command, "CommandMsg")]
    if spec.run.clock == "lockstep":
        inputs.append(Port("truth", keys.truth, "TruthMsg"))
    return NodeIO("leader", tuple(inputs), (Port("reference", keys.reference, "ReferenceMsg"),))
