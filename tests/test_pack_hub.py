"""A pack's nodes hear each other through its hub, never inside the publisher's ``put``.

Left to Zenoh, a put reaches the same session's subscribers inside ``put`` on the
publisher's thread: a vehicle publishing under its lock then ran its pack neighbour's step,
which re-entered the first vehicle (runtime/shared_transport.py). On a real session here.
"""

from __future__ import annotations

import asyncio
import threading

from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohNode, ZenohSettings
from rallypoint.runtime.shared_transport import PackHub, SharedTransport


def _settings() -> ZenohSettings:
    port = free_tcp_port()
    return ZenohSettings(listen=(loopback_endpoint(port),), multicast_scouting=False)


def test_a_put_reaches_the_packs_other_node_once_after_put_returns_on_the_loop() -> None:
    async def main() -> tuple[list[tuple[str, bytes, bool, bool]], int, int]:
        heard: list[tuple[str, bytes, bool, bool]] = []
        in_put = threading.Event()
        async with ZenohNode(_settings()) as node:
            hub = PackHub(node, asyncio.get_running_loop())
            a, b = SharedTransport(node, hub), SharedTransport(node, hub)
            loop_thread = threading.get_ident()

            def on_b(key: str, payload: bytes, now: int) -> None:
                heard.append((key, payload, in_put.is_set(), threading.get_ident() == loop_thread))

            b.subscribe_direct("fleet/vehicle/1/estimate", on_b)
            wild: list[str] = []
            b.subscribe("fleet/vehicle/*/estimate", lambda key, _p: wild.append(key))
            pub = a.publisher("fleet/vehicle/1/estimate")
            other = a.publisher("fleet/vehicle/2/control")
            in_put.set()
            pub.put(b"k=1")
            other.put(b"not for b")
            in_put.clear()
            assert heard == []  # nothing ran inside put
            for _ in range(50):
                await asyncio.sleep(0.01)
            a.close()
            pub_after = hub.delivered
            b.close()
            return heard, len(wild), pub_after

    heard, wild, delivered = asyncio.run(main())
    # once (Zenoh's own local delivery is off for a pack's publishers), on the loop, later
    assert heard == [("fleet/vehicle/1/estimate", b"k=1", False, True)]
    assert wild == 1 and delivered == 2


def test_a_closed_node_hears_nothing_more_from_its_pack() -> None:
    async def main() -> int:
        got: list[bytes] = []
        async with ZenohNode(_settings()) as node:
            hub = PackHub(node, asyncio.get_running_loop())
            a, b = SharedTransport(node, hub), SharedTransport(node, hub)
            b.subscribe_direct("fleet/x", lambda _k, p, _n: got.append(p))
            b.close()
            a.publisher("fleet/x").put(b"late")
            await asyncio.sleep(0.05)
            a.close()
        return len(got) + len(hub.subs)

    assert asyncio.run(main()) == 0


def test_a_put_queued_for_a_node_that_then_closes_is_never_handed_to_it() -> None:
    async def main() -> tuple[int, int]:
        got: list[bytes] = []
        async with ZenohNode(_settings()) as node:
            hub = PackHub(node, asyncio.get_running_loop())
            a, b = SharedTransport(node, hub), SharedTransport(node, hub)
            b.subscribe_direct("fleet/x", lambda _k, p, _n: got.append(p))
            pub = a.publisher("fleet/x")
            pub.put(b"queued")  # queued on the loop, not yet run
            b.close()
            await asyncio.sleep(0.05)
            pub.undeclare()
            pub.put(b"after undeclare")
            queued = hub.delivered
            a.close()
        return len(got), queued

    assert asyncio.run(main()) == (0, 1)


def test_puts_from_other_threads_reach_the_pack_in_order_on_the_loop() -> None:
    # A step runs on the receive thread that completed it: its puts come from there.
    async def main() -> tuple[list[bytes], set[bool]]:
        got: list[bytes] = []
        on_loop: set[bool] = set()
        async with ZenohNode(_settings()) as node:
            loop = asyncio.get_running_loop()
            hub = PackHub(node, loop)
            a, b = SharedTransport(node, hub), SharedTransport(node, hub)
            loop_thread = threading.get_ident()

            def on_b(_key: str, payload: bytes, _now: int) -> None:
                got.append(payload)
                on_loop.add(threading.get_ident() == loop_thread)

            b.subscribe_direct("fleet/vehicle/3/estimate", on_b)
            pub = a.publisher("fleet/vehicle/3/estimate")
            sender = threading.Thread(target=lambda: [pub.put(b"%d" % k) for k in range(200)])
            sender.start()
            await asyncio.to_thread(sender.join)
            for _ in range(100):
                if len(got) == 200:
                    break
                await asyncio.sleep(0.01)
            a.close()
            b.close()
        return got, on_loop

    got, on_loop = asyncio.run(main())
    assert got == [b"%d" % k for k in range(200)] and on_loop == {True}
