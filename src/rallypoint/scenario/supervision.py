"""``[supervision]``: what the launcher does when a process of the fleet fails.

Keys (all optional)::

    [supervision]
    vehicle = "fail"     # fail | continue | restart: a vehicle that exits, is killed or hangs
    max_restarts = 3     # restart: respawns per vehicle before the run fails
    backoff = 0.5        # restart: seconds before the first respawn, doubled each time

The physics, the leader and the launcher are not negotiable: losing one ends the run
(exit 1, cause in summary.json). A lost dashboard is reported and the fleet goes on.
``restart`` applies to vehicles the launcher spawned (it cannot respawn one started by
hand on another host: that is a ``fail``) and to realtime runs (a lockstep fleet waits
for the lost vehicle's stamps and has no instant at which a newcomer could join).

``continue`` goes on without the lost vehicle: its neighbours drop its edges from their sums
and innovation and the physics from the sensing (docs/runtime.md "Vehicle loss"), in both
clocks. It applies only where the design's N−1 table says the survivors still reach
consensus with the gains they have (verdict ``ok``); losing any other vehicle stops the
run, with that reason. A hung vehicle (realtime) is killed by pid before the fleet goes on.
"""

from __future__ import annotations

from rallypoint.scenario.schema import VEHICLE_POLICIES, SupervisionSpec
from rallypoint.scenario.validate import Table

__all__ = ["parse_supervision"]


def parse_supervision(top: Table, clock: str) -> SupervisionSpec:
    """Read ``[supervision]``; ``restart`` with the lockstep clock is refused."""
    t = top.sub("supervision", ("vehicle", "max_restarts", "backoff"))
    policy = t.choice("vehicle", VEHICLE_POLICIES, "fail")
    if policy == "restart" and clock == "lockstep":
        raise t.fail(
            "vehicle",
            "'fail' with timing.clock = 'lockstep' (a lockstep fleet cannot take a "
            "restarted vehicle back: it has no instant to join at)",
            "'restart'",
        )
    spec = SupervisionSpec(
        vehicle=policy,
        max_restarts=t.integer("max_restarts", 3, ge=0, le=100),
        backoff=t.number("backoff", 0.5, ge=0, le=60),
    )
    t.done()
    return spec
