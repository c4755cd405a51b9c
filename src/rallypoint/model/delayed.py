"""The sampled reference with every neighbour estimate d periods old, per staleness policy.

docs/algorithm.md §6: vehicle i's sensor reading is current, its neighbours' newest estimates
are stamped k − d. Before step d no neighbour estimate has arrived, so the neighbour terms are
left out (what a vehicle process does when it has never heard from a neighbour). What the
vehicle then does with a stale estimate is ``network.staleness``:

- ``hold`` pairs its own *current* estimate with the stale one, in the controller and in the
  innovation: u uses Σ_j a_ij (x̂_i[k] − x̂_j[k−d]).
- ``predict`` carries the stale estimate forward d steps through the vehicle model with the
  neighbour's last published control held and zero innovation (exactly
  ``VehicleNode._predict``), and uses the prediction in both places.
- ``aligned`` pairs, in the controller's consensus terms only, the neighbour's estimate
  stamped s with its *own* estimate stamped s: u uses Σ_j a_ij (x̂_i[k−d] − x̂_j[k−d]), so the
  terms cancel over the fleet as in the undelayed loop (docs/algorithm.md §6). The observer's
  innovation is the ``hold`` one (the newest neighbour estimate against the fresh reading),
  and the −α_v v̂_i and K_cd ẑ_i terms use the current estimate.

This is the system whose stability :func:`rallypoint.model.margins.delayed_radius` computes,
and what a lockstep fleet with a fixed injected delay of d periods runs.
"""

from __future__ import annotations

from collections import deque
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from rallypoint.model.design import Controller
from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = ["POLICIES", "DelayedFleet", "check_policy", "simulate_delayed", "spread_growth"]

FloatArray = NDArray[np.float64]
Policy = Literal["hold", "predict", "aligned"]
POLICIES: tuple[Policy, ...] = ("hold", "predict", "aligned")


def check_policy(policy: str, controller: Controller) -> Policy:
    """``policy`` if it is a staleness policy that applies to ``controller``, else ValueError.

    ``aligned`` re-pairs the pairwise terms a_ij (x̂_i − x̂_j); leader-follower's leader term
    b_i (x̂_i − x_0) has no partner, and its stop point is x_0 under any policy anyway.
    """
    if policy not in POLICIES:
        raise ValueError(f"staleness policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    if policy == "aligned" and controller is Controller.LEADER_FOLLOWER:
        raise ValueError("staleness policy 'aligned': leaderless and conventional fleets only")
    return policy


class DelayedFleet:
    """The whole fleet stepped with ``delay``-period-old neighbour estimates.

    Keeps the last d + 1 estimates and the last d + 1 controls (the control an estimate
    message carries is the one computed with it: estimate[s] carries u[s − 1], estimate[0]
    carries 0), which is all any policy needs.
    """

    def __init__(
        self,
        law: SampledLaw,
        topology: Topology,
        initial: InitialState,
        delay: int,
        policy: str = "hold",
    ) -> None:
        if law.design.controller is Controller.LEADER_FOLLOWER:
            raise ValueError("simulate_delayed: leaderless and conventional fleets only")
        if delay < 0:
            raise ValueError(f"delay: expected >= 0 periods, got {delay}")
        self.policy = check_policy(policy, law.design.controller)
        self.law, self.delay = law, delay
        self.fm = FleetMatrices.build(law.design, topology)
        self.adj = sp.csr_matrix(topology.adjacency)
        self.deg = np.asarray(topology.adjacency.sum(axis=1)).ravel()
        self.diag_sense = np.asarray(self.fm.sense.diagonal()).ravel()  # deg (+ b)
        self.plant = initial.plant.astype(np.float64, copy=True)
        self.est = np.asarray(initial.observer, dtype=np.float64).copy()
        self.k = 0
        self.past: deque[FloatArray] = deque(maxlen=delay + 1)  # ê[k−d] … ê[k]
        # u[k−d−1] … u[k−1]; u[−1] = 0 is what estimate[0] carries.
        self.u_past: deque[FloatArray] = deque([np.zeros(topology.n)], maxlen=delay + 1)

    def _predicted(self, old: FloatArray, u_carried: FloatArray) -> FloatArray:
        # The same loop as VehicleNode._predict, vectorised over vehicles.
        e = old.copy()
        for _ in range(self.delay):
            e = e @ self.law.Phi.T + u_carried[:, None] * self.law.Gamma_u
        return e

    def control(self) -> FloatArray:
        """u[k] from the current state (records ê[k] in the history)."""
        law, d = self.law, self.delay
        g1, g2 = law.design.g1, law.design.g2
        self.past.append(self.est.copy())
        xh, vh = self.est[:, 0], self.est[:, 1]
        yh = g1 * xh + g2 * vh
        if self.k >= d:
            old = self.past[0]
            if self.policy == "predict" and d > 0:
                old = self._predicted(old, self.u_past[0])
            xo, vo = old[:, 0], old[:, 1]
            if self.policy == "aligned":
                own = self.past[0]  # own estimate with the neighbours' stamp
                sx = self.deg * own[:, 0] - self.adj @ xo
                sv = self.deg * own[:, 1] - self.adj @ vo
            else:
                sx = self.deg * xh - self.adj @ xo
                sv = self.deg * vh - self.adj @ vo
            self.sy = self.diag_sense * yh - self.adj @ (g1 * xo + g2 * vo)
        else:  # nothing heard from any neighbour yet
            sx = np.zeros_like(xh)
            sv = np.zeros_like(vh)
            self.sy = self.fm.b * yh
        return law.control(vh, self.est[:, 2:], sx, sv)

    def advance(self, u: FloatArray) -> None:
        """Propagate observer and plant with u[k]; k → k + 1."""
        yr = self.fm.sensor_readings(self.plant[:, 0], self.plant[:, 1])
        self.est = self.law.observer_step(self.est, u, self.sy - yr)
        self.plant = self.law.plant_step(self.plant, u)
        self.u_past.append(np.asarray(u, dtype=np.float64).copy())
        self.k += 1


def simulate_delayed(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    duration: float,
    delay: int,
    *,
    record_every: int = 1,
    policy: str = "hold",
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(t, x, v) of the leaderless/conventional fleet with ``delay``-period-old neighbour
    estimates under a staleness ``policy``; rows are steps 0, m, 2m, … and the last."""
    ts = law.sample_period
    steps = round(duration / ts)
    fleet = DelayedFleet(law, topology, initial, delay, policy)
    rows = [*range(0, steps, record_every), steps]
    t_out: list[float] = []
    x_out: list[FloatArray] = []
    v_out: list[FloatArray] = []
    for k in range(steps + 1):
        u = fleet.control()
        if k == rows[len(t_out)]:
            t_out.append(k * ts)
            x_out.append(fleet.plant[:, 0].copy())
            v_out.append(fleet.plant[:, 1].copy())
        if k == steps:
            break
        fleet.advance(u)
    return np.array(t_out), np.array(x_out), np.array(v_out)


def spread_growth(x: FloatArray) -> float:
    """log(peak spread over the last third / peak spread over the middle third).

    > 0 grows (unstable), < 0 decays. Peaks over long windows rather than two samples, so
    the phase of a slow oscillation cannot flip the sign.
    """
    s = x.max(axis=1) - x.min(axis=1)
    n = len(s)
    return float(np.log(s[2 * n // 3 :].max() / s[n // 3 : 2 * n // 3].max()))
