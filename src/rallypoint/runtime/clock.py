"""Realtime step clock with absolute deadlines, and loop timing statistics.

Step k of every process is due at ``epoch + k·T_s / time_scale`` where ``epoch`` is a
wall-clock time (``time.time_ns``) handed out by the launcher, so all processes on a host
agree on it. Sleeping uses ``time.monotonic_ns`` (immune to wall-clock steps): the epoch
is converted to the monotonic clock once, at construction. Deadlines are computed from k,
never by adding periods, so they do not drift.

Plain ``asyncio.sleep`` wakes ~1.2 ms late (p99 ~2.3 ms) here: epoll's millisecond
timeout is rounded up, plus loop overhead. ``sleep_until`` therefore waits in a helper
thread (``threading.Event.wait``, a nanosleep-class timer) and wakes the loop through
``call_soon_threadsafe``: ~0.3 ms late at p50 for ~3 % CPU at 100 Hz. ``spin_s > 0`` adds
a cooperative spin (``await asyncio.sleep(0)``, so other tasks still run) over the last
``spin_s`` before the deadline: ~µs lateness, but the spin burns CPU (a 2 ms spin at
100 Hz costs ~20 % of a core per process), so it is off by default. Numbers in
docs/runtime-notes.md.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal

__all__ = [
    "LoopStats",
    "RealtimeClock",
    "WakeMode",
    "finite_or_zero",
    "percentile",
    "sorted_tail",
    "wall_to_monotonic_offset_ns",
]

WakeMode = Literal["thread", "asyncio"]

_timer_lock = threading.Lock()
_timer_pool: ThreadPoolExecutor | None = None


def _timer_executor() -> ThreadPoolExecutor:
    global _timer_pool
    with _timer_lock:
        if _timer_pool is None:
            _timer_pool = ThreadPoolExecutor(max_workers=8, thread_name_prefix="rallypoint-clock")
        return _timer_pool


def _block_until(deadline_mono_ns: int, cancelled: threading.Event) -> None:
    while not cancelled.is_set():
        remaining = deadline_mono_ns - time.monotonic_ns()
        if remaining <= 0:
            return
        cancelled.wait(remaining / 1e9)


def wall_to_monotonic_offset_ns(samples: int = 5) -> int:
    """``monotonic_ns - time_ns`` measured now, from the tightest of a few paired readings."""
    best_gap: int | None = None
    best_offset = 0
    for _ in range(max(1, samples)):
        m0 = time.monotonic_ns()
        w = time.time_ns()
        m1 = time.monotonic_ns()
        if best_gap is None or m1 - m0 < best_gap:
            best_gap = m1 - m0
            best_offset = (m0 + m1) // 2 - w
    return best_offset


class RealtimeClock:
    """Absolute step deadlines shared across processes through a wall-clock epoch.

    Args:
        epoch_ns: wall-clock time (``time.time_ns()`` scale) of step 0.
        sample_period: T_s in simulated seconds.
        time_scale: simulated seconds per wall second (2.0 runs twice as fast).
        wake: ``"thread"`` (default: a helper thread times the wake-up) or ``"asyncio"``
            (plain ``asyncio.sleep``, ~1 ms coarser, no thread).
        spin_s: spin cooperatively over this last part of each wait (0 = no spin).
    """

    def __init__(
        self,
        epoch_ns: int,
        sample_period: float,
        time_scale: float = 1.0,
        *,
        wake: WakeMode = "thread",
        spin_s: float = 0.0,
    ) -> None:
        for name, value in (("sample_period", sample_period), ("time_scale", time_scale)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ValueError(f"RealtimeClock: {name} must be > 0 and finite, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"RealtimeClock: {name} must be > 0 and finite, got {value!r}")
        if isinstance(epoch_ns, bool) or not isinstance(epoch_ns, int):
            raise ValueError(
                f"RealtimeClock: epoch_ns must be an int (time.time_ns()), got {epoch_ns!r}"
            )
        if wake not in ("thread", "asyncio"):
            raise ValueError(f"RealtimeClock: wake must be 'thread' or 'asyncio', got {wake!r}")
        if spin_s < 0:
            raise ValueError(f"RealtimeClock: spin_s must be >= 0, got {spin_s!r}")
        self.epoch_ns = epoch_ns
        self.sample_period = float(sample_period)
        self.time_scale = float(time_scale)
        self.wake: WakeMode = wake
        self.spin_ns = round(spin_s * 1e9)
        self.period_ns = self.sample_period * 1e9 / self.time_scale
        self.epoch_mono_ns = epoch_ns + wall_to_monotonic_offset_ns()

    def deadline_ns(self, k: int) -> int:
        """Wall-clock (``time.time_ns``) instant step ``k`` is due."""
        return self.epoch_ns + round(k * self.period_ns)

    def deadline_mono_ns(self, k: int) -> int:
        """Monotonic (``time.monotonic_ns``) instant step ``k`` is due."""
        return self.epoch_mono_ns + round(k * self.period_ns)

    def sim_time(self, k: int) -> float:
        """Simulated time of step ``k``, seconds."""
        return k * self.sample_period

    def step_at(self, mono_ns: int | None = None) -> int:
        """The last step whose deadline is at or before ``mono_ns`` (now by default)."""
        now = time.monotonic_ns() if mono_ns is None else mono_ns
        return math.floor((now - self.epoch_mono_ns) / self.period_ns)

    def block_until(self, k: int, cancelled: threading.Event) -> int | None:
        """Block the calling thread (never an event loop's) until step ``k`` is due.

        Returns the wake-up lateness in ns (>= 0), or None if ``cancelled`` was set first.
        For a loop that runs on its own thread: it saves the two thread hand-overs per step
        of :meth:`sleep_until` (to the timer thread and back to the loop), each a wake-up
        of a sleeping thread, which costs ~50–100 µs on a VM (docs/runtime-notes.md).
        """
        deadline = self.deadline_mono_ns(k)
        _block_until(deadline, cancelled)
        if cancelled.is_set():
            return None
        return max(0, time.monotonic_ns() - deadline)

    async def sleep_until(self, k: int) -> int:
        """Sleep until step ``k`` is due; return the wake-up lateness in ns (>= 0).

        Returns at once (with the lateness) if the deadline has already passed.
        """
        deadline = self.deadline_mono_ns(k)
        coarse = deadline - self.spin_ns
        now = time.monotonic_ns()
        if now < coarse:
            if self.wake == "asyncio":
                await asyncio.sleep((coarse - now) / 1e9)
            else:
                cancelled = threading.Event()
                loop = asyncio.get_running_loop()
                try:
                    await loop.run_in_executor(_timer_executor(), _block_until, coarse, cancelled)
                finally:
                    cancelled.set()  # frees the helper thread at once if we were cancelled
            now = time.monotonic_ns()
        while now < deadline:
            await asyncio.sleep(0)
            now = time.monotonic_ns()
        return now - deadline


def finite_or_zero(x: float) -> float:
    """``x``, or 0 where it is NaN or infinite (a statistic of no samples: JSON has no NaN)."""
    return x if math.isfinite(x) else 0.0


def sorted_tail(values: Iterable[float], recent: int | None = None) -> list[float]:
    """The last ``recent`` of ``values`` (all if None), sorted, for :func:`percentile`."""
    kept = list(values)
    return sorted(kept[-recent:] if recent is not None else kept)


def percentile(sorted_values: list[float], q: float) -> float:
    """Quantile q (0–1) of sorted values, linear interpolation; NaN if empty.

    The one percentile of the package: bit for bit ``numpy.percentile(values, 100 * q)``
    (its default method, and its interpolation, from the upper neighbour past the middle).
    Plain Python: for a few hundred values it costs less than numpy's call overhead, and a
    vehicle process never loads numpy."""
    if not sorted_values:
        return math.nan
    pos = (len(sorted_values) - 1) * q
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    below, above = sorted_values[lo], sorted_values[hi]
    gap, t = above - below, pos - lo
    return above - gap * (1 - t) if t >= 0.5 else below + gap * t


class LoopStats:
    """Per-step timing of a periodic loop: wake-up lateness, period, work, misses.

    ``record(k, start_ns, end_ns)`` with monotonic times of the step's wake-up and the end
    of its work. With a ``clock``, lateness is ``start - deadline(k)`` and a deadline miss
    is a step whose work ended after ``deadline(k+1)``. Only the last ``window`` steps are
    kept for percentiles; counts and maxima cover the whole run. (Steps a loop skipped are
    its own to count: a vehicle's ``skipped_steps``; the physics never skips one.)
    """

    def __init__(self, clock: RealtimeClock | None = None, window: int = 100_000) -> None:
        self.clock = clock
        self.steps = 0
        self.deadline_misses = 0
        self.max_lateness_ns = 0
        self._lateness: deque[int] = deque(maxlen=window)
        self._period: deque[int] = deque(maxlen=window)
        self._work: deque[int] = deque(maxlen=window)
        self._last_start: int | None = None

    def record(self, k: int, start_ns: int, end_ns: int) -> None:
        """Record step ``k`` woken at ``start_ns`` whose work finished at ``end_ns``."""
        self.steps += 1
        self._work.append(end_ns - start_ns)
        if self._last_start is not None:
            self._period.append(start_ns - self._last_start)
        self._last_start = start_ns
        if self.clock is not None:
            lateness = start_ns - self.clock.deadline_mono_ns(k)
            self._lateness.append(lateness)
            self.max_lateness_ns = max(self.max_lateness_ns, lateness)
            if end_ns > self.clock.deadline_mono_ns(k + 1):
                self.deadline_misses += 1

    def summary(self, recent: int | None = None) -> dict[str, Any]:
        """Counts plus p50/p99/max of lateness, period and work, in milliseconds.

        ``recent``: percentiles over only the last ``recent`` steps (counts still cover the
        run) — what a periodic health report needs, at a cost that does not grow with the
        run's length."""

        def stats(values: deque[int]) -> dict[str, float]:
            ordered = [v / 1e6 for v in sorted_tail(values, recent)]
            return {
                "p50_ms": percentile(ordered, 0.50),
                "p99_ms": percentile(ordered, 0.99),
                "max_ms": ordered[-1] if ordered else math.nan,
                "min_ms": ordered[0] if ordered else math.nan,
            }

        return {
            "steps": self.steps,
            "deadline_misses": self.deadline_misses,
            "lateness": stats(self._lateness),
            "period": stats(self._period),
            "work": stats(self._work),
        }


def process_usage(memory: bool = True) -> dict[str, float]:
    """CPU seconds so far, and memory in MB: current RSS, and PSS (shared library pages
    divided among the processes mapping them — the fair per-process share in a fleet of
    identical processes on one host). Linux /proc; RSS falls back to getrusage elsewhere.

    ``memory=False`` skips /proc/self/smaps_rollup, which the kernel builds by walking every
    mapping (~0.1 ms): periodic reports leave it to the final one."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    out = {"cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024.0}
    if not memory:
        return out
    try:
        with open("/proc/self/smaps_rollup") as f:
            for line in f:
                key, _, rest = line.partition(":")
                if key in ("Rss", "Pss"):
                    out[f"{key.lower()}_mb"] = int(rest.split()[0]) / 1024.0
    except OSError:
        pass
    return out
