"""summary.json's body for one ``up`` run (docs/runtime.md "What `up` writes")."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rallypoint.fleet.procs import ChildProcesses
from rallypoint.model.design import Controller
from rallypoint.model.metrics import assess
from rallypoint.model.trajectory import Trajectory
from rallypoint.report.design_report import delayed_stop_points, fixed_delay
from rallypoint.report.summary import outcome_fields

if TYPE_CHECKING:
    from rallypoint.fleet.launcher import Launcher

__all__ = ["summary_body"]


def summary_body(
    launcher: Launcher,
    ref: Trajectory | None,
    children: ChildProcesses,
    ready_s: float,
    wall: float,
    started: bool,
) -> dict[str, Any]:
    """summary.json's body: what the launcher saw of the run, judged against the reference
    (the survivors only, against the reference with the same losses, under ``continue``)."""
    res, run = launcher.res, launcher.run_info
    traj = launcher.report.trajectory(run.sample_period)
    if traj is not None and ref is not None and launcher.going_on.since:
        traj, ref = launcher.going_on.only_survivors(traj), launcher.going_on.only_survivors(ref)
    final_x0 = launcher.report.final_reference()
    predicted: float | None = None
    if res.profile is not None:
        # The rally point in force at the end (a live command may have moved it).
        predicted = (
            final_x0 if final_x0 is not None else res.profile.final(launcher.scn.timing.duration)
        )
    elif res.user_law is not None:
        predicted = res.predicted_stop  # the law's own predict, or None: no prediction
    elif res.design.controller is Controller.LEADERLESS and ref is not None:
        predicted = float(ref.x[-1].mean())  # the sampled reference's stop point
    body: dict[str, Any] = {
        "faults": launcher.supervisor.timeline(),
        "failure_is_host": launcher.supervisor.failure_is_host,
        "launcher_worst_stall_s": launcher.supervisor.worst_gap_s,
        "scripted_faults": launcher.supervisor.scripted(),
        "scenario": launcher.scn.name,
        "controller": res.scenario.controller,
        "law": res.law_name,
        "mode": "fleet",
        "clock": run.clock,
        "time_scale": run.time_scale,
        "run_id": launcher.run_id,
        "fleet": launcher.fleet,
        "vehicles": res.topology.n,
        "sample_period": run.sample_period,
        "duration": launcher.scn.timing.duration,
        "steps_expected": run.steps,
        "steps_seen": int(traj.t.size) if traj is not None else 0,
        "interrupted": launcher.interrupted.is_set(),
        "started": started,
        "died": launcher.died,
        "exit_codes": {launcher.names.get(k, str(k)): v for k, v in children.exit_codes.items()},
        "pids": {name: pid for pid, name in launcher.names.items()},
        "ready_after_s": ready_s,
        "wall_time_s": wall,
        "run_phase_s": launcher.run_phase_s,
        "zenoh_topology": launcher.topology_used,
        "security": launcher.security,
        "cause": launcher.died[0] if launcher.died else None,
        "sim_speed": (
            launcher.scn.timing.duration / launcher.run_phase_s if launcher.run_phase_s else None
        ),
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
    body.update(launcher.report.process_stats())
    return body
