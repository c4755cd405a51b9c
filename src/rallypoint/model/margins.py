"""Sampled-loop stability: per-mode spectral radius, largest stable T_s, delay margin.

docs/algorithm.md §6. The sampled closed loop is block triangular in (state, estimation error):
its spectral radius is the max over per-mode problems — modes of L (or H) for the
controller, modes of H (or L) for the observer. The delay margin needs the whole
augmented system, because stale neighbour estimates break the modal decomposition (under
every staleness policy: ``aligned`` pairs own and neighbour estimates of one stamp, but
the −α_v v̂_i term and the innovation still mix stamps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from rallypoint.model.delay_system import delay_system_matrix
from rallypoint.model.design import INTERVAL_PROBES, Controller, Design
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = [
    "DENSE_AUGMENTED_LIMIT",
    "MAX_DELAY_PERIODS",
    "SampledStability",
    "delay_augmented_matrix",
    "delay_margin_periods",
    "delayed_radius",
    "max_stable_sample_period",
    "sampled_stability",
]

FloatArray = NDArray[np.float64]

#: Largest augmented system solved densely when computing a delay margin.
DENSE_AUGMENTED_LIMIT = 2500
#: The delay-margin search stops here (periods).
MAX_DELAY_PERIODS = 1024


@dataclass(frozen=True)
class SampledStability:
    """Spectral radii of the sampled loop at one T_s (docs/algorithm.md §6)."""

    sample_period: float
    controller_radius: float  # disagreement modes (leader-follower: all modes of H)
    observer_radius: float
    agreement_radius: float  # the agreement mode's velocity eigenvalue, leaderless only

    @property
    def radius(self) -> float:
        """The largest of the three: the loop is stable iff < 1."""
        return max(self.controller_radius, self.observer_radius, self.agreement_radius)

    @property
    def stable(self) -> bool:
        """Schur stable (the agreement position's eigenvalue 1 excepted)."""
        return self.radius < 1.0


def _probe(full: FloatArray, lo: float, hi: float, exhaustive: bool) -> FloatArray:
    if exhaustive:
        return full
    return np.unique(np.concatenate([[lo, hi], np.geomspace(lo, hi, INTERVAL_PROBES)]))


def sampled_stability(
    design: Design, sample_period: float, law: SampledLaw | None = None
) -> SampledStability:
    """Per-mode spectral radius of the sampled closed loop at T_s.

    ``law``, when given, is the design's gains discretised at ``sample_period`` (it does not
    depend on the graph, so a caller checking many graphs builds it once).
    """
    law = law if law is not None else SampledLaw.build(design, sample_period)
    spec = design.spectra
    phi2 = law.Phi[:2, :2]
    g2 = law.Gamma_u[:2]
    if design.controller is Controller.LEADER_FOLLOWER:
        c_modes = _probe(spec.mu, spec.mu1, spec.muN, spec.full)
    else:
        c_modes = _probe(spec.lam[1:], spec.lambda2, spec.lambdaN, spec.full)
    if design.controller is Controller.CONVENTIONAL:
        o_modes = c_modes
    else:
        o_modes = _probe(spec.mu, spec.mu1, spec.muN, spec.full)
    c_rad = 0.0
    for s in c_modes:
        k = np.array([s * design.k_cx, -design.alpha_v + s * design.k_cv])
        c_rad = max(c_rad, float(np.abs(np.linalg.eigvals(phi2 + np.outer(g2, k))).max()))
    gk_c = np.outer(law.Gamma_eps, design.C_o)
    o_rad = 0.0
    for s in o_modes:
        o_rad = max(o_rad, float(np.abs(np.linalg.eigvals(law.Phi + s * gk_c)).max()))
    agree = abs(1.0 - design.alpha_v * sample_period) if design.alpha_v > 0 else 0.0
    return SampledStability(float(sample_period), c_rad, o_rad, agree)


def max_stable_sample_period(
    design: Design, *, lo: float = 1e-4, hi: float = 10.0, rtol: float = 1e-6
) -> float:
    """The largest T_s below which the sampled loop is stable (scan, then bisection).

    Scans a geometric grid upward for the first unstable T_s, then bisects between it and
    the last stable one; returns ``hi`` if nothing up to ``hi`` is unstable.
    """
    if not sampled_stability(design, lo).stable:
        return 0.0
    grid = np.geomspace(lo, hi, 80)
    prev = lo
    for t in grid[1:]:
        if not sampled_stability(design, float(t)).stable:
            a, b = prev, float(t)
            while b - a > rtol * b:
                mid = 0.5 * (a + b)
                if sampled_stability(design, mid).stable:
                    a = mid
                else:
                    b = mid
            return a
        prev = float(t)
    return hi


def delay_augmented_matrix(
    design: Design, topology: Topology, sample_period: float, delay: int, policy: str = "hold"
) -> sp.csr_matrix:
    """One step of the fleet when every neighbour estimate is ``delay`` periods old.

    The plant (x, v), the observer (x̂, v̂, ẑ) and the delay lines the staleness ``policy``
    reads (docs/algorithm.md §6): for ``hold`` vehicle i pairs its current estimate with
    neighbour estimates stamped k − d in the controller and the innovation; ``aligned`` pairs
    them with its own estimate stamped k − d in the controller's consensus terms;
    ``predict`` carries them forward d steps first. The sensor reading is current. The
    plant's own disturbance state is exogenous and left out (it cannot affect stability).
    See :func:`rallypoint.model.delay_system.delay_system_matrix`.
    """
    law = SampledLaw.build(design, sample_period)
    return delay_system_matrix(law, topology, delay, policy)


def delayed_radius(
    design: Design, topology: Topology, sample_period: float, delay: int, policy: str = "hold"
) -> float:
    """Spectral radius with ``delay``-period-old neighbour estimates under ``policy``,
    agreement mode excluded.

    Leaderless fleets keep the eigenvalue 1 of the agreement position (shifting every
    position and estimate by a constant is an equilibrium); it is removed before taking
    the max.
    """
    m = delay_augmented_matrix(design, topology, sample_period, delay, policy)
    size = m.shape[0]
    if size <= DENSE_AUGMENTED_LIMIT:
        vals = np.linalg.eigvals(m.toarray())
    else:
        k = min(8, size - 2)
        vals = spla.eigs(m, k=k, which="LM", return_eigenvectors=False, tol=1e-9, maxiter=20000)
    mags = np.abs(vals)
    if design.controller is Controller.LEADERLESS:
        j = int(np.argmin(np.abs(vals - 1.0)))
        if abs(vals[j] - 1.0) < 1e-6:
            mags = np.delete(mags, j)
    return float(mags.max()) if mags.size else 0.0


def delay_margin_periods(
    design: Design,
    topology: Topology,
    sample_period: float,
    *,
    max_n: int = 200,
    policy: str = "hold",
) -> int | None:
    """Largest whole number of periods d such that d-period-old neighbour estimates keep
    the loop stable under the staleness ``policy`` (docs/algorithm.md §6), or None when not
    computed.

    Exponential search then bisection (stability is assumed to be lost once, as d grows).
    Not computed for N > ``max_n``, the conventional baseline (never stationary) or a policy
    that does not apply to the controller (``aligned`` with leader-follower).
    """
    if topology.n > max_n or design.controller is Controller.CONVENTIONAL:
        return None
    if policy == "aligned" and design.controller is Controller.LEADER_FOLLOWER:
        return None

    def stable(d: int) -> bool:
        return delayed_radius(design, topology, sample_period, d, policy) < 1.0

    if not stable(0):
        return -1
    lo, hi = 0, 1
    while stable(hi):
        lo, hi = hi, hi * 2
        if hi > MAX_DELAY_PERIODS:
            return MAX_DELAY_PERIODS
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo
