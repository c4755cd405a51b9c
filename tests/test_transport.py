"""The Transport protocol: one behavioural contract, run on both implementations.

The same scenarios run on two real Zenoh sessions on loopback (ZenohNode, the product) and
on two endpoints of a MemoryBus (the test double), so the double cannot drift from what the
nodes rely on: wildcard matching, self-delivery, order, liveliness history and loss.
Then what only the double has: scripted drops, duplicates and delays, counted.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from rallypoint.runtime.memory_bus import MemoryBus, MemoryTransport
from rallypoint.runtime.session import ZenohNode, ZenohSettings
from rallypoint.runtime.transport import Transport

Pair = tuple[Transport, Transport]


@contextlib.asynccontextmanager
async def _zenoh_pair(settings: Callable[..., ZenohSettings]) -> AsyncIterator[Pair]:
    a_settings = settings()
    port = int(a_settings.listen[0].rsplit(":", 1)[1])
    async with ZenohNode(a_settings) as a, ZenohNode(settings(connect_ports=[port])) as b:
        yield a, b


@contextlib.asynccontextmanager
async def _memory_pair(_settings: Any) -> AsyncIterator[Pair]:
    bus = MemoryBus()
    async with bus.transport("a") as a, bus.transport("b") as b:
        yield a, b


PAIRS = {"zenoh": _zenoh_pair, "memory": _memory_pair}


async def _eventually(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = asyncio.get_running_loop().time() + timeout
    while not cond():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.005)
    return True


async def _connected(a: Transport, b: Transport, prefix: str) -> None:
    """Wait until b's subscriptions reach a (Zenoh declarations propagate asynchronously)."""
    seen = b.alive_watcher(f"{prefix}/alive/**")
    a.token(f"{prefix}/alive/a")
    assert await seen.wait_for([f"{prefix}/alive/a"], 5.0)
    await asyncio.sleep(0.05)


@pytest.mark.parametrize("kind", PAIRS)
async def test_wildcards_self_delivery_and_order(
    kind: str, zenoh_settings: Any, fleet_prefix: str
) -> None:
    async with PAIRS[kind](zenoh_settings) as (a, b):
        got_b: list[tuple[str, bytes]] = []
        got_a: list[tuple[str, bytes]] = []
        direct: list[int] = []
        b.subscribe(f"{fleet_prefix}/vehicle/*/estimate", lambda k, p: got_b.append((k, p)))
        b.subscribe_direct(f"{fleet_prefix}/**", lambda _k, _p, now: direct.append(now))
        a.subscribe(f"{fleet_prefix}/vehicle/1/estimate", lambda k, p: got_a.append((k, p)))
        await _connected(a, b, fleet_prefix)
        pub1 = a.publisher(f"{fleet_prefix}/vehicle/1/estimate")
        pub2 = a.publisher(f"{fleet_prefix}/vehicle/2/control")
        for i in range(50):
            pub1.put(bytes([i]))
            pub2.put(b"c")
        assert await _eventually(lambda: len(got_b) == 50 and len(direct) == 100)
        assert [p for _, p in got_b] == [bytes([i]) for i in range(50)]  # in order
        assert {k for k, _ in got_b} == {f"{fleet_prefix}/vehicle/1/estimate"}
        assert all(isinstance(t, int) and t > 0 for t in direct)
        assert await _eventually(lambda: len(got_a) == 50)  # a hears its own publications


@pytest.mark.parametrize("kind", PAIRS)
async def test_liveliness_history_and_loss(
    kind: str, zenoh_settings: Any, fleet_prefix: str
) -> None:
    async with PAIRS[kind](zenoh_settings) as (a, b):
        early = a.token(f"{fleet_prefix}/alive/vehicle/1")
        await asyncio.sleep(0.1)
        lost: list[str] = []
        watcher = b.alive_watcher(f"{fleet_prefix}/alive/**", on_lost=lost.append)
        late_key = f"{fleet_prefix}/alive/vehicle/2"
        a.token(late_key)
        both = [f"{fleet_prefix}/alive/vehicle/1", late_key]
        assert await watcher.wait_for(both, 5.0)  # the early one came through history
        early.undeclare()
        assert await watcher.wait_lost([both[0]], 5.0)
        assert lost == [both[0]]
        assert late_key in watcher.alive


async def test_closing_an_endpoint_drops_its_tokens_like_a_killed_process() -> None:
    bus = MemoryBus()
    async with bus.transport("watcher") as w:
        watcher = w.alive_watcher("f/alive/**")
        victim = bus.transport("victim")
        victim.token("f/alive/vehicle/3")
        assert await watcher.wait_for(["f/alive/vehicle/3"], 1.0)
        victim.close()
        assert await watcher.wait_lost(["f/alive/vehicle/3"], 1.0)


async def test_scripted_drop_duplicate_and_delay_are_counted() -> None:
    def fault(key: str, payload: bytes, to: str) -> tuple[float, ...]:
        n = payload[0]
        if n % 10 == 0:
            return ()  # drop
        if n % 10 == 1:
            return (0.0, 0.0)  # duplicate
        if n % 10 == 2:
            return (0.02,)  # delayed behind the next ones
        return (0.0,)

    bus = MemoryBus(fault=fault)
    got: list[int] = []
    async with bus.transport("rx") as rx, bus.transport("tx") as tx:
        rx.subscribe("k/**", lambda _k, p: got.append(p[0]))
        pub = tx.publisher("k/x")
        for i in range(30):
            pub.put(bytes([i]))
        await asyncio.sleep(0.1)
    assert bus.dropped == 3
    assert len(got) == 30 - 3 + 3 == bus.delivered
    assert got.count(1) == 2 and 0 not in got
    assert got.index(2) > got.index(9)  # the delayed copy was overtaken


async def test_nothing_is_delivered_inside_put_or_after_undeclare() -> None:
    bus = MemoryBus()
    got: list[bytes] = []
    async with bus.transport() as t:
        sub = t.subscribe("k", lambda _k, p: got.append(p))
        pub = t.publisher("k")
        pub.put(b"1")
        assert got == []  # queued, as on a network: a handler never runs inside put
        sub.undeclare()
        await asyncio.sleep(0.01)
        assert got == []  # in flight when undeclared: dropped


def test_a_memory_endpoint_rejects_what_zenoh_rejects() -> None:
    async def main() -> None:
        async with MemoryTransport(MemoryBus()) as t:
            t.publisher("a//b")

    with pytest.raises(Exception, match="empty chunks"):
        asyncio.run(main())
