"""The sampled reference with every neighbour estimate d periods old (hold-last delay).

docs/algorithm.md §6: vehicle i uses its own estimate from step k but its neighbours' from step
k − d, in the controller and in the innovation; its sensor reading is current. Before step
d no neighbour estimate has arrived, so the neighbour terms are left out (what a vehicle
process does when it has never heard from a neighbour). This is the system whose stability
:func:`rallypoint.model.margins.delayed_radius` computes, and what a lockstep fleet with a
fixed injected delay of d periods runs.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from rallypoint.model.design import Controller
from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

FloatArray = NDArray[np.float64]


def simulate_delayed(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    duration: float,
    delay: int,
    *,
    record_every: int = 1,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(t, x, v) of the leaderless/conventional fleet with ``delay``-period-old neighbour
    estimates; rows are steps 0, m, 2m, … and the last."""
    if law.design.controller is Controller.LEADER_FOLLOWER:
        raise ValueError("simulate_delayed: leaderless and conventional fleets only")
    ts = law.sample_period
    steps = round(duration / ts)
    fm = FleetMatrices.build(law.design, topology)
    adj = topology.adjacency
    deg = np.asarray(adj.sum(axis=1)).ravel()
    diag_sense = np.asarray(fm.sense.diagonal()).ravel()  # deg (+ b) on the sensing side
    g1, g2 = law.design.g1, law.design.g2
    plant = initial.plant.astype(np.float64, copy=True)
    est = np.asarray(initial.observer, dtype=np.float64).copy()
    past: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=delay + 1)
    rows = [*range(0, steps, record_every), steps]
    t_out: list[float] = []
    x_out: list[FloatArray] = []
    v_out: list[FloatArray] = []
    a_csr = sp.csr_matrix(adj)
    for k in range(steps + 1):
        past.append((est[:, 0].copy(), est[:, 1].copy()))
        yr = fm.sensor_readings(plant[:, 0], plant[:, 1])
        xh, vh = est[:, 0], est[:, 1]
        yh = g1 * xh + g2 * vh
        if k >= delay:
            x_old, v_old = past[0]
            sx = deg * xh - a_csr @ x_old
            sv = deg * vh - a_csr @ v_old
            sy = diag_sense * yh - a_csr @ (g1 * x_old + g2 * v_old)
        else:  # nothing heard from any neighbour yet
            sx = np.zeros_like(xh)
            sv = np.zeros_like(vh)
            sy = fm.b * yh
        u = law.control(vh, est[:, 2:], sx, sv)
        if k == rows[len(t_out)]:
            t_out.append(k * ts)
            x_out.append(plant[:, 0].copy())
            v_out.append(plant[:, 1].copy())
        if k == steps:
            break
        est = law.observer_step(est, u, sy - yr)
        plant = law.plant_step(plant, u)
    return np.array(t_out), np.array(x_out), np.array(v_out)


def spread_growth(x: FloatArray) -> float:
    """log(peak spread over the last third / peak spread over the middle third).

    > 0 grows (unstable), < 0 decays. Peaks over long windows rather than two samples, so
    the phase of a slow oscillation cannot flip the sign.
    """
    s = x.max(axis=1) - x.min(axis=1)
    n = len(s)
    return float(np.log(s[2 * n // 3 :].max() / s[n // 3 : 2 * n // 3].max()))
