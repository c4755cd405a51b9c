"""The launcher's batched truth subscription (fleet/run_watch.py ``Batched``): every sample
from the receive thread reaches the loop, in order, in few loop wake-ups."""

from __future__ import annotations

import asyncio
import threading

from rallypoint.fleet.run_watch import DRAIN_S, Batched


async def test_samples_from_another_thread_arrive_in_order_in_batches() -> None:
    loop = asyncio.get_running_loop()
    got: list[tuple[str, bytes]] = []
    on_loop: list[bool] = []

    def handle(key: str, payload: bytes) -> None:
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
    batched = Batched(asyncio.get_running_loop(), lambda _k, p: got.append(p))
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
