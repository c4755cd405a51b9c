"""Sampled-data implementation: exact ZOH matrices and the per-vehicle step (docs/algorithm.md §6).

The reference simulator calls this on arrays of all N vehicles; a vehicle process runs the
same matrices in plain floats (:class:`rallypoint.model.vehicle_kernel.VehicleKernel`,
built from this law's Φ, Γ_u, Γ_ε, K_cd), so the two are one law.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.design import Gains
from rallypoint.model.vehicle_kernel import relative_sums

__all__ = ["Cancellation", "SampledLaw", "relative_terms", "zoh_blocks"]

FloatArray = NDArray[np.float64]


class Cancellation(StrEnum):
    """How the sampled controller cancels the estimated disturbance over one period.

    ``held`` is the paper's K_cd = −C_d applied to ẑ[k] and held (exact only for constant
    disturbances: a ramp then leaves a steady drift of r·T_s/(2α_v)). ``interval_mean``
    holds the mean of the predicted disturbance over the coming period,
    K_cd = −C_d·(1/T_s)∫₀^T_s e^{S_d s} ds, which cancels its effect on the velocity exactly
    at every sample; it equals ``held`` for constant disturbances and as T_s → 0.
    """

    HELD = "held"
    INTERVAL_MEAN = "interval_mean"


def zoh_blocks(a: FloatArray, t: float) -> tuple[FloatArray, FloatArray]:
    """(e^{A t}, ∫₀ᵗ e^{A s} ds) from one expm of [[A, I], [0, 0]]·t."""
    import scipy.linalg as sla  # here, so processes given precomputed matrices skip scipy

    n = a.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = a
    big[:n, n:] = np.eye(n)
    e = sla.expm(big * t)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class SampledLaw:
    """One vehicle's sampled controller + observer + the exact plant step, for period T_s.

    ``Phi`` = e^{A_o T_s}; ``Gamma_u`` = ∫e^{A_o s}ds·B_u; ``Gamma_eps`` = ∫e^{A_o s}ds·K_o
    (docs/algorithm.md §6 step 3). The augmented plant (x, v, z) has the same matrix A_o, so
    ``plant_step`` with the same Φ, Γ_u is exact for any T_s.
    """

    design: Gains
    sample_period: float
    cancellation: Cancellation
    Phi: FloatArray
    Gamma_u: FloatArray
    Gamma_eps: FloatArray
    K_cd: FloatArray

    @staticmethod
    def build(
        design: Gains,
        sample_period: float,
        cancellation: Cancellation | str = Cancellation.INTERVAL_MEAN,
    ) -> SampledLaw:
        """Exact ZOH discretisation of the design at T_s."""
        if not sample_period > 0:
            raise ValueError("sample_period must be > 0")
        canc = Cancellation(cancellation)
        phi, integral = zoh_blocks(design.A_o, sample_period)
        k_cd = design.K_cd.copy()
        if canc is Cancellation.INTERVAL_MEAN:
            _, zint = zoh_blocks(design.shape.S_d, sample_period)
            k_cd = -(design.shape.C_d @ zint) / sample_period
        return SampledLaw(
            design=design,
            sample_period=float(sample_period),
            cancellation=canc,
            Phi=phi,
            Gamma_u=integral @ design.B_u,
            Gamma_eps=integral @ design.K_o,
            K_cd=np.asarray(k_cd, dtype=np.float64),
        )

    def control(
        self,
        v_hat: FloatArray | float,
        z_hat: FloatArray,
        sx: FloatArray | float,
        sv: FloatArray | float,
    ) -> FloatArray:
        """u = −α_v v̂ + k_cx·sx + k_cv·sv + K_cd ẑ (docs/algorithm.md §3 (4), §4).

        ``sx``, ``sv`` are the relative sums of :func:`relative_terms` (leader terms included).
        ``z_hat`` has shape (..., nz).
        """
        d = self.design
        return np.asarray(
            -d.alpha_v * np.asarray(v_hat)
            + d.k_cx * np.asarray(sx)
            + d.k_cv * np.asarray(sv)
            + np.asarray(z_hat) @ self.K_cd,
            dtype=np.float64,
        )

    def observer_step(
        self, e_hat: FloatArray, u: FloatArray | float, eps: FloatArray | float
    ) -> FloatArray:
        """ê[k+1] = Φ ê[k] + Γ_u u[k] + Γ_ε ε[k] (docs/algorithm.md §6 step 3); ê: (..., 2+nz)."""
        u_a = np.asarray(u, dtype=np.float64)[..., None]
        e_a = np.asarray(eps, dtype=np.float64)[..., None]
        return np.asarray(
            e_hat @ self.Phi.T + u_a * self.Gamma_u + e_a * self.Gamma_eps, dtype=np.float64
        )

    def plant_step(self, state: FloatArray, u: FloatArray | float) -> FloatArray:
        """Exact (x, v, z)[k+1] with u held over the period (docs/algorithm.md §6, physics)."""
        u_a = np.asarray(u, dtype=np.float64)[..., None]
        return np.asarray(state @ self.Phi.T + u_a * self.Gamma_u, dtype=np.float64)


def relative_terms(
    design: Gains,
    x_hat: float,
    v_hat: float,
    neighbours: list[tuple[float, float, float]],
    b: float,
    x0: float = 0.0,
) -> tuple[float, float, float]:
    """One vehicle's relative sums ``(sx, sv, ŷ_r)`` from its neighbours' (a_ij, x̂_j, v̂_j),
    for a design: :func:`rallypoint.model.vehicle_kernel.relative_sums` (the equations,
    docs/algorithm.md §3–§5, and the scalar arithmetic the vehicles run)."""
    return relative_sums(
        design.controller.value, design.g1, design.g2, x_hat, v_hat, neighbours, b, x0
    )
