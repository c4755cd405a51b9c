"""Gain design and certification (docs/algorithm.md §3–§5: Design procedures 1 and 2).

One design serves every vehicle: it needs only λ2 (or μ1) of the graph; every mode is
then checked explicitly, and a design that fails the check is an error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.errors import RallypointError

if TYPE_CHECKING:  # keeps scipy.sparse out of vehicle processes, which only need Gains
    from rallypoint.model.topology import Spectra, Topology

__all__ = [
    "INTERVAL_PROBES",
    "STABILITY_EPS",
    "Certification",
    "Controller",
    "Design",
    "DesignError",
    "Gains",
    "Weights",
    "certify_modes",
    "design",
    "leader_follower_closed_form",
    "observer_matrices",
]

FloatArray = NDArray[np.float64]

#: A mode counts as stable when its closed-loop eigenvalues have real part below this.
STABILITY_EPS = -1e-9
#: Interior probe points when only the extremes of a large spectrum are known.
INTERVAL_PROBES = 64


class Controller(StrEnum):
    """Which algorithm the fleet runs."""

    LEADERLESS = "leaderless"
    LEADER_FOLLOWER = "leader_follower"
    CONVENTIONAL = "conventional"


class DesignError(ValueError, RallypointError):
    """A design that cannot be built or fails certification."""


@dataclass(frozen=True)
class Weights:
    """LQR weights and damping (docs/algorithm.md §3 steps 2–3)."""

    alpha_v: float = 1.0
    Q_c: FloatArray = field(default_factory=lambda: np.eye(2))
    r_c: float = 1.0
    Q_o: FloatArray | None = None  # identity of size 2 + nz when None
    r_o: float = 1.0


@dataclass(frozen=True)
class Certification:
    """Per-mode stability evidence (docs/algorithm.md §3, "Checking all λ_i, μ_i")."""

    controller_max_real: float
    observer_max_real: float
    controller_factor_range: tuple[float, float]
    observer_factor_range: tuple[float, float]
    modes_checked: int
    exhaustive: bool
    closed_form_check: float | None  # |K_c(closed form) − K_c(CARE)|, leader-follower only


@dataclass(frozen=True)
class Gains:
    """What every vehicle runs: the shape it knows and the six-odd numbers of the design.

    The law (docs/algorithm.md §3 (4), §4): u = −α_v v̂ + k_cx·Σa(x̂_i−x̂_j) + k_cv·Σa(v̂_i−v̂_j)
    + K_cd ẑ (with the leader terms for leader-follower). Observer (5): gains K_o on the
    innovation ε = ŷ_r − y_r.
    """

    controller: Controller
    shape: DisturbanceShape
    g1: float
    g2: float
    alpha_v: float
    k_cx: float
    k_cv: float
    K_cd: FloatArray
    K_o: FloatArray

    @property
    def nz(self) -> int:
        """Disturbance exosystem dimension."""
        return self.shape.nz

    @property
    def n_obs(self) -> int:
        """Observer state size per vehicle: (x̂, v̂, ẑ)."""
        return 2 + self.shape.nz

    @property
    def A_o(self) -> FloatArray:
        """Augmented vehicle + exosystem matrix (docs/algorithm.md §3)."""
        return observer_matrices(self.shape, self.g1, self.g2)[0]

    @property
    def B_u(self) -> FloatArray:
        """Input column of the augmented model: u enters v̇."""
        b = np.zeros(self.n_obs)
        b[1] = 1.0
        return b

    @property
    def C_o(self) -> FloatArray:
        """Output row [g1, g2, 0…0]."""
        return observer_matrices(self.shape, self.g1, self.g2)[1]

    @property
    def K_c(self) -> FloatArray:
        """[k_cx, k_cv]."""
        return np.array([self.k_cx, self.k_cv])

    @property
    def uses_absolute(self) -> bool:
        """Whether b enters the sensor and innovation (not for the conventional baseline)."""
        return self.controller is not Controller.CONVENTIONAL


@dataclass(frozen=True)
class Design(Gains):
    """Gains plus the evidence they work on this graph: spectra and per-mode certification."""

    spectra: Spectra
    certification: Certification

    @property
    def gains(self) -> Gains:
        """Only what a vehicle needs (no graph-wide facts)."""
        return Gains(
            self.controller,
            self.shape,
            self.g1,
            self.g2,
            self.alpha_v,
            self.k_cx,
            self.k_cv,
            self.K_cd,
            self.K_o,
        )


def observer_matrices(
    shape: DisturbanceShape, g1: float, g2: float
) -> tuple[FloatArray, FloatArray]:
    """(A_o, C_o) of docs/algorithm.md §3."""
    nz = shape.nz
    a = np.zeros((2 + nz, 2 + nz))
    a[0, 1] = 1.0
    a[1, 2:] = shape.C_d
    a[2:, 2:] = shape.S_d
    c = np.zeros(2 + nz)
    c[0], c[1] = g1, g2
    return a, c


def _lqr_gain(a: FloatArray, b: FloatArray, q: FloatArray, r: float) -> FloatArray:
    """K = −B'P/r for the CARE A'P + PA − PBB'P/r + Q = 0."""
    import scipy.linalg as sla

    p = sla.solve_continuous_are(a, b.reshape(-1, 1), q, np.array([[r]]))
    return np.asarray(-(b.reshape(1, -1) @ p).ravel() / r, dtype=np.float64)


def leader_follower_closed_form(mu1: float, q11: float, q22: float, r_c: float) -> FloatArray:
    """Theorem 3's closed-form K_c for diagonal Q_c (docs/algorithm.md §4)."""
    k_cx = -math.sqrt(q11 / r_c)
    k_cv = -math.sqrt(q22 / r_c + 2.0 * math.sqrt(q11) / (mu1 * math.sqrt(r_c)))
    return np.array([k_cx, k_cv])


def _check_weights(w: Weights, n_obs: int, controller: Controller) -> FloatArray:
    q_o = np.eye(n_obs) if w.Q_o is None else np.asarray(w.Q_o, dtype=np.float64)
    if q_o.shape != (n_obs, n_obs):
        raise DesignError(f"Q_o must be {n_obs}x{n_obs}, got {q_o.shape}")
    for name, q in (("Q_c", np.asarray(w.Q_c, dtype=np.float64)), ("Q_o", q_o)):
        if not np.allclose(q, q.T, atol=1e-12 * max(1.0, float(np.abs(q).max()))):
            raise DesignError(f"{name} must be symmetric")
        if float(np.linalg.eigvalsh(q).min()) <= 0:
            raise DesignError(f"{name} must be positive definite")
    if w.r_c <= 0 or w.r_o <= 0:
        raise DesignError("r_c and r_o must be > 0")
    if controller is Controller.LEADERLESS and not w.alpha_v > 0:
        raise DesignError("alpha_v must be > 0: it is what makes the consensus stationary")
    return q_o


def _mode_values(full: FloatArray, lo: float, hi: float, exhaustive: bool) -> FloatArray:
    if exhaustive:
        return full
    return np.unique(np.concatenate([[lo, hi], np.geomspace(lo, hi, INTERVAL_PROBES)]))


def design(
    topology: Topology,
    shape: DisturbanceShape,
    *,
    controller: Controller | str = Controller.LEADERLESS,
    g1: float = 1.0,
    g2: float = 0.0,
    weights: Weights | None = None,
) -> Design:
    """Design and certify the gains (docs/algorithm.md §3 Design procedure 1, §4, §5).

    Raises TopologyError for a graph that cannot work (leaderless and conventional: a
    disconnected graph; leaderless and leader-follower: a component without a vehicle with
    b_i = 1) and DesignError for weights or a design that fail.
    """
    ctrl = Controller(controller)
    w = weights or Weights()
    if g1 == 0:
        raise DesignError("g1 must be non-zero: position must reach the output")
    a_o, c_o = observer_matrices(shape, g1, g2)
    n_obs = a_o.shape[0]
    q_o = _check_weights(w, n_obs, ctrl)
    obs = np.vstack([c_o @ np.linalg.matrix_power(a_o, k) for k in range(n_obs)])
    if np.linalg.matrix_rank(obs) < n_obs:
        raise DesignError("(C_o, A_o) is not observable for this disturbance shape and g1, g2")

    # Leader-follower needs only H = L + B ≻ 0 (docs/algorithm.md §1): each component of the
    # graph reaches the rally point through its own vehicles that hear the leader. The
    # other two agree on a point of their own, which needs one component.
    if ctrl is Controller.LEADER_FOLLOWER:
        topology.check_absolute(what="vehicle that hears the leader (b_i = 1)")
    else:
        topology.check_connected()
        if ctrl is not Controller.CONVENTIONAL:
            topology.check_absolute()
    spec = topology.spectra(need_h=ctrl is not Controller.CONVENTIONAL)
    q_c = np.asarray(w.Q_c, dtype=np.float64)

    alpha = w.alpha_v if ctrl is Controller.LEADERLESS else 0.0
    a_c = np.array([[0.0, 1.0], [0.0, -alpha]])
    # The nominal mode the LQR is designed for: λ2 (leaderless, conventional) or μ1 (LF).
    ctrl_nominal = spec.mu1 if ctrl is Controller.LEADER_FOLLOWER else spec.lambda2
    obs_nominal = spec.lambda2 if ctrl is Controller.CONVENTIONAL else spec.mu1
    k_c = _lqr_gain(a_c, np.array([0.0, ctrl_nominal]), q_c, w.r_c)
    closed_form_err: float | None = None
    if ctrl is Controller.LEADER_FOLLOWER and abs(q_c[0, 1]) == 0.0:
        cf = leader_follower_closed_form(spec.mu1, q_c[0, 0], q_c[1, 1], w.r_c)
        closed_form_err = float(np.abs(cf - k_c).max())
        if closed_form_err > 1e-6 * max(1.0, float(np.abs(cf).max())):
            raise DesignError(
                f"closed-form K_c {cf} disagrees with the CARE {k_c} (|Δ| = {closed_form_err:.2e})"
            )
        k_c = cf
    # Dual LQR: A_o P + P A_o' − s² P C_o'C_o P / r_o + Q_o = 0, K_o = −s P C_o' / r_o.
    k_o = _lqr_gain(a_o.T, obs_nominal * c_o, q_o, w.r_o)

    cert = _certify(ctrl, spec, alpha, k_c, a_o, c_o, k_o, closed_form_err)
    return Design(
        controller=ctrl,
        shape=shape,
        g1=float(g1),
        g2=float(g2),
        alpha_v=float(alpha),
        k_cx=float(k_c[0]),
        k_cv=float(k_c[1]),
        K_cd=-shape.C_d.copy(),
        K_o=k_o,
        spectra=spec,
        certification=cert,
    )


def _certify(
    ctrl: Controller,
    spec: Spectra,
    alpha: float,
    k_c: FloatArray,
    a_o: FloatArray,
    c_o: FloatArray,
    k_o: FloatArray,
    closed_form_err: float | None,
) -> Certification:
    """Max real part of every per-mode closed loop; a failure raises DesignError."""
    cert = certify_modes(ctrl, spec, alpha, k_c, a_o, c_o, k_o, closed_form_err)
    if cert.controller_max_real >= STABILITY_EPS:
        raise DesignError(
            f"certification failed: a consensus mode has max Re = {cert.controller_max_real:.3g}"
            " >= 0 (increase r_c or alpha_v, or change Q_c)"
        )
    if cert.observer_max_real >= STABILITY_EPS:
        raise DesignError(
            f"certification failed: an observer mode has max Re = {cert.observer_max_real:.3g}"
            " >= 0 (change Q_o or r_o)"
        )
    return cert


def certify_modes(
    ctrl: Controller,
    spec: Spectra,
    alpha: float,
    k_c: FloatArray,
    a_o: FloatArray,
    c_o: FloatArray,
    k_o: FloatArray,
    closed_form_err: float | None = None,
) -> Certification:
    """Max real part of every per-mode closed loop (docs/algorithm.md §3 "Checking every
    λ_i and μ_i"), without judging it: a mode is stable when its value is below
    STABILITY_EPS. The design's own check, and the N−1 check of given gains on a reduced
    graph (``rallypoint.model.vehicle_loss``), both call this.

    Needs a graph the controller can run on (λ2 > 0, resp. μ1 > 0).
    """
    exhaustive = spec.full
    if ctrl is Controller.LEADER_FOLLOWER:
        c_modes = _mode_values(spec.mu, spec.mu1, spec.muN, exhaustive)
        c_lo = spec.mu1
    else:
        lam_pos = spec.lam[1:]
        c_modes = _mode_values(lam_pos, spec.lambda2, spec.lambdaN, exhaustive)
        c_lo = spec.lambda2
    if ctrl is Controller.CONVENTIONAL:
        o_modes, o_lo = c_modes, spec.lambda2
    else:
        o_modes = _mode_values(spec.mu, spec.mu1, spec.muN, exhaustive)
        o_lo = spec.mu1

    c_max = -math.inf
    for s in c_modes:
        m = np.array([[0.0, 1.0], [s * k_c[0], -alpha + s * k_c[1]]])
        c_max = max(c_max, float(np.linalg.eigvals(m).real.max()))
    o_max = -math.inf
    ko_co = np.outer(k_o, c_o)
    for s in o_modes:
        o_max = max(o_max, float(np.linalg.eigvals(a_o + s * ko_co).real.max()))
    c_hi = float(c_modes.max())
    o_hi = float(o_modes.max())
    cert = Certification(
        controller_max_real=c_max,
        observer_max_real=o_max,
        controller_factor_range=(1.0, c_hi / c_lo),
        observer_factor_range=(1.0, o_hi / o_lo),
        modes_checked=len(c_modes) + len(o_modes),
        exhaustive=exhaustive,
        closed_form_check=closed_form_err,
    )
    return cert
