"""Continuous-time closed loop (docs/algorithm.md §3 (4)–(5), §4, §5): exact LTI propagation and
a scipy ``solve_ivp`` path to cross-check it.

State per vehicle, vehicle-major: q_i = (x, v, z, x̂, v̂, ẑ) — plant then observer — so the
fleet state is q ∈ R^{N·2(2+nz)}. The leader's x_0 enters affinely and is piecewise
constant, so each piece is propagated exactly by matrix exponentials of the system
augmented with x_0 as a constant state. Usually those are N small per-mode exponentials
(:mod:`rallypoint.model.modal`). The dense fallback is one exponential of the whole system.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from rallypoint.model.design import Design
from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.modal import LoopParts, modal_form, propagate_blocks, propagate_modal
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState
from rallypoint.model.topology import Topology

__all__ = ["ClosedLoop", "closed_loop", "propagate_exact", "propagate_ivp"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ClosedLoop:
    """q̇ = M q + m·x_0 for the whole fleet (dense; meant for N up to a few hundred).

    ``parts`` are the per-vehicle and graph factors M was built from; without them
    :func:`propagate_exact` can only take the dense path.
    """

    M: FloatArray
    m: FloatArray
    n: int
    n_obs: int
    parts: LoopParts | None = field(default=None, repr=False, compare=False)

    def initial(self, initial: InitialState) -> FloatArray:
        """Stack (plant, observer) per vehicle into q(0)."""
        return np.asarray(np.hstack([initial.plant, initial.observer]).ravel(), dtype=np.float64)

    def split(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(plant (N, 2+nz), observer (N, 2+nz)) from q."""
        blk = q.reshape(self.n, 2 * self.n_obs)
        return blk[:, : self.n_obs], blk[:, self.n_obs :]


def closed_loop(design: Design, topology: Topology) -> ClosedLoop:
    """Assemble M, m (docs/algorithm.md §3 (4)–(5), §4, §5) with K_cd = −C_d (the
    continuous-time law cancels exactly)."""
    fm = FleetMatrices.build(design, topology)
    n, no = topology.n, design.n_obs
    ex, ev = np.eye(no)[0], np.eye(no)[1]
    kz = np.zeros(no)
    kz[2:] = design.K_cd
    parts = LoopParts(
        a_o=design.A_o,
        b_u=design.B_u,
        k_o=design.K_o,
        c_o=design.C_o,
        f_self=-design.alpha_v * ev + kz,
        f_nbr=design.k_cx * ex + design.k_cv * ev,
        consensus=fm.consensus.toarray(),
        sense=fm.sense.toarray(),
        x0_gain=-design.k_cx * fm.b if fm.leader_follower else np.zeros(n),
    )
    mm, aff = _assemble(parts)
    return ClosedLoop(M=mm, m=aff, n=n, n_obs=no, parts=parts)


def _assemble(parts: LoopParts) -> tuple[FloatArray, FloatArray]:
    """(M, m) from the factors, vehicle-major."""
    n, no = parts.n, parts.n_obs
    eye = np.eye(n)
    # u = F_u ê (+ f_u x0): the control law on the observer states only.
    f_u = np.kron(eye, parts.f_self) + np.kron(parts.consensus, parts.f_nbr)
    # ε = (Hs ⊗ C_o)(ê − s); the leader's y_0 cancels between ŷ_r and y_r.
    g_eps = np.kron(parts.sense, parts.c_o)
    bu = np.kron(eye, parts.b_u.reshape(-1, 1))
    ko = np.kron(eye, parts.k_o.reshape(-1, 1))
    big_a = np.kron(eye, parts.a_o)
    m_ss = big_a
    m_se = bu @ f_u
    m_es = -ko @ g_eps
    m_ee = big_a + bu @ f_u + ko @ g_eps
    # Interleave per vehicle: q_i = (s_i, ê_i).
    perm = np.concatenate(
        [np.arange(n * no).reshape(n, no), n * no + np.arange(n * no).reshape(n, no)], axis=1
    ).ravel()
    full = np.block([[m_ss, m_se], [m_es, m_ee]])
    aff = np.concatenate([bu @ parts.x0_gain, bu @ parts.x0_gain])
    return full[np.ix_(perm, perm)], aff[perm]


def propagate_exact(
    loop: ClosedLoop,
    q0: FloatArray,
    times: FloatArray,
    profile: RallyProfile | None = None,
) -> FloatArray:
    """q(t) at the (increasing) ``times``, exact, piecewise over the rally point's steps
    (docs/algorithm.md §3–§5).

    The modal path (:func:`rallypoint.model.modal.modal_form`) is taken whenever it applies.
    It propagates N independent per-mode blocks, for leaderless loops too, where L and H
    share no eigenbasis. The dense path propagates the whole (dim+1)-system instead. It is
    used when ``loop.parts`` is ``None``, or when ``modal_form`` declines: a consensus pole
    resonates with an observer pole (leaderless only), or the parts do not reproduce M.
    Either way a uniform grid reuses the exponentials of one piece:
    q(t+h) = Φ_h q(t) + Γ_h x_0.
    """
    form = modal_form(loop.parts, loop.M, loop.m) if loop.parts is not None else None
    if form is not None:
        return propagate_modal(form, q0, times, profile)
    dim = q0.size
    aug = np.zeros((1, dim + 1, dim + 1))
    aug[0, :dim, :dim] = loop.M
    aug[0, :dim, dim] = loop.m
    state = np.append(q0, profile.value(0.0) if profile else 0.0)[None]
    return propagate_blocks(aug, state, times, profile, lambda z: z[0, :dim])


def propagate_ivp(
    loop: ClosedLoop,
    q0: FloatArray,
    times: FloatArray,
    profile: RallyProfile | None = None,
    *,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    method: str = "DOP853",
) -> FloatArray:
    """The same closed loop by scipy ``solve_ivp``, restarted at every rally-point step."""
    t_end = float(times[-1])
    cuts = [t for t, _ in profile.steps[1:]] if profile else []
    edges = [0.0, *[c for c in cuts if 0.0 < c < t_end], t_end]
    out = np.empty((len(times), q0.size))
    state = q0.copy()
    for a, b in itertools.pairwise(edges):
        x0 = profile.value(a) if profile else 0.0
        sel = (times >= a) & (times <= b)
        t_eval = np.union1d(times[sel], [b])
        sol = solve_ivp(
            lambda _t, q, x0=x0: loop.M @ q + loop.m * x0,
            (a, b),
            state,
            method=method,
            rtol=rtol,
            atol=atol,
            t_eval=t_eval,
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        out[sel] = sol.y.T[np.searchsorted(t_eval, times[sel])]
        state = sol.y[:, -1]
    return out
