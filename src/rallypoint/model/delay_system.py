"""The fleet with a fixed d-period neighbour delay as one linear system, and where it stops.

docs/algorithm.md §6. From step d on (before it no neighbour estimate has arrived), one step
of :class:`rallypoint.model.delayed.DelayedFleet` is linear and time-invariant in the
augmented state

    s = (x, v, x̂, v̂, ẑ_1..ẑ_nz, history),  s[k+1] = M s[k] + G w[k],

with the plant's disturbance states w (exogenous: w[k+1] = e^{S_d T_s} w[k]) entering the
plant's (x, v) rows only. The history holds what the policy reads: ``hold`` and ``aligned``
the (x̂, v̂) of 1..d periods ago; ``predict`` the (x, v) of the predictions made from the
estimates of 1..d periods ago, plus u[k−1] (an estimate message carries the control computed
with it, and the prediction uses it) — the same dynamics as delaying the whole ê and u,
without the delay lines' extra zero eigenvalues. Blocks are N
long, vehicle index inside a block.

Stop point (leaderless). M has the simple eigenvalue 1 of the agreement position, right
eigenvector r (1 on every x, x̂ and history-x̂ entry, 0 elsewhere), left eigenvector ℓ with
ℓ r = 1, and every other eigenvalue inside the unit circle below the delay margin. Split w
along the eigenvectors of e^{S_d T_s} (eigenvalues φ_m):

- constant modes (φ = 1): a particular fixed point p, (M − I) p = −G w_c, exists when the
  disturbance is cancelled (ẑ = z, at rest), so s − p obeys s[k+1] − p = M (s[k] − p)
  and ℓ (s − p) is invariant;
- the other modes w_m[k] = φ_m^k w_m[0]: ℓ s[k] + μ_m w_m[k] with μ_m = ℓ G_m / (1 − φ_m)
  is invariant, and on the forced steady response (φ I − M) Π_m = G_m it is zero.

Hence the agreement position is x_∞ = ℓ (s[d] − p) + Σ_m μ_m w_m[d] (+ p's x, here its mean),
exact for any disturbance whose e^{S_d T_s} is diagonalisable (constant, sinusoid, constant +
sinusoid); a ramp (a Jordan block) gets None. It is one sparse LU of M − I bordered by r,
used for ℓ (transposed) and p. The first d steps are run exactly, because they are not of
this form (neighbours left out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from rallypoint.model.delayed import DelayedFleet, check_policy
from rallypoint.model.design import Controller
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = ["JORDAN_COND", "DelayLayout", "delay_system_matrix", "predicted_stop_point"]

FloatArray = NDArray[np.float64]
Row = dict[int, sp.spmatrix]

#: e^{S_d T_s} with an eigenvector basis worse conditioned than this counts as a Jordan block.
JORDAN_COND = 1e8


@dataclass(frozen=True)
class DelayLayout:
    """Block indices of the augmented state (see the module docstring)."""

    nz: int
    delay: int
    policy: str

    @property
    def est(self) -> list[int]:
        """The current estimate's blocks: x̂, v̂, ẑ_1..ẑ_nz."""
        return [2 + c for c in range(2 + self.nz)]

    @property
    def predicts(self) -> bool:
        """Whether the history holds predictions (and u[k − 1] is a block)."""
        return self.policy == "predict" and self.delay > 0

    def hist(self, comp: int, m: int) -> int:
        """Component ``comp`` (0: x, 1: v) of what was stored m = 1..d periods ago."""
        return 4 + self.nz + (m - 1) * 2 + comp

    @property
    def u_prev(self) -> int:
        """u[k − 1] (predict only)."""
        return 4 + self.nz + 2 * self.delay

    @property
    def blocks(self) -> int:
        """Number of N-long blocks."""
        return 4 + self.nz + 2 * self.delay + (1 if self.predicts else 0)


def _add(r: Row, col: int, blk: sp.spmatrix) -> None:
    r[col] = r[col] + blk if col in r else blk


def _left(mat: sp.spmatrix, r: Row) -> Row:
    return {c: sp.csr_matrix(mat @ b) for c, b in r.items()}


def _combine(*terms: tuple[float, Row]) -> Row:
    out: Row = {}
    for s, r in terms:
        for c, b in r.items():
            _add(out, c, s * b)
    return out


def _prediction(law: SampledLaw, d: int) -> tuple[FloatArray, FloatArray]:
    """(Φ^d, Σ_{m<d} Φ^m Γ_u): ``VehicleNode._predict`` over d steps, as matrices."""
    pw = np.linalg.matrix_power(law.Phi, d)
    q = sum((np.linalg.matrix_power(law.Phi, m) @ law.Gamma_u for m in range(d)), law.Gamma_u * 0)
    return pw, np.asarray(q, dtype=np.float64)


def delay_system_matrix(
    law: SampledLaw, topology: Topology, delay: int, policy: str = "hold"
) -> sp.csr_matrix:
    """M: one step of the fleet with ``delay``-period-old neighbour estimates under
    ``policy``, from step d on (module docstring; the disturbance input G is left out)."""
    design = law.design
    lay = DelayLayout(design.nz, delay, check_policy(policy, design.controller))
    n, nz, d = topology.n, design.nz, delay
    adj = sp.csr_matrix(topology.adjacency)
    deg = sp.diags(np.asarray(adj.sum(axis=1)).ravel())
    bmat = sp.diags(topology.b_vec if design.uses_absolute else np.zeros(n))
    eye = sp.identity(n, format="csr")
    X, V, XH, VH = 0, 1, 2, 3
    ZH = lay.est[2:]
    lf = design.controller is Controller.LEADER_FOLLOWER
    dc = deg + bmat if lf else deg
    do = deg + bmat
    ho = do - adj
    g1, g2 = design.g1, design.g2

    # The neighbour's value as used (x_nb, v_nb) and the own value paired with it.
    def newest(comp: int) -> Row:
        return {lay.hist(comp, d) if d else lay.est[comp]: eye}

    x_nb, v_nb = newest(0), newest(1)
    if policy == "aligned":
        x_own, v_own = newest(0), newest(1)
    else:
        x_own, v_own = {XH: eye}, {VH: eye}

    u = _combine(
        (design.k_cx, _left(dc, x_own)),
        (-design.k_cx, _left(adj, x_nb)),
        (design.k_cv, _left(dc, v_own)),
        (-design.k_cv, _left(adj, v_nb)),
        (-design.alpha_v, {VH: eye}),
    )
    for m in range(nz):
        _add(u, ZH[m], float(law.K_cd[m]) * eye)
    eps = _combine(
        (g1, {XH: do}),
        (g2, {VH: do}),
        (-g1, _left(adj, x_nb)),
        (-g2, _left(adj, v_nb)),
        (-g1, {X: ho}),
        (-g2, {V: ho}),
    )

    rows: list[Row] = []
    for a in (0, 1):  # plant (x, v) without the disturbance: Φ[:2,:2], Γ_u[:2]
        r = _combine((float(law.Gamma_u[a]), u))
        _add(r, X, law.Phi[a, 0] * eye)
        _add(r, V, law.Phi[a, 1] * eye)
        rows.append(r)
    for a in range(2 + nz):
        r = _combine((float(law.Gamma_u[a]), u), (float(law.Gamma_eps[a]), eps))
        for bcol, col in enumerate(lay.est):
            if law.Phi[a, bcol] != 0.0:
                _add(r, col, law.Phi[a, bcol] * eye)
        rows.append(r)
    if lay.predicts:
        # What a neighbour will use d steps from now: Φ^d ê[k] + Σ_{m<d} Φ^m Γ_u u[k−1]
        # (estimate[k] carries u[k−1]), so the delay line needs only its (x, v).
        pw, q = _prediction(law, d)
        for a in (0, 1):
            r = {col: pw[a, c] * eye for c, col in enumerate(lay.est) if pw[a, c] != 0.0}
            _add(r, lay.u_prev, float(q[a]) * eye)
            rows.append(r)
    else:
        rows += [{XH: eye}, {VH: eye}] if d else []
    for m in range(2, d + 1):
        rows += [{lay.hist(0, m - 1): eye}, {lay.hist(1, m - 1): eye}]
    if lay.predicts:
        rows.append(u)
    nb_ = lay.blocks
    assert len(rows) == nb_
    grid = [[r.get(c) for c in range(nb_)] for r in rows]
    for c in range(nb_):  # bmat needs every block column's width
        if all(g[c] is None for g in grid):
            grid[c][c] = sp.csr_matrix((n, n))
    return sp.csr_matrix(sp.bmat(grid, format="csr"))


def _state_at_delay(fleet: DelayedFleet, lay: DelayLayout) -> FloatArray:
    """The augmented state s[d] in :class:`DelayLayout` order (vehicle index inside)."""
    n = fleet.plant.shape[0]
    blocks = np.zeros((lay.blocks, n))
    blocks[0], blocks[1] = fleet.plant[:, 0], fleet.plant[:, 1]
    for c, col in enumerate(lay.est):
        blocks[col] = fleet.est[:, c]
    past = list(fleet.past)  # ê[0] … ê[d−1] (control() of step d has not run)
    us = list(fleet.u_past)  # u[−1] … u[d−1]
    if lay.predicts:
        pw, q = _prediction(fleet.law, lay.delay)
        # u_past holds u[s−1] at index s (0 ≤ s < d): what estimate[s] carried.
        past = [e @ pw.T + us[s][:, None] * q for s, e in enumerate(past)]
        blocks[lay.u_prev] = us[-1]
    for m in range(1, lay.delay + 1):
        for c in (0, 1):
            blocks[lay.hist(c, m)] = past[-m][:, c]
    return blocks.ravel()


def predicted_stop_point(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    delay_periods: int,
    policy: str = "hold",
) -> float | None:
    """Where a leaderless fleet stops with every neighbour estimate ``delay_periods`` old
    (fixed, on every link; neighbours left out until their first message), per ``policy``.

    Exact (module docstring); None for other controllers and for disturbances whose
    e^{S_d T_s} is not diagonalisable (ramp). Meaningful only below the policy's delay margin
    (:func:`rallypoint.model.margins.delay_margin_periods`). With ``delay_periods = 0`` it is
    :func:`rallypoint.model.agreement.predicted_agreement_sampled`.
    """
    design = law.design
    if design.controller is not Controller.LEADERLESS:
        return None
    d = int(delay_periods)
    lay = DelayLayout(design.nz, d, check_policy(policy, design.controller))
    n = topology.n
    fvals, fvecs = np.linalg.eig(law.Phi[2:, 2:])  # e^{S_d T_s}
    if np.linalg.cond(fvecs) > JORDAN_COND:
        return None
    fleet = DelayedFleet(law, topology, initial, d, policy)
    for _ in range(d):
        fleet.advance(fleet.control())
    s_d = _state_at_delay(fleet, lay)
    m = delay_system_matrix(law, topology, d, policy)
    size = m.shape[0]
    r = np.zeros((lay.blocks, n))
    r[0] = r[2] = 1.0
    for k in range(1, d + 1):
        r[lay.hist(0, k)] = 1.0
    rv = r.ravel()
    rc = sp.csc_matrix(rv[:, None])
    bordered = sp.bmat([[m - sp.identity(size), rc], [rc.T, None]], format="csc")
    lu = spla.splu(bordered)
    ell = lu.solve(np.concatenate([np.zeros(size), [1.0]]), trans="T")[:size]
    # G: plant disturbance into the (x, v) rows; per vehicle, row a of Φ[:2, 2:].
    gx, gv = law.Phi[0, 2:], law.Phi[1, 2:]
    ell_x, ell_v = ell[:n], ell[n : 2 * n]
    coeff = np.linalg.solve(fvecs, fleet.plant[:, 2:].T)  # (modes, N): w_i = Σ_m v_m c_mi
    const = np.abs(fvals - 1.0) < 1e-12
    w_c = np.real(fvecs[:, const] @ coeff[const])  # (nz, N)
    gw = np.zeros((lay.blocks, n))
    gw[0] = gx @ w_c
    gw[1] = gv @ w_c
    sol = lu.solve(np.concatenate([-gw.ravel(), [0.0]]))
    p, drift = sol[:size], sol[size]
    if abs(drift) > 1e-9 * (1.0 + np.abs(w_c).max()):
        return None  # the constant disturbance is not cancelled: no stop point
    stop = float(ell @ (s_d - p)) + float(p[:n].mean())
    for j in np.flatnonzero(~const):
        g_m = ell_x * (gx @ fvecs[:, j]) + ell_v * (gv @ fvecs[:, j])
        stop += float(np.real(g_m @ coeff[j] / (1.0 - fvals[j])))
    return stop
