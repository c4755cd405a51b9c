"""Runtime over real Zenoh on loopback: config, sessions, bridge, liveliness, mailbox."""

from __future__ import annotations

import asyncio
import json
import signal
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from rallypoint.fleet.procs import ChildProcesses
from rallypoint.runtime.bridge import (
    call_in_loop,
    declare_publisher,
    subscribe,
    subscribe_direct,
)
from rallypoint.runtime.liveliness import AliveWatcher, declare_token
from rallypoint.runtime.mailbox import NewestMailbox
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import (
    SessionError,
    ZenohNode,
    ZenohSettings,
    build_config,
    open_session,
)

pytestmark = pytest.mark.timeout(60)


async def wait_until(predicate: Any, timeout: float, step: float = 0.002) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(step)
    return True


# ---------------------------------------------------------------- config and sessions


def test_build_config_inserts_every_setting() -> None:
    settings = ZenohSettings(
        mode="peer",
        listen=("tcp/127.0.0.1:17001",),
        connect=("tcp/127.0.0.1:17002", "tcp/127.0.0.1:17003"),
        gossip=False,
        lease_s=1.5,
        extra={"transport.link.tx.keep_alive": 3, "scouting/delay": 50},
    )
    config = build_config(settings)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17001"]
    assert json.loads(config.get_json("connect/endpoints")) == [
        "tcp/127.0.0.1:17002",
        "tcp/127.0.0.1:17003",
    ]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(config.get_json("transport/link/tx/keep_alive")) == 3
    assert json.loads(config.get_json("scouting/delay")) == 50


def test_config_file_is_loaded_then_overridden(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        """{ // a comment, JSON5
          mode: "client",
          connect: { endpoints: ["tcp/127.0.0.1:17010"] },
          transport: { link: { tx: { lease: 5000, keep_alive: 2 } } },
        }"""
    )
    config = build_config(ZenohSettings(config_file=str(path), lease_s=0.5))
    assert json.loads(config.get_json("mode")) == "peer"  # our field wins
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:17010"]
    assert json.loads(config.get_json("transport/link/tx/lease")) == 500
    assert json.loads(config.get_json("transport/link/tx/keep_alive")) == 2


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"mode": "server"}, "ZenohSettings.mode"),
        ({"lease_s": 0}, "ZenohSettings.lease_s"),
        ({"listen": "tcp/127.0.0.1:1"}, "ZenohSettings.listen"),
        ({"connect": ("127.0.0.1:7447",)}, "'127.0.0.1:7447'"),
    ],
)
def test_bad_settings_name_the_field(kwargs: dict[str, Any], needle: str) -> None:
    with pytest.raises(SessionError) as info:
        ZenohSettings(**kwargs)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_bad_extra_key_and_missing_file_are_named(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="transport/link/tx/leese"):
        build_config(ZenohSettings(extra={"transport.link.tx.leese": 1}))
    missing = tmp_path / "nope.json5"
    with pytest.raises(SessionError, match=r"nope\.json5"):
        build_config(ZenohSettings(config_file=str(missing)))


def test_occupied_listen_port_names_the_endpoint(zenoh_session: Any) -> None:
    _, port = zenoh_session()
    endpoint = loopback_endpoint(port)
    with pytest.raises(SessionError) as info:
        open_session(ZenohSettings(listen=(endpoint,)))
    message = str(info.value)
    assert endpoint in message
    assert "\n" not in message


async def test_node_closes_session_and_undeclares_on_error(zenoh_settings: Any) -> None:
    calls: list[str] = []

    class Handle:
        def __init__(self, name: str, fail: bool = False) -> None:
            self.name = name
            self.fail = fail

        def undeclare(self) -> None:
            calls.append(self.name)
            if self.fail:
                raise RuntimeError("undeclare failed")

    node = ZenohNode(zenoh_settings())
    with pytest.raises(ValueError, match="boom"):
        async with node:
            session = node.session
            node.own(Handle("first"))
            node.own(Handle("second", fail=True))
            node.publisher("rallypoint/test-node/x")
            raise ValueError("boom")
    assert calls == ["second", "first"]  # reverse order, a failing handle does not stop it
    assert session.is_closed()
    assert node.close_duration_s is not None
    with pytest.raises(SessionError, match="outside"):
        _ = node.session
    node.close()  # idempotent


async def test_node_closes_session_on_cancellation(zenoh_settings: Any) -> None:
    node = ZenohNode(zenoh_settings())
    entered = asyncio.Event()

    async def body() -> None:
        async with node:
            node.subscribe("rallypoint/test-cancel/**", lambda key, payload: None)
            entered.set()
            await asyncio.sleep(60)

    task = asyncio.create_task(body())
    await entered.wait()
    session = node.session
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert session.is_closed()


def test_session_open_close_times(zenoh_settings: Any) -> None:
    opens, closes = [], []
    for _ in range(10):
        settings = zenoh_settings()
        t0 = time.perf_counter()
        session = open_session(settings)
        t1 = time.perf_counter()
        session.close()
        t2 = time.perf_counter()
        opens.append(t1 - t0)
        closes.append(t2 - t1)
    print(
        f"\nsession open median {statistics.median(opens) * 1e3:.2f} ms, "
        f"close median {statistics.median(closes) * 1e3:.2f} ms"
    )
    assert max(opens) < 5.0 and max(closes) < 5.0


# ---------------------------------------------------------------- bridge


async def _warm_up(pub_session: zenoh.Session, prefix: str, seen: list[str]) -> None:
    """Publish probes until the subscriber has seen one (subscription propagated)."""
    warm = declare_publisher(pub_session, f"{prefix}/warm")
    try:
        ok = await wait_until(lambda: (warm.put(b"w"), bool(seen))[1], timeout=5.0, step=0.01)
        assert ok, "subscription never propagated between the two sessions"
    finally:
        warm.undeclare()


async def test_bridge_delivers_1000_messages_in_order(
    zenoh_session: Any, fleet_prefix: str
) -> None:
    loop = asyncio.get_running_loop()
    listener, port = zenoh_session()
    connector, _ = zenoh_session(connect_ports=[port])
    received: list[tuple[str, bytes]] = []
    warm: list[str] = []
    thread_ok: list[bool] = []

    def on_sample(key: str, payload: bytes) -> None:
        thread_ok.append(asyncio.get_running_loop() is loop)
        if key.endswith("/warm"):
            warm.append(key)
        else:
            received.append((key, payload))

    sub = subscribe(listener, f"{fleet_prefix}/**", loop, on_sample)
    await _warm_up(connector, fleet_prefix, warm)
    pub = declare_publisher(connector, f"{fleet_prefix}/vehicle/0/estimate")
    for i in range(1000):
        pub.put(i.to_bytes(4, "little"))
    assert await wait_until(lambda: len(received) >= 1000, timeout=10.0)
    await asyncio.sleep(0.05)  # nothing extra may trail in
    assert [int.from_bytes(p, "little") for _, p in received] == list(range(1000))
    assert {k for k, _ in received} == {f"{fleet_prefix}/vehicle/0/estimate"}
    assert all(thread_ok)  # every handler ran on the loop thread
    assert pub.sent == 1000 and sub.dropped == 0
    pub.undeclare()
    sub.undeclare()


async def test_a_direct_subscriber_hands_over_each_sample_s_own_key(
    zenoh_session: Any, fleet_prefix: str
) -> None:
    # One key: the subscription's string, made once; a wildcard: the sample's, per sample.
    listener, port = zenoh_session()
    connector, _ = zenoh_session(connect_ports=[port])
    one: list[tuple[str, bytes]] = []
    many: list[tuple[str, bytes]] = []
    warm: list[str] = []

    def on_many(key: str, payload: bytes, _now: int) -> None:
        (warm if key.endswith("/warm") else many).append((key, payload))

    key = f"{fleet_prefix}/vehicle/1/estimate"
    subs = [
        subscribe_direct(listener, key, lambda k, p, _n: one.append((k, p))),
        subscribe_direct(listener, f"{fleet_prefix}/**", on_many),
    ]
    await _warm_up(connector, fleet_prefix, warm)
    pubs = [declare_publisher(connector, f"{fleet_prefix}/vehicle/{i}/estimate") for i in (1, 2)]
    for i, pub in enumerate(pubs):
        pub.put(bytes([i]))
    assert await wait_until(lambda: len(many) >= 2 and len(one) >= 1, timeout=5.0)
    await asyncio.sleep(0.05)
    assert one == [(key, b"\x00")]
    assert sorted(many) == [(key, b"\x00"), (f"{fleet_prefix}/vehicle/2/estimate", b"\x01")]
    for handle in (*pubs, *subs):
        handle.undeclare()


async def test_bridge_one_way_latency_in_process(zenoh_session: Any, fleet_prefix: str) -> None:
    loop = asyncio.get_running_loop()
    listener, port = zenoh_session()
    connector, _ = zenoh_session(connect_ports=[port])
    latencies: list[int] = []
    warm: list[str] = []

    def on_sample(key: str, payload: bytes) -> None:
        if key.endswith("/warm"):
            warm.append(key)
        else:
            latencies.append(time.perf_counter_ns() - int.from_bytes(payload, "little"))

    sub = subscribe(listener, f"{fleet_prefix}/**", loop, on_sample)
    await _warm_up(connector, fleet_prefix, warm)
    pub = declare_publisher(connector, f"{fleet_prefix}/lat")
    for i in range(300):
        pub.put(time.perf_counter_ns().to_bytes(8, "little"))
        assert await wait_until(lambda n=i: len(latencies) > n, timeout=2.0, step=0)
    us = sorted(x / 1e3 for x in latencies)
    print(
        f"\nbridge one-way latency p50 {us[len(us) // 2]:.0f} µs, "
        f"p99 {us[int(len(us) * 0.99)]:.0f} µs, max {us[-1]:.0f} µs"
    )
    assert len(latencies) == 300
    sub.undeclare()
    pub.undeclare()


async def test_bridge_swallows_closed_loop(zenoh_session: Any, fleet_prefix: str) -> None:
    dead_loop = asyncio.new_event_loop()
    dead_loop.close()
    assert call_in_loop(dead_loop, print, "never") is False
    listener, port = zenoh_session()
    connector, _ = zenoh_session(connect_ports=[port])
    calls: list[bytes] = []
    sub = subscribe(listener, f"{fleet_prefix}/**", dead_loop, lambda k, p: calls.append(p))
    pub = declare_publisher(connector, f"{fleet_prefix}/x")
    assert await wait_until(lambda: (pub.put(b"x"), sub.dropped >= 3)[1], timeout=5.0, step=0.01)
    assert calls == [] and sub.received == sub.dropped
    sub.undeclare()
    pub.undeclare()


async def test_gossip_meshes_peers_that_only_know_the_seed(
    zenoh_session: Any, fleet_prefix: str
) -> None:
    seed, seed_port = zenoh_session()
    t0 = time.perf_counter()
    b, _ = zenoh_session(connect_ports=[seed_port])
    c, _ = zenoh_session(connect_ports=[seed_port])
    c_zid = str(c.info.zid())
    meshed = await wait_until(lambda: c_zid in {str(z) for z in b.info.peers_zid()}, timeout=10.0)
    mesh_s = time.perf_counter() - t0
    print(f"\ngossip time-to-mesh (3 peers) {mesh_s * 1e3:.1f} ms")
    assert meshed, "b never connected directly to c"
    # Data now flows b -> c even if the seed goes away.
    seed.close()
    loop = asyncio.get_running_loop()
    got: list[bytes] = []
    sub = subscribe(c, f"{fleet_prefix}/**", loop, lambda k, p: got.append(p))
    pub = declare_publisher(b, f"{fleet_prefix}/b")
    assert await wait_until(lambda: (pub.put(b"hi"), bool(got))[1], timeout=5.0, step=0.01)
    assert got[0] == b"hi"
    sub.undeclare()
    pub.undeclare()


# ---------------------------------------------------------------- liveliness


async def test_watcher_sees_existing_and_undeclared_tokens(
    zenoh_session: Any, fleet_prefix: str
) -> None:
    a, port = zenoh_session()
    b, _ = zenoh_session(connect_ports=[port])
    key0, key1 = f"{fleet_prefix}/alive/vehicle/0", f"{fleet_prefix}/alive/vehicle/1"
    token0 = declare_token(a, key0)  # declared before the watcher: seen through history
    lost: list[str] = []
    watcher = AliveWatcher(
        b, f"{fleet_prefix}/alive/**", asyncio.get_running_loop(), on_lost=lost.append
    )
    assert await watcher.wait_for([key0], timeout=5.0)
    token1 = declare_token(a, key1)
    assert await watcher.wait_for(2, timeout=5.0)
    assert watcher.alive == {key0, key1}
    token0.undeclare()
    assert await watcher.wait_lost([key0], timeout=5.0)
    assert lost == [key0] and watcher.alive == {key1}
    assert await watcher.wait_for([key0], timeout=0.05) is False
    token1.undeclare()
    watcher.undeclare()


CHILD = """
import sys, time
from rallypoint.runtime.liveliness import declare_token
from rallypoint.runtime.session import ZenohSettings, open_session
listen, connect, key = sys.argv[1:4]
session = open_session(ZenohSettings(listen=(listen,), connect=(connect,)))
token = declare_token(session, key)
print("ready", flush=True)
time.sleep(120)
"""


async def test_sigkilled_child_token_vanishes(
    zenoh_session: Any, fleet_prefix: str, tmp_path: Path
) -> None:
    watcher_session, port = zenoh_session()
    key = f"{fleet_prefix}/alive/vehicle/7"
    lost_at: list[int] = []
    watcher = AliveWatcher(
        watcher_session,
        f"{fleet_prefix}/alive/**",
        asyncio.get_running_loop(),
        on_lost=lambda k: lost_at.append(time.monotonic_ns()),
    )
    argv = [
        sys.executable,
        "-c",
        CHILD,
        loopback_endpoint(free_tcp_port()),
        loopback_endpoint(port),
        key,
    ]
    with ChildProcesses(grace_s=1.0) as kids:
        child = kids.spawn(argv, tmp_path / "child.log")
        appeared = await watcher.wait_for([key], timeout=20.0)
        assert appeared, (tmp_path / "child.log").read_text()
        killed_at = time.monotonic_ns()
        child.send_signal(signal.SIGKILL)
        assert await watcher.wait_lost([key], timeout=5.0)
        delay_ms = (lost_at[0] - killed_at) / 1e6
        print(f"\nliveliness loss seen {delay_ms:.1f} ms after SIGKILL")
        assert child.wait(timeout=5.0) == -signal.SIGKILL
    assert watcher.alive == set()
    watcher.undeclare()


async def test_hung_child_token_vanishes_after_its_lease(
    zenoh_session: Any, fleet_prefix: str, tmp_path: Path
) -> None:
    watcher_session, port = zenoh_session()
    key = f"{fleet_prefix}/alive/vehicle/8"
    watcher = AliveWatcher(watcher_session, f"{fleet_prefix}/alive/**", asyncio.get_running_loop())
    argv = [
        sys.executable,
        "-c",
        CHILD,
        loopback_endpoint(free_tcp_port()),
        loopback_endpoint(port),
        key,
    ]
    with ChildProcesses(grace_s=1.0) as kids:
        child = kids.spawn(argv, tmp_path / "child.log")
        assert await watcher.wait_for([key], timeout=20.0), (tmp_path / "child.log").read_text()
        stopped_at = time.monotonic_ns()
        child.send_signal(signal.SIGSTOP)  # hung: its TCP link stays open
        try:
            assert await watcher.wait_lost([key], timeout=10.0)
            delay_s = (watcher.lost_at_ns[key] - stopped_at) / 1e9
            print(f"\nliveliness loss seen {delay_s * 1e3:.0f} ms after SIGSTOP (lease 1 s)")
            # The child's lease is the default 1 s; it cannot be noticed much before that.
            assert 0.5 < delay_s < 5.0
        finally:
            child.send_signal(signal.SIGKILL)


# ---------------------------------------------------------------- mailbox


def test_mailbox_exact_stamp_survives_newer_arrival() -> None:
    box: NewestMailbox[str] = NewestMailbox(depth=3)
    assert box.put(1, 5, "k5", received_ns=100)
    assert box.put(1, 6, "k6", received_ns=200)
    assert box.get(1, 5) == "k5"
    assert box.get(1, 6) == "k6"
    assert box.get(1, 7) is None
    newest = box.newest(1)
    assert newest is not None and (newest.k, newest.value) == (6, "k6")
    box.put(1, 7, "k7")
    box.put(1, 8, "k8")
    assert box.get(1, 5) is None  # evicted: depth 3 keeps 6, 7, 8
    assert box.get(2, 5) is None and box.newest(2) is None


def test_mailbox_take_is_hold_last() -> None:
    box: NewestMailbox[float] = NewestMailbox()
    box.put("n", 3, 3.0, received_ns=1_000)
    box.put("n", 5, 5.0, received_ns=2_000)
    exact = box.take("n", 5, now_ns=2_500)
    assert exact is not None and exact.value == 5.0
    held = box.take("n", 4, now_ns=4_000)  # never a value from the future (k=5)
    assert held is not None and held.k == 3
    assert box.take("n", 2) is None
    c = box.counters("n")
    assert (c.used, c.used_stale) == (2, 1)


def test_mailbox_use_is_need_then_take() -> None:
    # A step's one call per input (vehicle_node._step) against the two it replaced, on twin
    # mailboxes fed the same random arrivals: the same values and every counter the same.
    import random

    rng = random.Random(7)
    one: NewestMailbox[float] = NewestMailbox(depth=4)
    two: NewestMailbox[float] = NewestMailbox(depth=4)
    for k in range(400):
        for _ in range(rng.choice((0, 1, 1, 2))):  # lost, on time, duplicated
            s = k - rng.choice((0, 0, 0, 1, 3))  # and sometimes late
            for box in (one, two):
                box.put("n", s, float(s), received_ns=10 * k)
        now = 10 * k + 5
        used = one.use("n", k, now)
        two.need("n", k)
        taken = two.take("n", k, now)
        assert used == taken
    assert one.counters("n") == two.counters("n")
    assert one.counters("n").missing > 0 and one.counters("n").used_stale > 0


def test_mailbox_counts_duplicates_and_out_of_order() -> None:
    box: NewestMailbox[int] = NewestMailbox(depth=4)
    for k in (1, 3, 2, 3, 0):
        box.put("j", k, k)
    c = box.counters("j")
    assert (c.received, c.duplicates, c.out_of_order) == (5, 1, 2)
    assert box.newest_k("j") == 3
    assert [box.get("j", k) for k in range(4)] == [0, 1, 2, 3]
    box.put("j", 4, 4)
    assert box.get("j", 0) is None  # the oldest stamp was evicted, not the newest


async def test_mailbox_wait_for_success_timeout_late() -> None:
    box: NewestMailbox[str] = NewestMailbox()
    loop = asyncio.get_running_loop()
    box.put("a", 10, "a10")
    assert await box.wait_for(["a"], 10, timeout=0)  # already there
    loop.call_later(0.02, box.put, "a", 11, "a11")
    loop.call_later(0.03, box.put, "b", 12, "b12")  # >= k satisfies
    t0 = time.perf_counter()
    assert await box.wait_for(["a", "b"], 11, timeout=2.0)
    assert 0.02 <= time.perf_counter() - t0 < 1.0
    assert await box.wait_for(["a", "b"], 12, timeout=0.02) is False
    assert (box.counters("a").missing, box.counters("b").missing) == (1, 0)
    box.put("a", 12, "a12")  # the value the timed-out step wanted
    box.put("a", 13, "a13")
    assert (box.counters("a").late, box.counters("b").late) == (1, 0)
    assert box.counters("a").as_dict()["received"] == 4


async def test_mailbox_concurrent_waiters() -> None:
    box: NewestMailbox[int] = NewestMailbox()
    first = asyncio.create_task(box.wait_for([1], 1, timeout=2.0))
    second = asyncio.create_task(box.wait_for([1, 2], 2, timeout=2.0))
    await asyncio.sleep(0)
    box.put(1, 1, 0)
    assert await first
    assert not second.done()
    box.put(1, 2, 0)
    box.put(2, 2, 0)
    assert await second
