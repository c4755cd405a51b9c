"""RealtimeClock deadlines and sleeping; LoopStats arithmetic and a real 200-step loop."""

from __future__ import annotations

import asyncio
import math
import random
import threading
import time

import numpy as np
import pytest

from rallypoint.runtime.clock import (
    LoopStats,
    RealtimeClock,
    percentile,
    wall_to_monotonic_offset_ns,
)

pytestmark = pytest.mark.timeout(60)


def test_deadlines_are_absolute_and_do_not_drift() -> None:
    epoch = 1_700_000_000_000_000_000
    clock = RealtimeClock(epoch, sample_period=0.01, time_scale=1.0)
    assert clock.deadline_ns(0) == epoch
    assert clock.deadline_ns(1) == epoch + 10_000_000
    # A million steps later still exactly k·T_s: no accumulated rounding.
    assert clock.deadline_ns(1_000_000) == epoch + 10_000 * 1_000_000_000
    assert clock.deadline_ns(1_000_000) - clock.deadline_ns(999_999) == 10_000_000
    fast = RealtimeClock(epoch, sample_period=0.05, time_scale=2.5)
    assert fast.deadline_ns(10) == epoch + 200_000_000  # 10·50 ms / 2.5
    assert fast.sim_time(10) == pytest.approx(0.5)
    third = RealtimeClock(epoch, sample_period=0.01, time_scale=3.0)
    assert third.deadline_ns(3) == epoch + 10_000_000
    assert third.deadline_ns(300_000) - epoch == 1_000_000_000_000


def test_wall_epoch_maps_onto_monotonic() -> None:
    now_wall = time.time_ns()
    clock = RealtimeClock(now_wall, sample_period=0.1)
    offset = clock.deadline_mono_ns(0) - clock.deadline_ns(0)
    assert abs(offset - wall_to_monotonic_offset_ns()) < 1_000_000  # same mapping, < 1 ms
    assert abs(clock.deadline_mono_ns(0) - time.monotonic_ns()) < 50_000_000
    assert clock.step_at(clock.deadline_mono_ns(7)) == 7
    assert clock.step_at(clock.deadline_mono_ns(7) - 1) == 6


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"sample_period": 0.0}, "sample_period"),
        ({"sample_period": math.inf}, "sample_period"),
        ({"time_scale": -1.0}, "time_scale"),
        ({"wake": "spin"}, "wake"),
    ],
)
def test_bad_clock_arguments(kwargs: dict[str, object], needle: str) -> None:
    args: dict[str, object] = {"epoch_ns": 0, "sample_period": 0.01, **kwargs}
    with pytest.raises(ValueError, match=needle):
        RealtimeClock(**args)  # type: ignore[arg-type]


async def test_sleep_until_past_deadline_returns_at_once() -> None:
    clock = RealtimeClock(time.time_ns() - 1_000_000_000, sample_period=0.01)
    t0 = time.perf_counter()
    lateness = await clock.sleep_until(50)  # due 0.5 s ago
    assert time.perf_counter() - t0 < 0.05
    assert 400_000_000 < lateness < 2_000_000_000


async def test_cancelled_thread_sleep_frees_quickly() -> None:
    clock = RealtimeClock(time.time_ns(), sample_period=10.0)
    task = asyncio.create_task(clock.sleep_until(1))  # 10 s away
    await asyncio.sleep(0.02)
    task.cancel()
    t0 = time.perf_counter()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert time.perf_counter() - t0 < 1.0


def test_block_until_waits_for_the_deadline_in_the_calling_thread() -> None:
    clock = RealtimeClock(time.time_ns(), 0.01)
    halt = threading.Event()
    late = clock.block_until(5, halt)
    assert late is not None and late >= 0
    assert time.monotonic_ns() >= clock.deadline_mono_ns(5)
    assert clock.block_until(2, halt) is not None  # already past: at once, lateness > 0


def test_block_until_returns_none_at_once_when_halted() -> None:
    clock = RealtimeClock(time.time_ns(), 0.01)
    halt = threading.Event()
    threading.Timer(0.05, halt.set).start()
    t0 = time.monotonic()
    assert clock.block_until(1000, halt) is None  # step 1000 is 10 s away
    assert time.monotonic() - t0 < 5.0


def test_loop_stats_arithmetic() -> None:
    epoch_wall = time.time_ns()
    clock = RealtimeClock(epoch_wall, sample_period=0.01)
    base = clock.deadline_mono_ns(0)
    stats = LoopStats(clock)
    ms = 1_000_000
    # step 0: 1 ms late, 2 ms work; step 1: 3 ms late, 9 ms work (ends 2 ms after
    # deadline(2): a miss); step 3: skipped 2, on time, 1 ms work.
    stats.record(0, base + 1 * ms, base + 3 * ms)
    stats.record(1, base + 13 * ms, base + 22 * ms)
    stats.record(3, base + 30 * ms, base + 31 * ms)
    s = stats.summary()
    assert s["steps"] == 3
    assert s["deadline_misses"] == 1
    assert "skipped_steps" not in s  # a loop's own count (a vehicle's), not the clock's
    assert s["lateness"]["max_ms"] == pytest.approx(3.0)
    assert s["lateness"]["min_ms"] == pytest.approx(0.0)
    assert s["lateness"]["p50_ms"] == pytest.approx(1.0)
    assert s["period"]["min_ms"] == pytest.approx(12.0)
    assert s["period"]["max_ms"] == pytest.approx(17.0)
    assert s["work"]["p50_ms"] == pytest.approx(2.0)
    assert s["work"]["p99_ms"] == pytest.approx(2.0 + 0.98 * 7.0)
    empty = LoopStats().summary()
    assert empty["steps"] == 0 and math.isnan(empty["lateness"]["p50_ms"])


def test_percentile_is_numpys_bit_for_bit() -> None:
    # The package's one percentile (vehicle and physics health, summary.json, the
    # dashboard's report): what numpy.percentile gives, to the last bit.
    rng = random.Random(7)
    for trial in range(300):
        n = rng.randint(1, 2500)
        if trial % 2:
            values = [rng.randint(0, 10**8) / 1e3 for _ in range(n)]
        else:
            values = [rng.lognormvariate(0.0, 2.0) for _ in range(n)]
        ordered = sorted(values)
        for q in (1, 5, 50, 95, 99, 100):
            assert percentile(ordered, q / 100) == float(np.percentile(values, q)), (n, q)
    assert math.isnan(percentile([], 0.5))


@pytest.mark.parametrize(("wake", "spin_s"), [("thread", 0.0), ("asyncio", 0.0), ("thread", 0.001)])
@pytest.mark.slow
async def test_200_step_loop_at_10ms(wake: str, spin_s: float) -> None:
    clock = RealtimeClock(
        time.time_ns() + 20_000_000,
        sample_period=0.01,
        wake=wake,
        spin_s=spin_s,  # type: ignore[arg-type]
    )
    stats = LoopStats(clock)
    for k in range(200):
        lateness = await clock.sleep_until(k)
        start = time.monotonic_ns()
        assert lateness >= 0 and start >= clock.deadline_mono_ns(k)
        sum(range(1000))  # a little work
        stats.record(k, start, time.monotonic_ns())
    s = stats.summary()
    print(
        f"\n[{wake} spin={spin_s * 1e3:.1f} ms] lateness p50 {s['lateness']['p50_ms']:.3f} ms "
        f"p99 {s['lateness']['p99_ms']:.3f} ms max {s['lateness']['max_ms']:.3f} ms; "
        f"period p50 {s['period']['p50_ms']:.3f} p99 {s['period']['p99_ms']:.3f} ms; "
        f"misses {s['deadline_misses']}"
    )
    assert s["steps"] == 200
    # Loose bounds only: this is a shared machine; real numbers go to the notes.
    assert s["lateness"]["p50_ms"] < 20.0
    assert s["period"]["p50_ms"] == pytest.approx(10.0, abs=5.0)
