"""Cut a resolved scenario into the brief of every process of a fleet.

Each process is told only what it may know (:mod:`rallypoint.runtime.briefs`): a vehicle
its id, neighbours, b_i, gains and disturbance shape; the physics the truth; the leader the
rally-point profile; the dashboard what it draws.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rallypoint.dashboard.facts import dashboard_facts
from rallypoint.fleet import network_plan
from rallypoint.plugin.law_loader import build_law
from rallypoint.runtime.briefs import (
    DashboardBrief,
    GainsSpec,
    LeaderBrief,
    PhysicsBrief,
    RunInfo,
    VehicleBrief,
)
from rallypoint.runtime.trust import value_bound
from rallypoint.scenario.resolve import Resolved
from rallypoint.wire.fast import estimate_shares

__all__ = ["build_briefs", "build_dashboard_brief", "law_of", "run_value_bound"]


def run_value_bound(res: Resolved) -> float:
    """The bound on every honest value of this run (:func:`rallypoint.runtime.trust.value_bound`).

    The disturbance is bounded by its exosystem state's size (sinusoids keep |z|; a ramp
    grows, so |z| is scaled by the duration): generous, which is all a bound against
    forgeries must be.
    """
    plant = res.initial.plant
    duration = res.scenario.timing.duration
    c_d = float(np.abs(res.design.shape.C_d).max()) if res.design.shape.C_d.size else 0.0
    z = np.abs(plant[:, 2:]).sum(axis=1) * c_d * (1.0 + duration)
    steps = [float(x) for _, x in res.profile.steps] if res.profile is not None else []
    return value_bound([*plant[:, 0].tolist(), *steps], plant[:, 1].tolist(), z.tolist(), duration)


def law_of(res: Resolved, staleness: str, aligned: dict[str, int]) -> tuple[str, dict[str, Any]]:
    """The law every vehicle runs, as its brief names it (:meth:`Resolved.vehicle_law`)."""
    return res.vehicle_law(staleness, aligned)


def build_briefs(
    res: Resolved, run: RunInfo
) -> tuple[PhysicsBrief, list[VehicleBrief], LeaderBrief | None]:
    """Split a resolved scenario into what each process may know."""
    gains = GainsSpec.of(res.law)
    topo = res.topology
    staleness = res.scenario.network.staleness
    aligned = network_plan.aligned_fields(res.scenario.network, run.sample_period, run.clock)
    law_ref, law_params = law_of(res, staleness, aligned)
    vehicles = [
        VehicleBrief(
            run=run,
            id=i + 1,
            neighbours=[(j + 1, w) for j, w in sorted(topo.neighbours(i).items())],
            b=float(topo.b[i]) if res.design.uses_absolute else 0.0,
            gains=gains,
            observer0=res.initial.observer[i].tolist(),
            impair=network_plan.vehicle_links(
                res.scenario, i + 1, [j + 1 for j in sorted(topo.neighbours(i))]
            ),
            staleness=staleness,
            **aligned,
            law_ref=law_ref,
            law_params=law_params,
        )
        for i in range(topo.n)
    ]
    physics = PhysicsBrief(
        run=run,
        edges=[(i + 1, j + 1, w) for i, j, w in topo.edges],
        b=[float(b) if res.design.uses_absolute else 0.0 for b in topo.b],
        gains=gains,
        plant0=res.initial.plant.tolist(),
        impair=network_plan.control_links(res.scenario, topo.n),
    )
    leader = None
    if res.profile is not None:
        leader = LeaderBrief(
            run=run,
            steps=[list(s) for s in res.profile.steps],  # type: ignore[misc]
            absolute=[i + 1 for i, b in enumerate(topo.b) if b > 0],
        )
    return physics, vehicles, leader


def build_dashboard_brief(
    res: Resolved,
    run: RunInfo,
    *,
    run_id: str,
    sink: str,
    rrd_path: str,
    report_path: str,
    url: str = "",
    web_port: int = 9090,
    grpc_port: int = 9876,
    report: dict[str, Any] | None = None,
) -> DashboardBrief:
    """The dashboard's brief for a run (recording named after the run id).

    Lockstep runs faster than real time and its recording is the deliverable, so the
    dashboard tolerates a longer lag there before it downsamples. ``shares`` names what the
    vehicles' law shares when that is not the estimate layout (x, v, u, ẑ): the dashboard
    then reads shares records on the estimate keys (empty for the built-in laws).
    """
    aligned = network_plan.aligned_fields(res.scenario.network, run.sample_period, run.clock)
    law_ref, law_params = law_of(res, res.scenario.network.staleness, aligned)
    shares = tuple(build_law(law_ref, law_params).shares)
    return DashboardBrief(
        run=run,
        run_id=run_id,
        title=res.scenario.name,
        sink=sink,
        url=url,
        web_port=web_port,
        grpc_port=grpc_port,
        recording=run_id,
        rrd_path=rrd_path,
        report_path=report_path,
        max_lag_s=30.0 if run.clock == "lockstep" else 1.0,
        flush_s=1.0 if sink == "save" else 0.5,
        shares=[] if shares == estimate_shares(res.design.nz) else list(shares),
        **dashboard_facts(res, report),
    )
