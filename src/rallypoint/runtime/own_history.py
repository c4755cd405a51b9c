"""The ``aligned`` staleness policy's side of a vehicle: its own estimates, by stamp.

docs/algorithm.md §6: in the controller's consensus terms vehicle i pairs neighbour j's
estimate stamped s with its *own* estimate stamped s, so that with a fixed delay both ends
of every edge use one stamp and the terms cancel over the fleet (the stop point is the
undelayed one). The observer's innovation is untouched. A neighbour stamp older than the
history falls back to hold-last for that term (counted), so the history must cover the
configured delay and jitter; it is sized by the launcher and sent in the vehicle's brief.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rallypoint.scenario.schema import LinkImpairment, NetworkSpec

#: Periods kept beyond the configured delay and jitter: an unimpaired network's own latency,
#: runs of lost messages (hold-last reaches one period further back per loss) and reordering.
MARGIN_PERIODS = 32
#: Upper bound on the history (two floats and a stamp per period).
MAX_HISTORY = 4096
#: Jitter as a bound: uniform ±j is bounded; normal σ = j and exponential mean j are not,
#: so cover all but ~1e-4 of their mass.
JITTER_SPAN = {"uniform": 1.0, "normal": 4.0, "exponential": 9.0}


def history_size(network: NetworkSpec, sample_period: float) -> int:
    """Stamps of own history an aligned vehicle keeps for this network configuration."""
    worst = 0.0
    sources: list[NetworkSpec | LinkImpairment] = [network, *network.links]
    for imp in sources:
        span = JITTER_SPAN.get(imp.jitter_distribution, 4.0) * imp.jitter
        worst = max(worst, imp.delay + span + (sample_period if imp.reorder else 0.0))
    periods = math.ceil(worst / sample_period - 1e-9)
    return min(MAX_HISTORY, periods + 1 + MARGIN_PERIODS)


class OwnHistory:
    """A ring of (x̂, v̂) indexed by stamp; exact values, never interpolated."""

    def __init__(self, size: int) -> None:
        self.size = max(1, int(size))
        self._k = [-1] * self.size
        self._x = [0.0] * self.size
        self._v = [0.0] * self.size
        self.fallbacks = 0

    def record(self, k: int, x: float, v: float) -> None:
        """The estimate the vehicle holds at the start of step k (= what it publishes as k)."""
        i = k % self.size
        self._k[i], self._x[i], self._v[i] = k, x, v

    def consensus_terms(
        self, neighbours: list[tuple[float, float, float, int]], x_now: float, v_now: float
    ) -> tuple[float, float]:
        """(Σ a_ij (x̂_i[s_j] − x̂_j[s_j]), Σ a_ij (v̂_i[s_j] − v̂_j[s_j])) from the neighbours'
        (a_ij, x̂_j, v̂_j, s_j); a stamp no longer held pairs with the current estimate."""
        sx = sv = 0.0
        for w, xj, vj, s in neighbours:
            i = s % self.size
            if self._k[i] == s:
                xi, vi = self._x[i], self._v[i]
            else:
                xi, vi = x_now, v_now
                self.fallbacks += 1
            sx += w * (xi - xj)
            sv += w * (vi - vj)
        return sx, sv
