"""A virtual clock: an asyncio loop whose time only moves when it is idle, and the ``time``
functions the runtime reads, tied to it.

Why: a realtime node's behaviour (deadline timers at t_k + input_wait·T_s, catch-up after
a stall, the health tick) depends on when things happen. On a shared 2-core host a real
clock makes such runs slow and their timing noisy; here every callback takes no time at
all, so a realtime fleet in one process (:func:`rallypoint.fleet.in_process.run_virtual_realtime`)
runs in a fraction of its simulated time and gives the same result on every run.

How: :class:`VirtualLoop` is a ``SelectorEventLoop`` whose ``time()`` is the virtual clock
and whose selector, instead of blocking for the next timer, polls the real selector (the
loop's self-pipe) and moves the clock forward by the timeout asyncio asked to sleep. So
every ready callback runs before time moves, and timers fire in order at their exact
virtual instant. The runtime reads ``time.monotonic_ns``/``time.time_ns`` through its
modules' ``time`` global: :func:`patched_time` swaps that global for a :class:`FakeTime` on
the same clock (wall = monotonic + a fixed offset), so ``RealtimeClock``, receive stamps and
the nodes' own deadline checks all agree with ``loop.time()``.

:meth:`VirtualClock.stall` jumps the clock without running the loop: what a host that
did not schedule the process for a while looks like to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import math
import selectors
import time as _real_time
from collections.abc import Coroutine, Iterator, Sequence
from typing import Any, TypeVar

__all__ = [
    "RUNTIME_TIME_MODULES",
    "FakeTime",
    "VirtualClock",
    "VirtualLoop",
    "patched_time",
    "run_on",
]

T = TypeVar("T")

#: modules whose ``time`` global the runtime's timing goes through
RUNTIME_TIME_MODULES = (
    "rallypoint.runtime.vehicle_node",
    "rallypoint.runtime.physics_node",
    "rallypoint.runtime.clock",
    "rallypoint.runtime.memory_bus",
    "rallypoint.runtime.participant",
    "rallypoint.runtime.mailbox",
    "rallypoint.runtime.liveliness",
)


class VirtualClock:
    """Integer nanoseconds, so ``monotonic_ns`` readings are exact."""

    def __init__(self, start_s: float = 1000.0, wall_offset_ns: int = 1_700_000_000 * 10**9):
        self.ns = round(start_s * 1e9)
        self.wall_offset_ns = wall_offset_ns

    def advance_ns(self, ns: int) -> None:
        self.ns += ns

    def stall(self, seconds: float) -> None:
        """Jump ahead with no callback run meanwhile (the loop was not scheduled)."""
        self.ns += round(seconds * 1e9)


class FakeTime:
    """The part of the ``time`` module the runtime calls, on a :class:`VirtualClock`."""

    def __init__(self, clock: VirtualClock) -> None:
        self._clock = clock

    def monotonic_ns(self) -> int:
        """The virtual monotonic clock."""
        return self._clock.ns

    def monotonic(self) -> float:
        return self._clock.ns / 1e9

    def perf_counter(self) -> float:
        return self._clock.ns / 1e9

    def time_ns(self) -> int:
        return self._clock.ns + self._clock.wall_offset_ns

    def time(self) -> float:
        return self.time_ns() / 1e9

    def __getattr__(self, name: str) -> Any:
        return getattr(_real_time, name)


class _VirtualSelector(selectors.DefaultSelector):
    def __init__(self, clock: VirtualClock) -> None:
        super().__init__()
        self._clock = clock

    def select(self, timeout: float | None = None) -> list[Any]:
        events = super().select(0)
        if events or timeout == 0:
            return events
        if timeout is None:
            # Nothing scheduled and nothing ready: in virtual time that is a hang.
            raise RuntimeError("virtual loop idle with no timer scheduled")
        self._clock.advance_ns(max(1, math.ceil(timeout * 1e9)))
        return []


class VirtualLoop(asyncio.SelectorEventLoop):
    def __init__(self, clock: VirtualClock) -> None:
        super().__init__(_VirtualSelector(clock))
        self.clock = clock

    def time(self) -> float:
        return self.clock.ns / 1e9


@contextlib.contextmanager
def patched_time(
    clock: VirtualClock, modules: Sequence[str] = RUNTIME_TIME_MODULES
) -> Iterator[None]:
    """Point each module's ``time`` at ``clock`` for the duration of the block."""
    fake = FakeTime(clock)
    saved = []
    for name in modules:
        mod = importlib.import_module(name)
        saved.append((mod, mod.time))
        mod.time = fake  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for mod, real in saved:
            mod.time = real  # type: ignore[attr-defined]


def run_on(loop: VirtualLoop, main: Coroutine[Any, Any, T]) -> T:
    """Run ``main`` to completion on ``loop``, then close the loop."""
    try:
        return loop.run_until_complete(main)
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            loop.close()
