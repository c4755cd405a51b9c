"""Where the fleet stops: Corollary 1 and Lemma 1 (docs/algorithm.md §3), continuous and sampled."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from rallypoint.model.design import Controller, Design, Gains
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = ["observer_free_agreement", "predicted_agreement", "predicted_agreement_sampled"]

FloatArray = NDArray[np.float64]


def _initial_error(initial: InitialState) -> FloatArray:
    """e(0) = (x, v, z) − (x̂, v̂, ẑ), stacked vehicle-major."""
    return np.asarray((initial.plant - initial.observer).ravel(), dtype=np.float64)


def _avg_weights(design: Gains, k_cd: FloatArray) -> FloatArray:
    """The row c with ū-forcing = c·ē: α_v·ē_v − K_cd·ē_z (= α_v ē_v + C_d ē_z for K_cd = −C_d)."""
    c = np.zeros(design.n_obs)
    c[1] = design.alpha_v
    c[2:] = -k_cd
    return c


def observer_free_agreement(initial: InitialState, alpha_v: float) -> float:
    """Corollary 1: x̄(0) + v̄(0)/α_v (perfect estimates)."""
    return float(initial.x.mean() + initial.v.mean() / alpha_v)


def predicted_agreement(design: Design, topology: Topology, initial: InitialState) -> float | None:
    """Lemma 1, continuous time: x̄(0) + v̄(0)/α_v + (1/α_v)·avg(c·(−A_e⁻¹ e(0))).

    A_e = I⊗A_o + H⊗K_o C_o is solved sparsely, so this scales to large fleets.
    None for the conventional baseline (it never stops) and for leader-follower
    (the fleet stops at the rally point, not at a value of the initial state).
    """
    if design.controller is not Controller.LEADERLESS:
        return None
    a_e = sp.kron(sp.identity(topology.n), design.A_o) + sp.kron(
        topology.reduced_laplacian, np.outer(design.K_o, design.C_o)
    )
    integral = -spla.spsolve(sp.csc_matrix(a_e), _initial_error(initial))
    c = _avg_weights(design, design.K_cd)
    forcing = float((integral.reshape(topology.n, -1) @ c).mean())
    return observer_free_agreement(initial, design.alpha_v) + forcing / design.alpha_v


def predicted_agreement_sampled(
    law: SampledLaw, topology: Topology, initial: InitialState
) -> float | None:
    """The discrete-time Lemma 1 for the sampled loop of docs/algorithm.md §6.

    With e[k+1] = M_e e[k], M_e = I⊗Φ + H⊗Γ_ε C_o (separation holds exactly after ZOH) the
    average mode obeys x̄[∞] = x̄[0] + (1/α_v − T_s/2)·v̄[0] + (T_s/α_v)·avg(c·Σ_k e[k]),
    Σ_k e[k] = (I − M_e)⁻¹ e[0]. Exact for constant disturbances; for others the
    within-period residual of the cancellation (O(T_s³) per step with ``interval_mean``)
    is neglected.
    """
    design = law.design
    if design.controller is not Controller.LEADERLESS:
        return None
    ts, alpha = law.sample_period, design.alpha_v
    n = topology.n
    m_e = sp.kron(sp.identity(n), law.Phi) + sp.kron(
        topology.reduced_laplacian, np.outer(law.Gamma_eps, design.C_o)
    )
    total = spla.spsolve(sp.csc_matrix(sp.identity(m_e.shape[0]) - m_e), _initial_error(initial))
    c = _avg_weights(design, law.K_cd)
    forcing = float((total.reshape(n, -1) @ c).mean())
    return float(
        initial.x.mean() + (1.0 / alpha - ts / 2.0) * initial.v.mean() + ts / alpha * forcing
    )
