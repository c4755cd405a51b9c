"""summary.json's body for one run (docs/runtime.md "What `up` writes"), whichever host ran
it: ``rallypoint up``'s launcher (one OS process per node) or the one-process host
(:mod:`rallypoint.fleet.in_process`). Each fills a :class:`RunFacts` from what it saw; the
body, and the verdict on it, come from here alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.fleet.going_on import GoingOn
from rallypoint.model.metrics import assess
from rallypoint.model.trajectory import Trajectory
from rallypoint.report.design_report import delayed_stop_points, fixed_delay
from rallypoint.report.summary import outcome_fields
from rallypoint.report.verdict import cause_of
from rallypoint.runtime.briefs import RunInfo
from rallypoint.scenario.resolve import Resolved

__all__ = ["RunFacts", "summary_body"]


def _against_distribution(dist: dict[str, Any] | None, reached: float | None) -> dict[str, Any]:
    """``predicted_stop_distribution`` and the run's own z-score against it: how many
    standard deviations the stop point is from the predicted mean (issue 24; 0 spread: None)."""
    if dist is None:
        return {"predicted_stop_distribution": None, "stop_z_score": None}
    std = float(dist.get("std") or 0.0)
    z = None
    if reached is not None and std > 0:
        z = (float(reached) - float(dist["mean"])) / std
    inside = None
    if reached is not None:
        inside = float(dist["p05"]) <= float(reached) <= float(dist["p95"])
    return {"predicted_stop_distribution": dist, "stop_z_score": z, "stop_in_interval": inside}


@dataclass
class RunFacts:
    """What a host knows of a finished run: the inputs of :func:`summary_body`."""

    res: Resolved
    run_info: RunInfo
    report: FleetReport
    going_on: GoingOn
    run_id: str
    fleet: str
    started: bool
    ready_after_s: float
    wall_time_s: float
    run_phase_s: float | None
    died: list[str]
    exit_codes: dict[str, int | None]
    pids: dict[str, int]
    interrupted: bool = False
    #: the supervisor's timeline of process faults, and what it made of them
    faults: list[dict[str, Any]] = field(default_factory=list)
    failure_is_host: bool = False
    worst_stall_s: float = 0.0
    scripted: list[dict[str, Any]] = field(default_factory=list)
    zenoh_topology: str = "in-process"
    security: str = "none"
    #: "processes" (rallypoint up) or "in-process" (the one-process host)
    host: str = "processes"
    #: the stop point's distribution under the run's random faults (design report's), or None
    stop_distribution: dict[str, Any] | None = None


def summary_body(facts: RunFacts, ref: Trajectory | None) -> dict[str, Any]:
    """summary.json's body: what the host saw of the run, judged against the reference
    (the survivors only, against the reference with the same losses, under ``continue``)."""
    res, run, going_on = facts.res, facts.run_info, facts.going_on
    scn = res.scenario
    traj = facts.report.trajectory(run.sample_period)
    if traj is not None and ref is not None and going_on.since:
        traj, ref = going_on.only_survivors(traj), going_on.only_survivors(ref)
    final_x0 = facts.report.final_reference()
    predicted: float | None = None
    if res.profile is not None:
        # The rally point in force at the end (a live command may have moved it).
        predicted = final_x0 if final_x0 is not None else res.profile.final(scn.timing.duration)
    elif res.user_law is not None:
        predicted = res.predicted_stop  # the law's own predict, or None: no prediction
    elif res.has_stop_point and ref is not None:
        predicted = float(ref.x[-1].mean())  # the sampled reference's stop point
    body: dict[str, Any] = {
        "faults": facts.faults,
        "failure_is_host": facts.failure_is_host,
        "launcher_worst_stall_s": facts.worst_stall_s,
        "scripted_faults": facts.scripted,
        "scenario": scn.name,
        "controller": scn.controller,
        "law": res.law_name,
        "mode": "fleet",
        "host": facts.host,
        "clock": run.clock,
        "time_scale": run.time_scale,
        "run_id": facts.run_id,
        "fleet": facts.fleet,
        "vehicles": res.topology.n,
        "sample_period": run.sample_period,
        "duration": scn.timing.duration,
        "steps_expected": run.steps,
        "steps_seen": int(traj.t.size) if traj is not None else 0,
        "interrupted": facts.interrupted,
        "started": facts.started,
        "died": facts.died,
        "exit_codes": facts.exit_codes,
        "pids": facts.pids,
        "ready_after_s": facts.ready_after_s,
        "wall_time_s": facts.wall_time_s,
        "run_phase_s": facts.run_phase_s,
        "zenoh_topology": facts.zenoh_topology,
        "security": facts.security,
        "cause": None,  # below, once every process's counts are in
        "sim_speed": (scn.timing.duration / facts.run_phase_s if facts.run_phase_s else None),
    }
    if traj is not None and traj.t.size:
        out = assess(traj, res.tolerances, predicted)
        body.update(outcome_fields(out, predicted))
        if ref is not None:
            body["reference_final_x"] = [float(a) for a in ref.x[-1]]
    else:
        body.update({"converged": False, "predicted_agreement": predicted})
    delay, plain = fixed_delay(res.scenario.network, run.sample_period)
    if delay and plain:  # exact only then (docs/algorithm.md §6); hold/predict/aligned
        policy = res.scenario.network.staleness
        stops = delayed_stop_points(res, delay, (policy,)) or {}
        body["predicted_agreement_delayed"] = stops.get(policy)
    body.update(_against_distribution(facts.stop_distribution, body.get("reached_agreement")))
    body.update(facts.report.process_stats())
    # The first process lost (a lockstep stall: its step, and the rejects and conflicts that
    # explain it), and any conflict of the run: a second sender on an open fleet.
    body["cause"] = cause_of(body)
    return body
