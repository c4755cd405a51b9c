"""The leader's rally point x_0(t): piecewise constant (docs/algorithm.md §4)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

__all__ = ["RallyProfile"]


@dataclass(frozen=True)
class RallyProfile:
    """x_0(t) as sorted ``(t_start, x0)`` steps; the first step starts at t = 0.

    Sampled code evaluates it at the sample instant t_k = k·T_s; the value holds until
    the next breakpoint.
    """

    steps: tuple[tuple[float, float], ...]

    @staticmethod
    def constant(x0: float) -> RallyProfile:
        """One rally point for the whole run."""
        return RallyProfile(((0.0, float(x0)),))

    @staticmethod
    def square(
        low: float, high: float, half_period: float, start: float, until: float
    ) -> RallyProfile:
        """``low`` before ``start``, then ``high``/``low`` alternating every ``half_period``."""
        steps: list[tuple[float, float]] = [(0.0, float(low))] if start > 0 else []
        n = max(0, math.ceil((until - start) / half_period)) + 1
        for m in range(n):
            steps.append((start + m * half_period, float(high if m % 2 == 0 else low)))
        return RallyProfile(tuple(steps))

    @staticmethod
    def from_steps(
        steps: list[tuple[float, float]] | tuple[tuple[float, float], ...],
    ) -> RallyProfile:
        """Explicit (t, x0) pairs, first at t = 0, strictly increasing."""
        out = tuple((float(t), float(x)) for t, x in steps)
        if not out or out[0][0] != 0.0 or any(b[0] <= a[0] for a, b in itertools.pairwise(out)):
            raise ValueError("rally point steps must start at t = 0 and strictly increase")
        return RallyProfile(out)

    def value(self, t: float) -> float:
        """x_0(t)."""
        x = self.steps[0][1]
        for ts, xs in self.steps:
            if t + 1e-12 >= ts:
                x = xs
            else:
                break
        return x

    def final(self, until: float) -> float:
        """The rally point in force at ``until`` (where the fleet should end)."""
        return self.value(until)
