"""Reference simulator: the whole fleet in one process, sampled exactly as docs/algorithm.md §6.

Vectorised over vehicles (no Python loop over vehicles): per step the plant is propagated
exactly, each observer by ZOH, and every vehicle uses its neighbours' estimates from the
same step, which is what the runtime's vehicles do when no message is late.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.profile import RallyProfile
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology
from rallypoint.model.trajectory import Trajectory

__all__ = ["FloatArray", "InitialState", "SimResult", "simulate_sampled"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class InitialState:
    """True and estimated initial conditions (the physics knows x, v, z; vehicles know ê).

    ``x``, ``v`` (N,); ``z`` (N, nz) exosystem states; ``observer`` (N, 2+nz) = (x̂, v̂, ẑ).
    """

    x: FloatArray
    v: FloatArray
    z: FloatArray
    observer: FloatArray

    @property
    def plant(self) -> FloatArray:
        """Stacked (x, v, z) per vehicle, shape (N, 2+nz)."""
        return np.column_stack([self.x, self.v, self.z])


@dataclass(frozen=True)
class SimResult:
    """A recorded trajectory plus the exact final state at the end of the run."""

    trajectory: Trajectory
    final_plant: FloatArray
    final_observer: FloatArray
    steps: int


def simulate_sampled(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    duration: float,
    *,
    profile: RallyProfile | None = None,
    record_every: int = 1,
    losses: Mapping[int, int] | None = None,
    outages: Mapping[int, tuple[int, int]] | None = None,
) -> SimResult:
    """Run the sampled fleet for ``round(duration / T_s)`` steps (docs/algorithm.md §6 steps 1–4).

    Samples k = 0, m, 2m, … (m = ``record_every``) and the final step are recorded.

    ``losses`` maps a vehicle (0-based) to the step K from which the fleet goes on without
    it (docs/runtime.md "Vehicle loss"): from step K its edges leave the graph for sensing
    and for every neighbour's sums, and its actuator is zero from step K − 1 on (its computer
    died before sending control K − 1). Its body stays in the plant, pushed by its
    disturbance; the survivors no longer see it.

    ``outages`` maps a vehicle (0-based) to ``(K, R)``: it dies at the start of step K and a
    fresh process takes its place at step R (``restart``, docs/runtime.md "Supervision").
    In between the graph is unchanged and everyone holds what they last heard: the physics
    its control of step K − 1, its neighbours its estimate stamped K. At R its observer
    starts again from its initial estimate carried open loop (u = 0, no innovation) to R, as
    a respawned vehicle catches up to the current step.
    """
    ts = law.sample_period
    steps = round(duration / ts)
    lost = dict(losses or {})
    graphs: dict[frozenset[int], FleetMatrices] = {}

    def fleet_at(k: int) -> FleetMatrices:
        gone = frozenset(j for j, since in lost.items() if k >= since)
        if gone not in graphs:
            graphs[gone] = FleetMatrices.build(law.design, topology.without_edges_of(gone))
        return graphs[gone]

    zeroed = sorted((since - 1, j) for j, since in lost.items())
    out_of = dict(outages or {})
    held: dict[int, tuple[float, FloatArray]] = {}  # j -> (control, estimate) while out
    c_d = law.design.shape.C_d
    plant = initial.plant.astype(np.float64, copy=True)
    est = np.asarray(initial.observer, dtype=np.float64).copy()
    rec_idx = [*list(range(0, steps, record_every)), steps]
    n_rec = len(rec_idx)
    n = topology.n
    out = {name: np.empty((n_rec, n)) for name in ("x", "v", "xh", "vh", "d", "dh", "u")}
    t_rec = np.empty(n_rec)
    x0_rec = np.empty(n_rec)
    r = 0
    u = u_prev = np.zeros(n)
    for k in range(steps + 1):
        t = k * ts
        x0 = profile.value(t) if profile is not None else 0.0
        fm = fleet_at(k)
        yr = fm.sensor_readings(plant[:, 0], plant[:, 1], x0)
        sx, sv, sy = fm.relative_terms(est[:, 0], est[:, 1], x0)
        u = law.control(est[:, 1], est[:, 2:], sx, sv)
        for first, j in zeroed:
            if k >= first:
                u[j] = 0.0
        for j, (gone, back) in out_of.items():
            if k == gone:
                held[j] = (float(u_prev[j]), est[j].copy())
            if gone <= k < back:
                u[j] = held[j][0]
        if r < n_rec and rec_idx[r] == k:
            t_rec[r], x0_rec[r] = t, x0
            out["x"][r], out["v"][r] = plant[:, 0], plant[:, 1]
            out["xh"][r], out["vh"][r] = est[:, 0], est[:, 1]
            out["d"][r], out["dh"][r] = plant[:, 2:] @ c_d, est[:, 2:] @ c_d
            out["u"][r] = u
            r += 1
        if k == steps:
            break
        est = law.observer_step(est, u, sy - yr)
        plant = law.plant_step(plant, u)
        u_prev = u
        for j, (gone, back) in out_of.items():
            if gone < k + 1 < back:
                est[j] = held[j][1]  # dead: its neighbours keep its last estimate
            elif k + 1 == back:
                obs0 = np.asarray(initial.observer[j], dtype=np.float64)
                est[j] = np.linalg.matrix_power(law.Phi, back) @ obs0
    traj = Trajectory(
        t=t_rec,
        x=out["x"],
        v=out["v"],
        x_hat=out["xh"],
        v_hat=out["vh"],
        d=out["d"],
        d_hat=out["dh"],
        u=out["u"],
        x0=x0_rec if profile is not None else None,
    )
    return SimResult(traj, plant, est, steps)
