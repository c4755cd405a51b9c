"""One input link of a lockstep node: stamps admitted in order, faults applied per stamp.

Lockstep is the reproducible clock: a run must equal the reference (or, with injected
faults, the same run with the same seed) whatever the transport did — however the messages
were interleaved, duplicated or reordered on the way. Two things make that so:

- **Readiness by stamp, not by arrival.** Step k may run only when *every* stamp ≤ k of the
  link has been decided; a stamp k+1 that overtakes stamp k does not make step k ready (with
  "newest stamp ≥ k" it did, and step k ran on a hold-last value: found by the in-memory
  bus's reordering test).
- **Faults drawn in stamp order.** The link's :class:`FaultInjector` draws loss, delay and
  duplicates from its seeded stream once per stamp, in stamp order, so the faults are a
  function of the seed alone. A delay becomes whole periods (:func:`periods`): the copy of
  stamp s delayed by d is available from step s + ⌈d / T_s⌉.

Copies arriving twice at the transport (a resend, a re-established link) are the same
message: only the first is admitted; the rest are counted in ``duplicates``, and a second
copy whose payload differs from the first — two senders claiming one stamp — in
``conflicts`` (the first one stays: nothing on the wire says which is genuine).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Sequence
from typing import Generic, TypeVar

from rallypoint.runtime.impairment import FaultInjector, periods

__all__ = ["LockstepLink"]

#: admitted stamps remembered for conflict checks (a resend is at most a few steps late)
_RECENT = 16

T = TypeVar("T")


class LockstepLink(Generic[T]):
    """Lockstep delivery of one link's stamps 0, 1, 2, … (not thread-safe: lock it)."""

    def __init__(self, sample_period: float, impairment: FaultInjector | None = None) -> None:
        self.sample_period = sample_period
        self.impairment = impairment
        #: lowest stamp not yet admitted: every stamp below it has been decided
        self.next = 0
        self.duplicates = 0
        self.conflicts = 0
        self._early: dict[int, tuple[T, int]] = {}
        self._recent: dict[int, T] = {}  # the last admitted stamps' values, to spot conflicts
        self._pending: list[tuple[int, int, int, T, int]] = []
        self._seq = itertools.count()

    def arrive(self, k: int, value: T, received_ns: int) -> bool:
        """A copy of stamp ``k`` reached the node; ``False`` if that stamp was already in."""
        if k < self.next or k in self._early:
            self.duplicates += 1
            first = self._early[k][0] if k in self._early else self._recent.get(k, value)
            if first != value:
                self.conflicts += 1
            return False
        if k == self.next and self.impairment is None and not self._early:
            # The usual case, the next stamp on a clean link: admitted at once, available now.
            self._recent[k] = value
            self._recent.pop(k - _RECENT, None)
            heapq.heappush(self._pending, (k, next(self._seq), k, value, received_ns))
            self.next = k + 1
            return True
        self._early[k] = (value, received_ns)
        while self.next in self._early:
            stamp = self.next
            item, when = self._early.pop(stamp)
            self._recent[stamp] = item
            self._recent.pop(stamp - _RECENT, None)
            delays = (
                (0.0,)
                if self.impairment is None
                else self.impairment.decide(stamp * self.sample_period)
            )
            for d in delays:
                avail = stamp + periods(d, self.sample_period)
                heapq.heappush(self._pending, (avail, next(self._seq), stamp, item, when))
            self.next += 1
        return True

    def complete(self, k: int) -> bool:
        """Whether every stamp ≤ ``k`` has been decided (delivered, delayed or lost)."""
        return self.next > k

    def release(self, k: int) -> Sequence[tuple[int, T, int]]:
        """Pop the copies available at step ``k``: ``(stamp, value, received_ns)``."""
        pending = self._pending
        if not pending or pending[0][0] > k:
            return ()  # the usual case between stamps: nothing due, nothing allocated
        out: list[tuple[int, T, int]] = []
        while pending and pending[0][0] <= k:
            _, _, stamp, item, when = heapq.heappop(pending)
            out.append((stamp, item, when))
        return out
