"""A recorded fleet trajectory: what the reference simulator and the runtime both produce."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FloatArray", "Trajectory"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Trajectory:
    """Sampled fleet history, one row per recorded sample instant.

    Shapes: ``t`` (K,), per-vehicle arrays (K, N), ``z``/``z_hat`` (K, N, nz).
    ``d`` is the true disturbance ``C_d z_i`` and ``d_hat`` its estimate ``C_d ẑ_i``
    (docs/algorithm.md §2). ``x0`` is the leader's rally point (leader-follower only).
    """

    t: FloatArray
    x: FloatArray
    v: FloatArray
    x_hat: FloatArray
    v_hat: FloatArray
    d: FloatArray
    d_hat: FloatArray
    u: FloatArray
    x0: FloatArray | None = None

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles N."""
        return int(self.x.shape[1])

    @property
    def spread(self) -> FloatArray:
        """Fleet spread ``max_i x_i - min_i x_i`` at every sample."""
        return np.asarray(self.x.max(axis=1) - self.x.min(axis=1), dtype=np.float64)

    @property
    def max_speed(self) -> FloatArray:
        """``max_i |v_i|`` at every sample."""
        return np.asarray(np.abs(self.v).max(axis=1), dtype=np.float64)
