"""The launcher's batched truth subscription (fleet/run_watch.py ``Batched``): every sample
from the receive thread reaches the loop, in order, in few loop wake-ups; a handler's error
loses its own sample only; the run's end is timed by the last truth's receipt."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np

from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.fleet.run_watch import DRAIN_S, Batched, RunWatch
from rallypoint.wire.codec import encode
from rallypoint.wire.messages import TruthMsg


async def test_samples_from_another_thread_arrive_in_order_in_batches() -> None:
    loop = asyncio.get_running_loop()
    got: list[tuple[str, bytes]] = []
    on_loop: list[bool] = []

    def handle(key: str, payload: bytes, _now: int) -> None:
        on_loop.append(threading.current_thread() is threading.main_thread())
        got.append((key, payload))

    batched = Batched(loop, handle)
    drains = 0
    drain = batched.drain

    def counted() -> None:
        nonlocal drains
        drains += 1
        drain()

    batched.drain = counted  # type: ignore[method-assign]
    sent = [(f"k/{i % 3}", i.to_bytes(4, "little")) for i in range(2000)]

    def feed() -> None:
        for key, payload in sent:
            batched.on_sample(key, payload, 0)

    thread = threading.Thread(target=feed)
    thread.start()
    thread.join()
    await asyncio.sleep(3 * DRAIN_S)
    assert got == sent  # all of them, in arrival order
    assert all(on_loop)  # handled on the loop's thread, never the receive thread
    assert 1 <= drains <= 3  # one wake-up per batch, not one per sample


async def test_a_sample_after_a_drain_starts_a_new_batch() -> None:
    got: list[bytes] = []
    batched = Batched(asyncio.get_running_loop(), lambda _k, p, _n: got.append(p))
    batched.on_sample("a", b"1", 0)
    await asyncio.sleep(2 * DRAIN_S)
    assert got == [b"1"]
    batched.on_sample("a", b"2", 0)
    batched.on_sample("a", b"3", 0)
    assert got == [b"1"]  # waits for its batch
    await asyncio.sleep(2 * DRAIN_S)
    assert got == [b"1", b"2", b"3"]
    batched.drain()  # an explicit drain with nothing kept is harmless
    assert got == [b"1", b"2", b"3"]


async def test_a_raising_handler_loses_only_its_own_sample() -> None:
    got: list[bytes] = []

    def handle(_key: str, payload: bytes, _now: int) -> None:
        if payload == b"bad":
            raise ValueError("a bug in a handler")
        got.append(payload)

    batched = Batched(asyncio.get_running_loop(), handle)
    for payload in (b"1", b"bad", b"2", b"3"):
        batched.on_sample("k", payload, 0)
    batched.drain()  # as the launcher's final drain calls it: must not raise
    assert got == [b"1", b"2", b"3"] and batched.errors == 1


def _truth(k: int, n: int) -> bytes:
    x = np.arange(float(n))
    return encode(TruthMsg.from_arrays(k, k * 0.1, x, 0 * x, 0 * x))


def _watch(n: int, steps: int) -> RunWatch:
    return RunWatch(
        FleetReport(n),
        steps=steps,
        sample_period=0.1,
        value_bound=1e6,
        physics_health_key="p/physics/health",
        out=None,
    )


async def test_a_truth_of_the_wrong_fleet_size_is_a_reject_and_ends_nothing() -> None:
    watch = _watch(3, steps=2)
    for k in range(2):
        watch.on_stamped("p/physics/truth", _truth(k, 3), 0)
    # stamped as the last step, in the window, but of 0 vehicles (it broke the progress
    # line, and with it a whole batch) or of 2: counted, and the run goes on
    for n in (0, 2):
        watch.on_stamped("p/physics/truth", _truth(2, n), 0)
    assert watch.report.rejects == 2 and not watch.done.is_set()
    received = time.monotonic_ns() - 5_000_000_000  # its batch handled 5 s after receipt
    watch.on_stamped("p/physics/truth", _truth(2, 3), received)
    assert watch.done.is_set() and watch.done_at_s == received / 1e9


async def test_the_newest_sim_time_counts_truth_received_but_not_yet_handled() -> None:
    # A fault is stamped with newest_sim_time(): before this, a scripted kill at step 100 of
    # a lockstep run was stamped with truth 91's time, the rest still waiting for its batch.
    watch = _watch(3, steps=200)
    stamped = watch.batched(asyncio.get_running_loop())
    for k in range(101):
        stamped.on_sample("p/physics/truth", _truth(k, 3), 0)
    assert watch.sim_time is None  # nothing handled yet: the batch waits DRAIN_S
    assert watch.newest_sim_time() == 10.0  # truth 100, k * 0.1
    assert watch.newest_k == 100 and len(watch.report.truth) == 101
    await asyncio.sleep(2 * DRAIN_S)  # the armed drain then finds nothing more to do
    assert len(watch.report.truth) == 101 and watch.report.rejects == 0


async def test_the_launcher_counts_its_rejects_per_key_relative_to_the_fleet() -> None:
    watch = _watch(3, steps=10)
    watch.on_stamped("rallypoint/f/physics/truth", _truth(0, 2), 0)  # 2 vehicles of 3
    watch.on_stamped("rallypoint/f/leader/reference", b"not msgpack", 0)
    watch.on_health("rallypoint/f/vehicle/2/health", b"\xc1")
    assert watch.report.rejects == 3
    assert watch.report.rejects_by_key == {
        "physics/truth": 1,
        "leader/reference": 1,
        "vehicle/2/health": 1,
    }
    assert watch.report.process_stats()["rejects_by_key"] == watch.report.rejects_by_key
