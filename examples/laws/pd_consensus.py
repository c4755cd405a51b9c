"""PD consensus on the relative reading: no observer, no disturbance rejection.

Vehicle i reads ζ_i = Σ_j a_ij (y_i − y_j) + b_i y_i each period (y = g1 x + g2 v) and
pushes against it and against its rate:

    u_i[k] = −kp·ζ_i[k] − kd·r_i[k],   r_i[k] = (ζ_i[k] − ζ_i[k']) / ((k − k')·T_s)

where k' is the stamp of the reading before (r = 0 at the first reading; a reading that has
not changed stamp keeps the last rate). The reading already holds everything relative, so
the law ignores its neighbours' shares; it publishes (ζ_i, r_i) for whoever listens.

With g2 = 0 the fleet is ẍ = −kp·H x − kd·H ẋ + d (H = L + B): every mode μ of H gives
s² + kd·μ·s + kp·μ, stable for any kp, kd > 0 (the sampled loop for T_s small enough).
It comes to rest, but where kp·H x = d: x = H⁻¹d / kp, one point per vehicle. An unknown
disturbance is balanced by a spring, not rejected; that is what the paper's observer adds.

Copy this file anywhere: it needs nothing from rallypoint at run time.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Mapping

    from rallypoint.model.law import Inputs, Share, Vehicle

#: (stamp of the last reading, −1 before the first; that reading; its rate)
State = tuple[int, float, float]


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


class PDConsensus:
    """``u = −kp·ζ − kd·dζ/dt`` on the vehicle's own reading (module docstring)."""

    shares = ("zeta", "zeta_rate")

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.kp, self.kd = _gains(params, ("kp", "kd"))

    def initial(self, vehicle: Vehicle) -> tuple[Share, State]:
        return (0.0, 0.0), (-1, 0.0, 0.0)

    def step(self, vehicle: Vehicle, state: State, inputs: Inputs) -> tuple[float, Share, State]:
        if inputs.reading is None:  # no reading yet: do nothing
            return 0.0, (0.0, 0.0), state
        last, zeta, rate = state
        stamp = inputs.k - inputs.reading_age
        if stamp > last:  # a new reading (the same one again keeps its rate)
            if last >= 0:
                rate = (inputs.reading - zeta) / ((stamp - last) * vehicle.sample_period)
            last, zeta = stamp, float(inputs.reading)
        u = -self.kp * zeta - self.kd * rate
        return u, (zeta, rate), (last, zeta, rate)
