"""Sampled-loop stability: per-mode spectral radius, largest stable T_s, delay margin.

docs/algorithm.md §6. The sampled closed loop is block triangular in (state, estimation error):
its spectral radius is the max over per-mode problems — modes of L (or H) for the
controller, modes of H (or L) for the observer. The delay margin needs the whole
augmented system, because hold-last neighbour delays break the modal decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from rallypoint.model.design import INTERVAL_PROBES, Controller, Design
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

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


def sampled_stability(design: Design, sample_period: float) -> SampledStability:
    """Per-mode spectral radius of the sampled closed loop at T_s."""
    law = SampledLaw.build(design, sample_period)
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
    design: Design, topology: Topology, sample_period: float, delay: int
) -> sp.csr_matrix:
    """One step of the fleet when every neighbour estimate is ``delay`` periods old (hold-last).

    State blocks (each N long): x, v, x̂, v̂, ẑ_1..ẑ_nz, then x̂ and v̂ as they were 1..d
    periods ago. Vehicle i uses its own current estimate and neighbour estimates stamped
    k − d in both the controller and the innovation; its sensor reading is current.
    The plant's own disturbance state is exogenous and left out (it cannot affect stability).
    """
    law = SampledLaw.build(design, sample_period)
    n, nz, d = topology.n, design.nz, delay
    no = 2 + nz
    nb = 4 + nz + 2 * d
    adj = topology.adjacency
    deg = sp.diags(np.asarray(adj.sum(axis=1)).ravel())
    bmat = sp.diags(topology.b_vec if design.uses_absolute else np.zeros(n))
    eye = sp.identity(n, format="csr")
    # Column block indices.
    X, V, XH, VH = 0, 1, 2, 3
    ZH = [4 + m for m in range(nz)]
    BX = [4 + nz + m for m in range(d)]
    BV = [4 + nz + d + m for m in range(d)]
    xh_old = BX[-1] if d else XH
    vh_old = BV[-1] if d else VH
    dc = deg + bmat if design.controller is Controller.LEADER_FOLLOWER else deg
    do = deg + bmat
    ho = do - adj
    g1, g2 = design.g1, design.g2

    Row = dict[int, sp.spmatrix]

    def add(r: Row, col: int, blk: sp.spmatrix) -> None:
        r[col] = r[col] + blk if col in r else blk

    u: Row = {}
    add(u, XH, design.k_cx * dc)
    add(u, xh_old, -design.k_cx * adj)
    add(u, VH, design.k_cv * dc - design.alpha_v * eye)
    add(u, vh_old, -design.k_cv * adj)
    for m in range(nz):
        add(u, ZH[m], law.K_cd[m] * eye)
    eps: Row = {}
    add(eps, XH, g1 * do)
    add(eps, VH, g2 * do)
    add(eps, xh_old, -g1 * adj)
    add(eps, vh_old, -g2 * adj)
    add(eps, X, -g1 * ho)
    add(eps, V, -g2 * ho)

    rows: list[Row] = []
    # Plant (x, v) without the disturbance: Φ[:2,:2], Γ_u[:2].
    for a in (0, 1):
        r: Row = {}
        for col, blk in u.items():
            add(r, col, law.Gamma_u[a] * blk)
        add(r, X, law.Phi[a, 0] * eye)
        add(r, V, law.Phi[a, 1] * eye)
        rows.append(r)
    est_cols = [XH, VH, *ZH]
    for a in range(no):
        r = {}
        for col, blk in u.items():
            add(r, col, law.Gamma_u[a] * blk)
        for col, blk in eps.items():
            add(r, col, law.Gamma_eps[a] * blk)
        for bcol, col in enumerate(est_cols):
            if law.Phi[a, bcol] != 0.0:
                add(r, col, law.Phi[a, bcol] * eye)
        rows.append(r)
    for buf, src in ((BX, XH), (BV, VH)):
        for m in range(d):
            rows.append({src if m == 0 else buf[m - 1]: eye})
    grid = [[r.get(c) for c in range(nb)] for r in rows]
    return sp.csr_matrix(sp.bmat(grid, format="csr"))


def delayed_radius(design: Design, topology: Topology, sample_period: float, delay: int) -> float:
    """Spectral radius with ``delay``-period-old neighbour estimates, agreement mode excluded.

    Leaderless fleets keep the eigenvalue 1 of the agreement position (shifting every
    position and estimate by a constant is an equilibrium); it is removed before taking
    the max.
    """
    m = delay_augmented_matrix(design, topology, sample_period, delay)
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
    design: Design, topology: Topology, sample_period: float, *, max_n: int = 200
) -> int | None:
    """Largest whole number of periods d such that d-period-old neighbour estimates keep
    the loop stable (hold-last, docs/algorithm.md §6), or None when not computed.

    Exponential search then bisection (stability is assumed to be lost once, as d grows).
    Not computed for N > ``max_n`` or the conventional baseline (never stationary).
    """
    if topology.n > max_n or design.controller is Controller.CONVENTIONAL:
        return None

    def stable(d: int) -> bool:
        return delayed_radius(design, topology, sample_period, d) < 1.0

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
