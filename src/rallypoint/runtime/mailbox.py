"""Newest-value-per-source mailbox with step stamps, waits and link counters.

A vehicle's step k needs its sensor[k] and each neighbour's estimate stamped k. Messages
arrive whenever the network delivers them (maybe late, duplicated, reordered or never),
so the mailbox keeps, per source, a small ring of the last few stamped values: the value
stamped exactly k can still be taken after k+1 arrived. ``wait_for`` lets the step wait
for its inputs up to a deadline; the counters record what the network did so a test or
the health message can say how often a step ran on stale data.

Pure asyncio logic, no Zenoh: call ``put`` and everything else from the loop thread.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Hashable, Iterable
from dataclasses import dataclass, field
from typing import Generic, NamedTuple, TypeVar

__all__ = ["MISSED_KEPT", "LinkCounters", "NewestMailbox", "Stamped", "link_loss"]

T = TypeVar("T")

MISSED_KEPT = 1024
"""Missed stamps remembered per source; one arriving after more misses than this counts lost."""


def link_loss(arrived: int, lost: int) -> float | None:
    """The loss fraction of a link: stamps lost over stamps needed; ``None`` if none yet.

    Of the stamps the receiver's steps needed, ``arrived`` came (on time or late) and
    ``lost`` never did (:attr:`LinkCounters.arrived`, :attr:`LinkCounters.lost`, as a
    vehicle reports them in ``LinkHealth.received`` and ``LinkHealth.lost``). One formula
    for ``summary.json["links"]`` and the dashboard's link-loss panel.
    """
    needed = arrived + lost
    return lost / needed if needed > 0 else None


class Stamped(NamedTuple, Generic[T]):
    """One received value: its step stamp ``k``, the value, ``time.monotonic_ns()`` on arrival.

    A named tuple, not a frozen dataclass: one is made per message received, and a frozen
    dataclass's ``__init__`` (``object.__setattr__`` per field) cost several times more."""

    k: int
    value: T
    received_ns: int


@dataclass
class LinkCounters:
    """What happened on one source's link.

    received: every arrival, duplicates included.
    duplicates: arrivals whose stamp was already held (ignored, first copy kept).
    conflicts: duplicates whose value differs from the copy held (two senders, one stamp).
    out_of_order: arrivals stamped older than the newest already held.
    needed: stamps a step needed (:meth:`NewestMailbox.need`), each counted once.
    missing: needed stamps that were not there at the time (also a ``wait_for`` that
        timed out); a missing stamp may still arrive.
    late: missing stamps that did arrive afterwards.
    used / used_stale: values taken with ``take``; stale = an older stamp than asked.
    (The age of information at use is the receiver's to measure, in steps: a vehicle's
    ``LinkHealth.age_p50`` / ``age_p99``.)

    Every needed stamp is either :attr:`arrived` or :attr:`lost`, the pair
    :func:`link_loss` takes. Arrivals nothing needed (a step skipped by an overloaded
    host, the run's last stamps) are in ``received`` only.
    """

    received: int = 0
    duplicates: int = 0
    conflicts: int = 0
    out_of_order: int = 0
    late: int = 0
    needed: int = 0
    missing: int = 0
    used: int = 0
    used_stale: int = 0
    # Stamps missed recently (insertion-ordered, bounded): an arrival of one of them is late.
    _missed: dict[int, None] = field(default_factory=dict, repr=False)
    _needed_upto: int = field(default=-1, repr=False)

    @property
    def lost(self) -> int:
        """Stamps that were needed and have not arrived (so far)."""
        return self.missing - self.late

    @property
    def arrived(self) -> int:
        """Needed stamps that arrived, on time or late."""
        return self.needed - self.lost

    def as_dict(self) -> dict[str, float]:
        """Plain numbers for a health message or summary."""
        return {
            "received": self.received,
            "duplicates": self.duplicates,
            "out_of_order": self.out_of_order,
            "late": self.late,
            "needed": self.needed,
            "missing": self.missing,
            "lost": self.lost,
            "used": self.used,
            "used_stale": self.used_stale,
        }


class _Waiter:
    __slots__ = ("future", "k", "sources")

    def __init__(self, sources: frozenset[Hashable], k: int, future: asyncio.Future[None]) -> None:
        self.sources = sources
        self.k = k
        self.future = future


class NewestMailbox(Generic[T]):
    """Per-source ring of the last ``depth`` stamped values, plus counters.

    Sources are any hashable ids (vehicle ints, ``"sensor"``...). A source need not be
    declared before its first ``put``; ``counters(source)`` creates it on demand.
    """

    def __init__(self, depth: int = 4) -> None:
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ValueError(f"NewestMailbox: depth must be an int >= 1, got {depth!r}")
        self.depth = depth
        self._rings: dict[Hashable, deque[Stamped[T]]] = {}
        self._newest_k: dict[Hashable, int] = {}
        self._counters: dict[Hashable, LinkCounters] = {}
        self._waiters: list[_Waiter] = []

    def counters(self, source: Hashable) -> LinkCounters:
        """The counters of ``source`` (zeros if nothing was heard from it)."""
        counters = self._counters.get(source)
        if counters is None:
            counters = self._counters[source] = LinkCounters()
        return counters

    def sources(self) -> list[Hashable]:
        """Every source heard from or asked about."""
        return list(self._counters)

    def put(self, source: Hashable, k: int, value: T, received_ns: int | None = None) -> bool:
        """Store ``value`` stamped ``k`` from ``source``; ``False`` if it was a duplicate."""
        now = time.monotonic_ns() if received_ns is None else received_ns
        counters = self.counters(source)
        counters.received += 1
        ring = self._rings.get(source)
        if ring is None:
            ring = self._rings[source] = deque(maxlen=self.depth)
        newest = self._newest_k.get(source)
        if newest is not None and k <= newest:  # else newer than all held: no duplicate
            for item in ring:
                if item.k == k:
                    counters.duplicates += 1
                    if item.value != value:
                        counters.conflicts += 1
                    return False
        if k in counters._missed:
            counters.late += 1
            del counters._missed[k]
        item = Stamped(k, value, now)
        if newest is not None and k < newest:
            counters.out_of_order += 1
            # Keep the ring sorted by stamp so the oldest stamp is the one evicted.
            items = sorted([*ring, item], key=lambda s: s.k)[-self.depth :]
            ring.clear()
            ring.extend(items)
        else:
            ring.append(item)
            self._newest_k[source] = k
        if self._waiters:
            self._wake(source)
        return True

    # Every ring is sorted by stamp (put keeps it so): the newest is last, and at a step
    # whose input has come (the usual case) it is the one wanted, found without a scan.

    def get(self, source: Hashable, k: int) -> T | None:
        """The value from ``source`` stamped exactly ``k``, or ``None``."""
        ring = self._rings.get(source)
        if not ring:
            return None
        last = ring[-1]
        if last.k <= k:
            return last.value if last.k == k else None
        for item in ring:
            if item.k == k:
                return item.value
        return None

    def _best(self, source: Hashable, k: int) -> Stamped[T] | None:
        """The highest-stamped value held from ``source`` stamped ``k`` or older."""
        ring = self._rings.get(source)
        if not ring:
            return None
        last = ring[-1]
        if last.k <= k:
            return last
        best: Stamped[T] | None = None
        for item in ring:
            if item.k > k:
                break
            best = item
        return best

    def newest(self, source: Hashable) -> Stamped[T] | None:
        """The highest-stamped value held from ``source``, or ``None``."""
        ring = self._rings.get(source)
        return ring[-1] if ring else None

    def need(self, source: Hashable, k: int) -> bool:
        """A step needs stamp ``k`` of ``source`` now: count it ``needed`` (once per stamp,
        in stamp order), and ``missing`` if it is not here (``late`` if it comes after).
        Returns whether it is here."""
        counters = self.counters(source)
        here = self.get(source, k) is not None
        if k <= counters._needed_upto:
            return here
        counters._needed_upto = k
        counters.needed += 1
        if not here:
            self._miss(counters, k)
        return here

    @staticmethod
    def _miss(counters: LinkCounters, k: int) -> None:
        counters.missing += 1
        missed = counters._missed
        missed[k] = None
        if len(missed) > MISSED_KEPT:
            del missed[next(iter(missed))]

    def newest_k(self, source: Hashable) -> int | None:
        """The highest stamp ever received from ``source``, or ``None``."""
        return self._newest_k.get(source)

    def peek(self, source: Hashable, k: int) -> Stamped[T] | None:
        """What :meth:`take` would return at step ``k``, without counting a use."""
        return self._best(source, k)

    def take(self, source: Hashable, k: int, now_ns: int | None = None) -> Stamped[T] | None:
        """The value to use at step ``k``: stamped exactly ``k``, else the newest older one.

        Never returns a value stamped after ``k`` (hold-last, docs/algorithm.md §6). Updates the
        ``used`` / ``used_stale`` counters. ``None`` if nothing usable. ``now_ns`` is
        accepted and ignored (it timed an age counter no report read; callers may drop it).
        """
        best = self._best(source, k)
        if best is None:
            return None
        counters = self.counters(source)
        counters.used += 1
        if best.k < k:
            counters.used_stale += 1
        return best

    def use(self, source: Hashable, k: int, now_ns: int | None = None) -> Stamped[T] | None:
        """:meth:`need` then :meth:`take`, with one look at the ring: what a step does with
        each of its inputs (``now_ns``: ignored, as by :meth:`take`)."""
        counters = self._counters.get(source) or self.counters(source)
        ring = self._rings.get(source)
        best: Stamped[T] | None = None
        if ring:
            last = ring[-1]
            best = last if last.k <= k else self._best(source, k)
        if k > counters._needed_upto:
            counters._needed_upto = k
            counters.needed += 1
            if best is None or best.k != k:
                self._miss(counters, k)
        if best is None:
            return None
        counters.used += 1
        if best.k < k:
            counters.used_stale += 1
        return best

    def _ready(self, source: Hashable, k: int) -> bool:
        newest = self._newest_k.get(source)
        return newest is not None and newest >= k

    def _wake(self, source: Hashable) -> None:
        remaining: list[_Waiter] = []
        for waiter in self._waiters:
            if waiter.future.done():
                continue
            if source in waiter.sources and all(self._ready(s, waiter.k) for s in waiter.sources):
                waiter.future.set_result(None)
            else:
                remaining.append(waiter)
        self._waiters = remaining

    async def wait_for(self, sources: Iterable[Hashable], k: int, timeout: float | None) -> bool:
        """Wait until every source has a value stamped ``>= k``; ``False`` on timeout.

        On timeout each source still short of ``k`` gets ``missing += 1``, and if its
        value stamped ``k`` arrives later it is counted as ``late``. ``timeout`` is in
        seconds (``<= 0`` just checks; ``None`` waits forever).
        """
        wanted = frozenset(sources)
        for source in wanted:
            self.counters(source)
        if all(self._ready(s, k) for s in wanted):
            return True
        if timeout is None or timeout > 0:
            future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            waiter = _Waiter(wanted, k, future)
            self._waiters.append(waiter)
            try:
                await asyncio.wait_for(future, timeout)
                return True
            except TimeoutError:
                pass
            finally:
                if waiter in self._waiters:
                    self._waiters.remove(waiter)
        if all(self._ready(s, k) for s in wanted):
            return True
        for source in wanted:
            if not self._ready(source, k):
                self.need(source, k)
        return False
