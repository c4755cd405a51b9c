"""Several nodes on one connection: each node's own view of a transport another opened.

K vehicle nodes packed in one OS process share one Zenoh session (and so the process's
Zenoh thread pools, one set of links to the fleet, one liveliness lease) while each keeps
its own keys, publishers, subscriptions and liveliness token. :class:`SharedTransport` is
what each node is given: it declares through the shared transport and, when its node
closes it, undeclares only what that node declared; the host that opened the shared
transport closes it after the last node (docs/runtime.md, "Hosts").

Between the nodes of one pack, a :class:`PackHub` delivers. Left to Zenoh, a put reaches
the same session's subscribers *inside* ``put``, on the publisher's thread — and a vehicle
publishes with its own lock held. Vehicle 1's step then ran vehicle 2's handler, which
completed vehicle 2's step and published, which re-entered vehicle 1 (the lock is
re-entrant) before vehicle 1 had moved on from step k: it ran step k twice, and its
neighbours saw two different estimates stamped k (counted as conflicts); on two threads
the same chain deadlocked the pack. So a pack's publishers are remote-only, and the hub
hands each put to the pack's other subscribers on the event loop, after ``put`` returns,
in the order published. A message from another process is handled on a Zenoh receive
thread; one from a pack neighbour on the event loop, beside the deadline timers and health
ticks — a thread that holds no vehicle's lock when it starts.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Self, TypeVar

import zenoh

from rallypoint.runtime.liveliness import AliveSet
from rallypoint.runtime.session import ZenohNode
from rallypoint.runtime.transport import KeyPublisher, Transport, Undeclarable

__all__ = ["PackHub", "SharedTransport"]

_U = TypeVar("_U", bound=Undeclarable)


@dataclass(eq=False)
class _LocalSub:
    """A pack node's subscription, as the hub matches and calls it."""

    hub: PackHub
    key_expr: zenoh.KeyExpr
    one_key: str | None  # the subscription's own key, handed over (as DirectSubscriber does)
    direct: Callable[[str, bytes, int], None] | None
    plain: Callable[[str, bytes], None] | None
    live: bool = True

    def call(self, key: str, payload: bytes) -> None:
        """Deliver one put (on the loop), unless this node closed since it was queued: a
        closed node's handlers would step, and publish, on undeclared publishers."""
        if not self.live:
            return
        name = self.one_key or key
        if self.direct is not None:
            self.direct(name, payload, time.monotonic_ns())
        elif self.plain is not None:
            self.plain(name, payload)

    def undeclare(self) -> None:
        """Stop receiving the pack's puts, queued ones included."""
        self.live = False
        self.hub.remove(self)


class PackHub:
    """Delivery between the nodes of one pack (module docstring): remote-only publishers on
    ``node``, and each put handed to the pack's matching subscribers on ``loop``.

    Puts come from any thread (a step runs on the receive thread that completed it), while
    subscriptions come and go on the loop: the subscriber set and its cached matches are
    one immutable pair, replaced whole, so a put reads one consistent snapshot without a
    lock.
    """

    def __init__(self, node: ZenohNode, loop: asyncio.AbstractEventLoop) -> None:
        self.node = node
        self.loop = loop
        # (subscribers, their matches per key): replaced as one, so a put on another thread
        # never caches a match against a set that has changed since it read it
        self._subs: tuple[tuple[_LocalSub, ...], dict[str, tuple[_LocalSub, ...]]] = ((), {})
        self.delivered = 0

    @property
    def subs(self) -> tuple[_LocalSub, ...]:
        """The pack's subscriptions, in the order declared."""
        return self._subs[0]

    def publisher(self, key: str, *, reliable: bool, express: bool) -> KeyPublisher:
        """A publisher whose puts reach other processes through Zenoh, and this pack's nodes
        through the hub."""
        remote = self.node.publisher(key, reliable=reliable, express=express, remote_only=True)
        return _HubPublisher(self, key, remote)

    def subscribe(
        self,
        key_expr: str,
        direct: Callable[[str, bytes, int], None] | None = None,
        plain: Callable[[str, bytes], None] | None = None,
    ) -> _LocalSub:
        """The pack's puts on ``key_expr``, to ``direct(key, payload, received_ns)`` or
        ``plain(key, payload)`` on the loop."""
        one_key = None if any(c in key_expr for c in "*$") else key_expr
        sub = _LocalSub(self, zenoh.KeyExpr(key_expr), one_key, direct, plain)
        self._subs = ((*self.subs, sub), {})
        return sub

    def remove(self, sub: _LocalSub) -> None:
        """Forget ``sub`` (idempotent)."""
        self._subs = (tuple(s for s in self.subs if s is not sub), {})

    def deliver(self, key: str, payload: bytes) -> None:
        """Queue ``payload`` for every pack subscriber whose key expression meets ``key``
        (the publisher's own node included, as Zenoh would)."""
        subs, by_key = self._subs
        matching = by_key.get(key)
        if matching is None:
            expr = zenoh.KeyExpr(key)
            matching = by_key[key] = tuple(s for s in subs if s.key_expr.intersects(expr))
        for sub in matching:
            self.delivered += 1
            self.loop.call_soon_threadsafe(sub.call, key, payload)


class _HubPublisher:
    """A pack node's publisher: Zenoh for the other processes, the hub for the pack."""

    def __init__(self, hub: PackHub, key: str, remote: KeyPublisher) -> None:
        self.hub = hub
        self.key = key
        self.remote = remote
        self.closed = False

    def put(self, payload: bytes) -> None:
        if self.closed:
            return  # as an undeclared Zenoh publisher sends nothing
        dropped = getattr(self.remote, "test_dropped", 0)
        self.remote.put(payload)
        if getattr(self.remote, "test_dropped", 0) == dropped:  # the test drop is the put's
            self.hub.deliver(self.key, payload)

    def undeclare(self) -> None:
        self.closed = True
        self.remote.undeclare()


class _Both:
    """A pack node's subscription: Zenoh's (other processes) and the hub's (the pack)."""

    def __init__(self, remote: Undeclarable, local: _LocalSub) -> None:
        self.remote = remote
        self.local = local

    def undeclare(self) -> None:
        self.local.undeclare()
        self.remote.undeclare()


class SharedTransport:
    """One node's share of ``base`` (a :class:`Transport` the host keeps open); with
    ``hub``, the node's puts and subscriptions also meet its pack's through the hub."""

    def __init__(self, base: Transport, hub: PackHub | None = None) -> None:
        self.base = base
        self.hub = hub
        self._owned: list[Undeclarable] = []
        self.closed = False

    async def __aenter__(self) -> Self:
        return self  # the host opened the connection

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare what this node declared (newest first); the connection stays open."""
        self.closed = True
        owned, self._owned = self._owned, []
        for handle in reversed(owned):
            with contextlib.suppress(Exception):
                handle.undeclare()

    def _own(self, handle: _U) -> _U:
        self._owned.append(handle)
        return handle

    def publisher(self, key: str, *, reliable: bool = True, express: bool = False) -> KeyPublisher:
        """A publisher on ``key``, this node's."""
        if self.hub is not None:
            return self._own(self.hub.publisher(key, reliable=reliable, express=express))
        return self._own(self.base.publisher(key, reliable=reliable, express=express))

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Undeclarable:
        """A subscription delivering on the running loop, this node's."""
        remote = self.base.subscribe(key_expr, on_sample)
        if self.hub is not None:
            return self._own(_Both(remote, self.hub.subscribe(key_expr, plain=on_sample)))
        return self._own(remote)

    def subscribe_direct(
        self, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> Undeclarable:
        """A subscription delivering on the receive thread (the pack's puts: on the loop),
        this node's."""
        remote = self.base.subscribe_direct(key_expr, on_sample)
        if self.hub is not None:
            return self._own(_Both(remote, self.hub.subscribe(key_expr, direct=on_sample)))
        return self._own(remote)

    def token(self, key: str) -> Undeclarable:
        """A liveliness token, this node's: it goes when this node closes."""
        return self._own(self.base.token(key))

    def alive_watcher(
        self,
        selector: str,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> AliveSet:
        """A liveliness watcher, this node's."""
        return self._own(self.base.alive_watcher(selector, on_alive=on_alive, on_lost=on_lost))
