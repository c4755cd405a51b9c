"""Exact per-mode propagation of the continuous closed loop (docs/algorithm.md §3–§5).

The fleet loop q̇ = M q + m·x_0 of :mod:`rallypoint.model.continuous` is assembled from
per-vehicle matrices and two symmetric graph matrices: C (``consensus``, in the control law
(4)) and S (``sense``, in the innovation of the observer (5)). In the coordinates
s = plant state, e = s − ê (estimation error) it is block upper triangular (the separation
principle, §3):

    ṡ = (I ⊗ A_o + B_u F) s − B_u F e + (x0_gain ⊗ B_u)·x_0,   F = I ⊗ f_self' + C ⊗ f_nbr'
    ė = (I ⊗ A_o + S ⊗ K_o C_o) e

With C = U Λ U' and S = V Μ V' (Μ: the μ_j), σ = (U' ⊗ I) s and η = (V' ⊗ I) e give N
consensus modes σ_i and N observer modes η_j:

    σ̇_i = P_i σ_i − Σ_j W_ij G_i η_j + β_i x_0,   η̇_j = Q_j η_j,   W = U'V
    P_i = A_o + G_i,  G_i = B_u (f_self + λ_i f_nbr)',  Q_j = A_o + μ_j K_o C_o,
    β_i = (U' x0_gain)_i B_u

When C = S (leader-follower §4 uses H for both, the baseline §5 uses L for both), W = I and
the loop falls apart into N blocks (σ_i, η_i, x_0), each propagated exactly by one small
matrix exponential. When C ≠ S (leaderless §3: L in the law, H in the observer), L and H do
not commute and W is dense. Then σ̃ = σ − Y η removes every coupling with i ≠ j, where
Y_ij = W_ij Ŷ_ij and P_i Ŷ_ij − Ŷ_ij Q_j = G_i (a Sylvester equation, independent of time),
leaving the same N blocks (σ̃_i, η_i, x_0). Both ways the result is exact. It costs N
small exponentials and N² tiny Sylvester solves instead of one exponential of the whole
N·2(2+nz)+1 system.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from rallypoint.model.profile import RallyProfile

__all__ = [
    "DECOUPLING_LIMIT",
    "PROBE_RTOL",
    "LoopParts",
    "ModalForm",
    "modal_form",
    "propagate_blocks",
    "propagate_modal",
]

FloatArray = NDArray[np.float64]

#: Largest ‖Y‖∞ accepted. σ = σ̃ + Y η loses about log10‖Y‖ digits to cancellation, and
#: ‖Y‖ grows like 1/(distance between a consensus pole and an observer pole).
DECOUPLING_LIMIT = 1e6

#: How far (relative) the modal generator may be from M on the random probe.
PROBE_RTOL = 1e-9

#: The plant rows the input reaches (x, v). The exosystem rows z do not depend on them
#: (A_o of §3), which keeps Ŷ zero in the z rows.
_CONTROLLED = 2


@dataclass(frozen=True)
class LoopParts:
    """The factors the closed loop is assembled from (docs/algorithm.md §3 (4)–(5), §4, §5).

    Vehicle i applies u_i = f_self·ê_i + f_nbr·Σ_j C_ij ê_j + x0_gain_i·x_0, with
    C = ``consensus``. Its observer's innovation is ε = (S ⊗ C_o)(ê − s), with S = ``sense``.
    """

    a_o: FloatArray
    b_u: FloatArray
    k_o: FloatArray
    c_o: FloatArray
    f_self: FloatArray
    f_nbr: FloatArray
    consensus: FloatArray
    sense: FloatArray
    x0_gain: FloatArray

    @property
    def n(self) -> int:
        """Vehicles."""
        return int(self.consensus.shape[0])

    @property
    def n_obs(self) -> int:
        """Plant (= observer) state size per vehicle, 2 + nz."""
        return int(self.a_o.shape[0])


@dataclass(frozen=True)
class ModalForm:
    """Independent blocks z_i = (σ̃_i, η_i, x_0), ż_i = ``blocks[i]`` z_i (see module doc).

    ``y`` maps η (flattened) to the x, v rows of σ − σ̃. It is ``None`` when W = I.
    """

    u: FloatArray
    v: FloatArray
    blocks: FloatArray
    y: FloatArray | None
    n_obs: int

    def to_modal(self, q: FloatArray, x0: float) -> FloatArray:
        """(N, 2·n_obs + 1) block states from the fleet state q (vehicle-major (s_i, ê_i))."""
        no = self.n_obs
        blk = q.reshape(-1, 2 * no)
        s = blk[:, :no]
        sigma = self.u.T @ s
        eta = self.v.T @ (s - blk[:, no:])
        if self.y is not None:
            sigma[:, :_CONTROLLED] -= _matvec(self.y, eta.ravel()).reshape(-1, _CONTROLLED)
        return np.hstack([sigma, eta, np.full((sigma.shape[0], 1), x0)])

    def from_modal(self, z: FloatArray) -> FloatArray:
        """The fleet state q from block states (their x_0 column is not needed)."""
        no = self.n_obs
        sigma = z[:, :no].copy()
        eta = z[:, no : 2 * no]
        if self.y is not None:
            sigma[:, :_CONTROLLED] += _matvec(self.y, eta.ravel()).reshape(-1, _CONTROLLED)
        s = self.u @ sigma
        return np.asarray(np.hstack([s, s - self.v @ eta]).ravel(), dtype=np.float64)


def modal_form(parts: LoopParts, M: FloatArray, m: FloatArray) -> ModalForm | None:
    """The per-mode form of q̇ = M q + m·x_0 (docs/algorithm.md §3, §4, §5), or ``None`` when
    the fast path does not apply, i.e. when one of these holds:

    * the input reaches the exosystem rows, or those rows depend on x, v (not the A_o, B_u
      of §3; the decoupling relies on it);
    * C ≠ S and some consensus pole (of P_i) sits on or very near an observer pole (of
      Q_j, j ≠ i): the Sylvester equation is then singular or ‖Y‖ > ``DECOUPLING_LIMIT``;
    * the blocks do not reproduce M, m on a random probe (``parts`` do not belong to M).

    The caller then propagates M itself.
    """
    n, no = parts.n, parts.n_obs
    b_c = parts.b_u[:_CONTROLLED]
    if parts.b_u[_CONTROLLED:].any() or parts.a_o[_CONTROLLED:, :_CONTROLLED].any():
        return None
    lam, u = np.linalg.eigh(parts.consensus)
    shared = np.array_equal(parts.consensus, parts.sense)
    mu, v = (lam, u) if shared else np.linalg.eigh(parts.sense)
    w = np.eye(n) if shared else u.T @ v
    gains = parts.f_self[None, :] + lam[:, None] * parts.f_nbr[None, :]
    g = parts.b_u[None, :, None] * gains[:, None, :]
    p = parts.a_o[None] + g
    q = parts.a_o[None] + mu[:, None, None] * np.outer(parts.k_o, parts.c_o)[None]
    blocks = np.zeros((n, 2 * no + 1, 2 * no + 1))
    blocks[:, :no, :no] = p
    blocks[:, :no, no : 2 * no] = -np.diagonal(w)[:, None, None] * g
    blocks[:, no : 2 * no, no : 2 * no] = q
    blocks[:, :no, -1] = (u.T @ parts.x0_gain)[:, None] * parts.b_u[None, :]
    y = None
    if not shared:
        y = _decoupling(p[:, :_CONTROLLED, :_CONTROLLED], q, b_c, gains, w)
        amplification = float(np.abs(y).sum(axis=1).max()) if y.size else 0.0
        if not amplification <= DECOUPLING_LIMIT:  # also catches NaN from a singular pair
            return None
    form = ModalForm(u=u, v=v, blocks=blocks, y=y, n_obs=no)
    return form if _reproduces(form, M, m) else None


def _decoupling(
    p_c: FloatArray, q: FloatArray, b_c: FloatArray, gains: FloatArray, w: FloatArray
) -> FloatArray:
    """Y with σ̃ = σ − Y η free of every i ≠ j coupling, as a (2N, N·n_obs) matrix.

    Ŷ_ij solves P_i Ŷ − Ŷ Q_j = G_i = B_u g_i'. Its exosystem rows vanish, and its x, v
    rows solve the 2-row equation P_c,i Ŷ − Ŷ Q_j = b_c g_i'. A complex Schur form
    Q_j = Z_j T_j Z_j* turns that into one 2×2 solve per column (Bartels–Stewart), done for
    all N² pairs at once. Schur vectors are unitary, so nothing here loses accuracy except
    near a genuinely resonant pair.
    """
    n, no = q.shape[0], q.shape[1]
    tz = [sla.schur(qj, output="complex") for qj in q]
    t = np.stack([a for a, _ in tz])
    z = np.stack([b for _, b in tz])
    # Pairs are laid out [row c, column k, j, i]: each step below then works on contiguous
    # (j, i) planes, and the Schur factors of Q_j broadcast along i. Column k of
    # X_ij = Ŷ_ij Z_j obeys (P_c,i − t_kk I) x_k = F[:, k] + Σ_{l<k} t_lk x_l with
    # F = b_c (g_i' Z_j); ``acc`` gathers those right-hand sides as the columns come in.
    gz = np.matmul(gains[None], z).transpose(2, 0, 1)
    acc = b_c[:, None, None, None] * gz[None]
    r = np.diagonal(t, axis1=1, axis2=2).T[:, :, None]
    d11 = p_c[None, None, :, 0, 0] - r
    d22 = p_c[None, None, :, 1, 1] - r
    a12, a21 = p_c[:, 0, 1], p_c[:, 1, 0]
    off = ~np.eye(n, dtype=bool)
    # The diagonal pairs stay coupled inside their blocks; a resonance there is harmless.
    det = np.where(off.T[None], d11 * d22 - a12 * a21, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
    x = np.empty((_CONTROLLED, no, n, n), dtype=np.complex128)
    t_next = t.transpose(1, 2, 0)[:, :, :, None]  # [k, l, j, 1]
    with np.errstate(invalid="ignore"):
        for k in range(no):
            f0, f1 = acc[0, k], acc[1, k]
            x[0, k] = (d22[k] * f0 - a12 * f1) * inv[k]
            x[1, k] = (d11[k] * f1 - a21 * f0) * inv[k]
            acc[:, k + 1 :] += x[:, k, None] * t_next[k, k + 1 :][None]
    # Ŷ = Re(X Z*) as one real product per j: [Re X, Im X] · [Re Z, Im Z]'.
    xr = np.concatenate([x.real, x.imag], axis=1).transpose(2, 3, 0, 1)
    xr = xr.reshape(n, n * _CONTROLLED, 2 * no)
    zr = np.concatenate([z.real, z.imag], axis=2)
    y_hat = np.matmul(xr, zr.transpose(0, 2, 1)).reshape(n, n, _CONTROLLED, no)
    y = y_hat.transpose(1, 2, 0, 3) * (w * off)[:, None, :, None]
    return np.asarray(y.reshape(n * _CONTROLLED, n * no), dtype=np.float64)


def _matvec(a: FloatArray, x: FloatArray) -> FloatArray:
    # einsum, not BLAS: OpenBLAS threads products this size, and on a busy machine its
    # spinning worker then competes with this thread for the cores (see topology.py).
    return np.asarray(np.einsum("ij,j->i", a, x), dtype=np.float64)


def _reproduces(form: ModalForm, M: FloatArray, m: FloatArray) -> bool:
    """Whether the blocks give M r + m·x_0 for a random r (M is linear, so one probe
    catches any mismatch but a vanishingly unlucky one)."""
    rng = np.random.default_rng(0)
    r = rng.standard_normal((M.shape[0],))
    x0 = 1.0 + float(rng.random())
    z = form.to_modal(r, x0)
    got = form.from_modal(np.einsum("nab,nb->na", form.blocks, z))
    want = _matvec(M, r) + m * x0
    return bool(np.abs(got - want).max() <= PROBE_RTOL * max(float(np.abs(want).max()), 1.0))


def propagate_modal(
    form: ModalForm, q0: FloatArray, times: FloatArray, profile: RallyProfile | None = None
) -> FloatArray:
    """q(t) at the (increasing) ``times`` through the independent blocks (docs/algorithm.md
    §3–§5), exact, piecewise over the rally point's steps (§4)."""
    x0 = profile.value(0.0) if profile else 0.0
    return propagate_blocks(form.blocks, form.to_modal(q0, x0), times, profile, form.from_modal)


def propagate_blocks(
    blocks: FloatArray,
    z0: FloatArray,
    times: FloatArray,
    profile: RallyProfile | None,
    read: Callable[[FloatArray], FloatArray],
) -> FloatArray:
    """Exact propagation of independent blocks ż_b = A_b z_b whose last state is x_0.

    ``blocks`` (B, d, d), ``z0`` (B, d); ``read`` maps the block states to one output row.
    x_0 is constant between the profile's steps (docs/algorithm.md §4) and is reset at each,
    so every piece is one exponential per block. A uniform grid reuses them:
    z(t+h) = e^{A h} z(t).
    """
    cache: dict[float, FloatArray] = {}

    def advance(z: FloatArray, h: float) -> FloatArray:
        key = round(h, 12)
        if key not in cache:
            cache[key] = sla.expm(blocks * h)
        return np.asarray(np.matmul(cache[key], z[:, :, None])[:, :, 0], dtype=np.float64)

    breaks = [(t, profile.value(t)) for t, _ in profile.steps[1:]] if profile else []
    z = z0.copy()
    t_now = 0.0
    rows: list[FloatArray] = []
    for t in (float(t) for t in times):
        while breaks and breaks[0][0] <= t:
            tb, x0 = breaks.pop(0)
            if tb > t_now:
                z = advance(z, tb - t_now)
                t_now = tb
            z[:, -1] = x0
        if t > t_now:
            z = advance(z, t - t_now)
            t_now = t
        rows.append(read(z))
    if not rows:
        return np.empty((0, read(z0).size))
    return np.array(rows, dtype=np.float64)
