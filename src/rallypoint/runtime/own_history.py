"""The ``aligned`` staleness policy's side of a vehicle: its own estimates, by stamp.

docs/algorithm.md §6: in the controller's consensus terms vehicle i pairs neighbour j's
estimate stamped s with its *own* estimate stamped s, so that with a fixed delay both ends
of every edge use one stamp and the terms cancel over the fleet (the stop point is the
undelayed one). The observer's innovation is untouched. A neighbour stamp older than the
history falls back to hold-last for that term (counted), so the history must cover the
configured delay and jitter; it is sized by the launcher
(:func:`rallypoint.fleet.network_plan.aligned_fields`) and sent in the vehicle's brief.

Jitter makes the two ends of an edge hold different newest stamps, so the terms stop
cancelling. Both ends therefore read the neighbour's estimate at or before one common stamp,
k − L, with L the configured worst-case delay in periods (network-wide, so every vehicle uses
the same L): under any delay bounded by L both ends use stamp k − L exactly. Every edge is
left out of the consensus terms before step L, at both ends alike (a rule that does not depend
on what arrived); after it, a neighbour with nothing at or before k − L (its messages lost)
is paired at its newest stamp rather than left out, because a term present at one end only
costs the whole relative position, a stamp mismatch only the relative velocity. For a fixed
delay L is the delay itself, the newest stamp. Only a loss (or a delay beyond L) makes the
ends differ.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rallypoint.runtime.mailbox import Stamped
from rallypoint.wire.fast import EstimateFields
from rallypoint.wire.messages import EstimateMsg

__all__ = ["MARGIN_PERIODS", "MAX_HISTORY", "OwnHistory"]

#: Periods kept beyond the configured delay and jitter: an unimpaired network's own latency,
#: runs of lost messages (hold-last reaches one period further back per loss) and reordering.
MARGIN_PERIODS = 32
#: Upper bound on the history (two floats and a stamp per period).
MAX_HISTORY = 4096


class OwnHistory:
    """A ring of (x̂, v̂) indexed by stamp; exact values, never interpolated."""

    def __init__(self, size: int) -> None:
        self.size = max(1, int(size))
        self._k = [-1] * self.size
        self._x = [0.0] * self.size
        self._v = [0.0] * self.size
        self.fallbacks = 0

    def record(self, k: int, est: Sequence[float]) -> None:
        """The estimate (x̂, v̂, …) the vehicle holds at the start of step k (what it publishes
        as stamp k, or carries through a skipped step); k < 0 (a warm-up call) is ignored."""
        if k >= 0:
            i = k % self.size
            self._k[i], self._x[i], self._v[i] = k, float(est[0]), float(est[1])

    @staticmethod
    def pick(
        stamped: list[tuple[float, float, float, int]], w: float, item: Stamped[Any] | None
    ) -> None:
        """Add neighbour estimate ``item`` (the newest at or before k − L, else the newest)
        with weight a_ij to the consensus terms' inputs; None: nothing heard, left out."""
        if item is not None and isinstance(item.value, EstimateFields | EstimateMsg):
            stamped.append((w, item.value.x, item.value.v, item.k))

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
