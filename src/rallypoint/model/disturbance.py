"""Disturbance exosystems ż = S_d z, d = C_d z (docs/algorithm.md §2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DisturbanceShape"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DisturbanceShape:
    """The shape (S_d, C_d) every vehicle knows; amplitudes z_i(0) only the physics knows."""

    name: str
    S_d: FloatArray
    C_d: FloatArray

    @property
    def nz(self) -> int:
        """Exosystem dimension."""
        return int(self.C_d.shape[0])

    @staticmethod
    def constant() -> DisturbanceShape:
        """d_i = c_i."""
        return DisturbanceShape("constant", np.zeros((1, 1)), np.array([1.0]))

    @staticmethod
    def ramp() -> DisturbanceShape:
        """d_i = c_i + r_i t."""
        return DisturbanceShape("ramp", np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([1.0, 0.0]))

    @staticmethod
    def sinusoid(omega: float) -> DisturbanceShape:
        """d_i = a_i sin(ωt) + c_i cos(ωt); z_i(0) = (0, a_i) gives a_i sin(ωt)."""
        s = np.array([[0.0, omega], [-omega, 0.0]])
        return DisturbanceShape("sinusoid", s, np.array([1.0, 0.0]))

    @staticmethod
    def constant_sinusoid(omega: float) -> DisturbanceShape:
        """d_i = c_i + a_i sin(ωt) + …."""
        s = np.zeros((3, 3))
        s[1:, 1:] = [[0.0, omega], [-omega, 0.0]]
        return DisturbanceShape("constant_sinusoid", s, np.array([1.0, 1.0, 0.0]))

    @staticmethod
    def custom(S_d: NDArray[np.float64], C_d: NDArray[np.float64]) -> DisturbanceShape:
        """Any exosystem; (C_o, A_o) must still be observable (checked by the design)."""
        s = np.atleast_2d(np.asarray(S_d, dtype=np.float64))
        c = np.atleast_1d(np.asarray(C_d, dtype=np.float64))
        if s.shape != (c.shape[0], c.shape[0]):
            raise ValueError(f"S_d must be {c.shape[0]}x{c.shape[0]} to match C_d, got {s.shape}")
        return DisturbanceShape("custom", s, c)
