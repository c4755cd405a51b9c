"""The launcher's part of ``[supervision] vehicle = "continue"``: go on without a lost vehicle.

docs/runtime.md "Vehicle loss". The supervisor decides (a vehicle died or hung); this module
knows, before the run, which losses the fleet survives — the design's N−1 table
(:mod:`rallypoint.model.vehicle_loss`): only a loss whose verdict is ``ok`` (the survivors
stay connected with H ≻ 0 and the gains designed for the whole fleet still certify every
mode) is gone on from; any other stops the run, with the table's reason — and during the
run it carries the decision out:

1. tells the physics, on ``run/lost`` (:class:`LostMsg`, with the run token), again every
   supervision tick until the physics' ``physics/members`` (:class:`MembersMsg`) lists the
   vehicle: a lost message must not leave the fleet waiting;
2. kills the process by pid if it is still running (a hang): it must not come back into a
   fleet that has dropped it (one started by hand is told by the members message, and stops);
3. for the summary, keeps the step K the physics chose, and judges the survivors only: their
   spread and speeds, and, leaderless, where they should stop — the reference run with the
   same losses (exact in lockstep) and the sampled Lemma 1 from the state at K.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.fleet.supervisor import Supervisor
from rallypoint.model.reference import SimResult, simulate_sampled
from rallypoint.model.trajectory import Trajectory
from rallypoint.model.vehicle_loss import stop_after_losses, vehicle_loss, without_vehicles
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved
from rallypoint.scenario.schema import ProcessFault
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.messages import DecodeError, LostMsg, MembersMsg

__all__ = ["GoingOn", "outages_of", "restart_fields"]


class GoingOn:
    """What ``continue`` needs of the launcher, for one run."""

    def __init__(self, res: Resolved) -> None:
        self.res = res
        self.token = ""  # the run's token, once the run is prepared (attach)
        self.enabled = res.scenario.supervision.vehicle == "continue"
        #: vehicles the launcher has given up on, not yet confirmed by the physics
        self.pending: set[int] = set()
        #: vehicle id -> the step K from which the fleet is without it (the physics' word)
        self.since: dict[int, int] = {}
        self.rejects = 0
        self._put: Callable[[bytes], None] | None = None

    # --- before the run ------------------------------------------------------------------

    def why_not(self, name: str) -> str | None:
        """Why the fleet cannot go on without ``name`` (None: it can): its row of the N−1
        table (``design``'s, computed when the loss happens); after earlier losses, the
        same check on the graph they left."""
        return self.why_not_all([int(name.split("-")[1])])

    def why_not_all(self, vehicles: Sequence[int]) -> str | None:
        """Why the fleet cannot go on without all of ``vehicles`` at once (a pack process
        lost with its vehicles; None: it can). The check is the N−1 row of the last of them
        on the graph the others — and every earlier loss — leave: the survivors' graph
        G − lost is what is judged, not each loss on its own (without vehicle 4 alone
        vehicle 5 is cut off; without 4 and 5 the rest may be whole)."""
        res = self.res
        new = [v for v in sorted(set(vehicles)) if v not in self.pending]
        if not new:
            return None
        *others, last = new
        gone = sorted(self.pending | set(others))
        reduced, keep = without_vehicles(res.topology, [g - 1 for g in gone])
        if reduced.n < 3:
            return "a lone survivor has no graph"
        ids = keep.tolist()
        row = vehicle_loss(res.design, reduced, res.law, ids.index(last - 1))
        if row.refusal is None:
            return None
        # cut_off counts in the reduced graph's ids: name the survivors by their own
        row = replace(row, cut_off=tuple(int(ids[c - 1]) + 1 for c in row.cut_off))
        why = row.refusal
        if others:
            why = f"without {', '.join(f'vehicle-{g}' for g in new)}: {why}"
        if not self.pending:
            return why
        lost = ", ".join(f"vehicle-{g}" for g in sorted(self.pending))
        return f"after {lost}, its loss is {row.verdict}"

    # --- during the run ------------------------------------------------------------------

    def attach(self, put_lost: Callable[[bytes], None], run_token: str) -> None:
        """The publisher of ``run/lost`` and the run's token, once the session is open."""
        self._put, self.token = put_lost, run_token

    def lose(self, vehicle: int) -> None:
        """The supervisor gave ``vehicle`` up: tell the physics (now and every tick)."""
        self.pending.add(vehicle)
        self.tick()

    def tick(self) -> None:
        """Every supervision tick: repeat what the physics has not confirmed yet."""
        if self._put is None:
            return
        for j in sorted(self.pending - set(self.since)):
            self._put(encode(LostMsg(j, self.token)))

    def on_members(self, _key: str, payload: bytes) -> None:
        """``physics/members``: the step each vehicle was dropped from (token checked)."""
        try:
            msg = decode(payload, MembersMsg)
            if self.token and msg.token != self.token:
                raise DecodeError("MembersMsg.token: not this run's physics", "token")
        except DecodeError:
            self.rejects += 1
            return
        for j, k in zip(msg.lost, msg.since, strict=True):
            self.since.setdefault(j, k)

    # --- the summary ---------------------------------------------------------------------

    def survivors(self, n: int) -> list[int]:
        """0-based ids of the vehicles still in the fleet at the end."""
        return [i for i in range(n) if i + 1 not in self.since]

    def reference(self, record_every: int) -> SimResult:
        """The sampled reference with the same losses (docs/runtime.md "Vehicle loss"); a
        user law's reference knows no losses (its survivors are judged on the run alone)."""
        res = self.res
        if res.user_law is not None:
            return reference_run(res, record_every=record_every)
        return simulate_sampled(
            res.law,
            res.topology,
            res.initial,
            res.scenario.timing.duration,
            profile=res.profile,
            record_every=record_every,
            losses={j - 1: k for j, k in self.since.items()},
        )

    def only_survivors(self, traj: Trajectory) -> Trajectory:
        """The trajectory of the survivors alone (what ``continue`` is judged on)."""
        keep = self.survivors(traj.x.shape[1])
        cols = {
            name: getattr(traj, name)[:, keep]
            for name in ("x", "v", "x_hat", "v_hat", "d", "d_hat", "u")
        }
        return replace(traj, **cols)

    def fields(self, ref: SimResult) -> dict[str, Any]:
        """summary.json's ``continue`` fields."""
        res = self.res
        keep = self.survivors(res.topology.n)
        stop = None
        if res.has_stop_point and self.since:
            stop = stop_after_losses(
                res.law, res.topology, res.initial, {j - 1: k for j, k in self.since.items()}
            )
        return {
            "lost_vehicles": {str(j): k for j, k in sorted(self.since.items())},
            "lost_unconfirmed": sorted(self.pending - set(self.since)),
            "survivors": [i + 1 for i in keep],
            "predicted_agreement_after_loss": stop,
            "reference_survivors_final_x": [float(a) for a in np.asarray(ref.final_plant)[keep, 0]],
            "members_rejects": self.rejects,
        }


def restart_fields(
    res: Resolved, outages: dict[int, tuple[int, int]], record_every: int
) -> dict[str, Any]:
    """``restart``: where the fleet should stop after its vehicles' outages.

    ``outages`` maps a vehicle id to (K, R): lost at step K (the scripted step, or the
    newest truth when the loss was detected), back at step R (the step the respawned
    process began at, from its health). The reference with the same outages (hold-last while
    out, a fresh observer at R: :func:`~rallypoint.model.reference.simulate_sampled`) says
    where a leaderless fleet ends; realtime only, so the prediction is as good as K and R.
    """
    fields: dict[str, Any] = {
        "restart_outages": {str(j): [k, r] for j, (k, r) in sorted(outages.items())},
        "predicted_agreement_after_restart": None,
    }
    if res.has_stop_point and outages:
        sim = simulate_sampled(
            res.law,
            res.topology,
            res.initial,
            res.scenario.timing.duration,
            record_every=record_every,
            outages={j - 1: kr for j, kr in outages.items()},
        )
        fields["predicted_agreement_after_restart"] = float(sim.final_plant[:, 0].mean())
    return fields


def outages_of(
    supervisor: Supervisor,
    report: FleetReport,
    faults: Sequence[ProcessFault],
    sample_period: float,
) -> dict[int, tuple[int, int]]:
    """Vehicles respawned once and back: id -> (step lost, step rejoined).

    The step lost is the scripted one, or the newest truth when the loss was detected; the
    step rejoined is the one the respawned process says it began at (its health)."""
    out: dict[int, tuple[int, int]] = {}
    for m in supervisor.members.values():
        if m.role != "vehicle" or m.restarts != 1 or not m.events:
            continue
        event = m.events[0]
        scripted = [f.at for f in faults if f.process in m.names and f.action == "restart"]
        lost_at = scripted[0] if event.action.endswith("(scripted)") and scripted else None
        # a pack process: each of its vehicles was out, from the same step to its own join
        for j in m.vehicles or (int(m.name.split("-")[1]),):
            health = report.health.get(j)
            back = health.extra.get("first_step") if health is not None else None
            if event.rejoined_at_s is None or event.sim_time_s is None or not back:
                continue
            k = round((lost_at if lost_at is not None else event.sim_time_s) / sample_period)
            out[j] = (k, int(back))
    return out
