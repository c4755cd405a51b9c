"""PID consensus on the relative reading: integral action rejects constant disturbances.

Vehicle i reads ζ_i = Σ_j a_ij (y_i − y_j) + b_i y_i each period (with a leader,
b_i (y_i − g1 x_0)) and runs the PD law of pd_consensus.py plus an integrator:

    I_i[k+1] = I_i[k] + T_s·ζ_i[k]
    u_i[k]   = −kp·ζ_i[k] − kd·r_i[k] − ki·I_i[k+1]

r_i is the reading's rate (a backward difference over the stamps of two readings: velocity
damping without knowing the velocity). Like the PD law it ignores its neighbours' shares;
it publishes (ζ_i, I_i) for whoever listens.

The integrator stops only where every ζ_i = 0: H (x − x_0·1) = 0 with H = L + B, so when
H ≻ 0 (every part of the graph has a vehicle that measures its absolute output or hears the
leader) the whole fleet stops at x_0 (0 leaderless), at rest, whatever the constant
disturbances: ki·I_i has learned d_i, and u_i = −d_i cancels it. Unlike the paper's law it
stops where the absolute sensors read zero, not where the fleet happens to gather, and it
rejects constants only (a ramp or a sinusoid leaves it moving).

With g2 = 0, mode μ of H gives s³ + kd·μ·s² + kp·μ·s + ki·μ: stable exactly when
ki < kp·kd·μ for every μ (Routh), i.e. ki < kp·kd·μ_1. ``design`` prints that bound and the
sampled loop's spectral radius at T_s; ``predict`` the stop point.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Mapping

    from rallypoint.model.law import FleetFacts, Inputs, Share, Vehicle

#: (stamp of the last reading, −1 before the first; that reading; its rate; the integral)
State = tuple[int, float, float, float]


def _gains(params: Mapping[str, Any], names: tuple[str, ...]) -> tuple[float, ...]:
    """The ``[law]`` table's numbers, in the order of ``names``: each required, finite, > 0."""
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} (expected {', '.join(names)})")
    out = []
    for name in names:
        if name not in params:
            raise ValueError(f"{name}: missing (expected a number > 0)")
        value = params[name]
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not number or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name}: expected a number > 0, got {value!r}")
        out.append(float(value))
    return tuple(out)


class IntegralConsensus:
    """``u = −kp·ζ − kd·dζ/dt − ki·∫ζ`` on the vehicle's own reading (module docstring)."""

    shares = ("zeta", "integral")

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.kp, self.kd, self.ki = _gains(params, ("kp", "kd", "ki"))

    def initial(self, vehicle: Vehicle) -> tuple[Share, State]:
        return (0.0, 0.0), (-1, 0.0, 0.0, 0.0)

    def step(self, vehicle: Vehicle, state: State, inputs: Inputs) -> tuple[float, Share, State]:
        last, zeta, rate, integral = state
        if inputs.reading is None:  # no reading yet: do nothing
            return 0.0, (zeta, integral), state
        stamp = inputs.k - inputs.reading_age
        if stamp > last:  # a new reading (the same one again keeps its rate)
            if last >= 0:
                rate = (inputs.reading - zeta) / ((stamp - last) * vehicle.sample_period)
            last, zeta = stamp, float(inputs.reading)
        integral += vehicle.sample_period * zeta
        u = -self.kp * zeta - self.kd * rate - self.ki * integral
        return u, (zeta, integral), (last, zeta, rate, integral)

    # ------------------------------------------------------------- for `rallypoint design`

    def _modes(self, fleet: FleetFacts) -> tuple[float, float]:
        """(μ_1 of H = L + B, the sampled loop's spectral radius over every mode of H)."""
        H = np.zeros((fleet.n, fleet.n))
        for i, j, a in fleet.edges:
            H[i - 1, j - 1] -= a
            H[j - 1, i - 1] -= a
            H[i - 1, i - 1] += a
            H[j - 1, j - 1] += a
        for i in fleet.absolute:
            H[i - 1, i - 1] += 1.0
        T, kp, kd, ki = fleet.sample_period, self.kp, self.kd, self.ki
        rho = 0.0
        mus = np.linalg.eigvalsh(H)
        for mu in mus:
            # one mode, state (x, v, ζ[k−1], I[k]) -> step k + 1, exact ZOH of the plant
            zeta = np.array([mu * fleet.g1, mu * fleet.g2, 0.0, 0.0])
            integral = np.array([0.0, 0.0, 0.0, 1.0]) + T * zeta
            u = -kp * zeta - kd * (zeta - np.array([0.0, 0.0, 1.0, 0.0])) / T - ki * integral
            M = np.array([[1.0, T, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], zeta, integral])
            M[0] += T * T / 2 * u
            M[1] += T * u
            rho = max(rho, float(np.abs(np.linalg.eigvals(M)).max()))
        return float(mus[0]), rho

    def design(self, fleet: FleetFacts) -> Mapping[str, Any]:
        mu1, rho = self._modes(fleet)
        return {
            "mu_1 (smallest eigenvalue of H)": mu1,
            "ki limit, continuous (kp*kd*mu_1)": self.kp * self.kd * mu1,
            "sampled spectral radius (< 1: stable)": rho,
            "slowest time constant [s]": (
                -fleet.sample_period / math.log(rho) if 0.0 < rho < 1.0 else None
            ),
        }

    def predict(self, fleet: FleetFacts) -> float | None:
        """x_0 (0 leaderless) for constant disturbances and a stable loop, else None."""
        mu1, rho = self._modes(fleet)
        constant = all(x == 0.0 for row in fleet.S_d for x in row)
        if not constant or mu1 <= 1e-9 or rho >= 1.0:
            return None
        return fleet.rally_point if fleet.rally_point is not None else 0.0
