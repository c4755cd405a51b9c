"""Write a :class:`~rallypoint.model.trajectory.Trajectory` (the reference simulator's output)
to a ``.rrd`` with the live dashboard's entity layout, so a run and its reference open side
by side in one viewer (``rerun runs/<id>/recording.rrd runs/<name>-simulate/reference.rrd``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from rallypoint.dashboard.facts import dashboard_facts
from rallypoint.dashboard.layout import LayoutFacts, blueprint
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.model.trajectory import Trajectory

if TYPE_CHECKING:
    from rallypoint.scenario.resolve import Resolved

__all__ = ["APPLICATION_ID", "BATCH_ROWS", "facts_of", "steps_of", "write_trajectory_rrd"]

APPLICATION_ID = "rallypoint"
"""Every rallypoint recording shares it, so the viewer shows them in one app."""

#: rows per ``send_columns`` when writing a long trajectory
BATCH_ROWS = 5000


def facts_of(res: Resolved, *, live: bool = False) -> LayoutFacts:
    """The layout facts of a resolved scenario (what the launcher puts in the brief)."""
    f = dashboard_facts(res)
    t = res.scenario.timing
    return LayoutFacts(
        n=res.topology.n,
        sample_period=res.law.sample_period,
        edges=tuple((int(i), int(j)) for i, j, _ in f["edges"]),
        controller=f["controller"],
        has_leader=res.profile is not None,
        absolute=tuple(f["absolute"]),
        C_d=tuple(f["C_d"]),
        time_scale=t.time_scale if live else 1.0,
        steps=t.steps,
        predicted_stop=f["predicted_stop"],
        x_range=(f["x_range"][0], f["x_range"][1]),
        title=res.scenario.name,
        design=f["design"],
        stop_interval=(f["stop_interval"][0], f["stop_interval"][1])
        if f["stop_interval"] is not None
        else None,
    )


def steps_of(traj: Trajectory, sample_period: float) -> np.ndarray:
    """The step index of every recorded sample (``t = k·T_s``, rounded)."""
    return np.rint(np.asarray(traj.t) / sample_period).astype(np.int64)


def write_trajectory_rrd(
    traj: Trajectory, facts: LayoutFacts, path: str | Path, *, recording: str | None = None
) -> Path:
    """Write ``traj`` to ``path`` (overwritten) with the default blueprint; returns the path.

    Estimates, disturbance estimates and controls are written where the trajectory has them
    (not all NaN); the network and process entities of a live run are absent (no network).
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = recording or f"{facts.title}-reference"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=name, send_properties=True)
    try:
        rec.save(out, default_blueprint=blueprint(facts, live=False))
        rec.send_recording_name(name)
        log = DashboardLogger(rec, facts, live=False)
        log.start()
        ks = steps_of(traj, facts.sample_period)
        # a user law may share a speed and no position, or neither (docs/laws.md)
        has_est = bool(np.isfinite(traj.x_hat).any() or np.isfinite(traj.v_hat).any())
        has_u = bool(np.isfinite(traj.u).any())
        log.event(int(ks[0]) if ks.size else 0, "reference simulation (centralised, no network)")
        for lo in range(0, ks.size, BATCH_ROWS):
            sl = slice(lo, lo + BATCH_ROWS)
            log.truth(ks[sl], traj.x[sl], traj.v[sl], traj.d[sl])
            if has_est:
                log.estimates(ks[sl], traj.x_hat[sl], traj.v_hat[sl], traj.d_hat[sl])
            if has_u:
                log.controls(ks[sl], traj.u[sl])
            if traj.x0 is not None and facts.has_leader:
                log.reference(ks[sl], traj.x0[sl])
            log.flush()
        rec.flush()
    finally:
        rec.disconnect()
    return out
