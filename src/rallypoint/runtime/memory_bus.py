"""An in-process key space: a test double for Zenoh behind the :class:`Transport` protocol.

:class:`MemoryBus` is one fleet's network inside one asyncio loop; each process-to-be gets
its own :class:`MemoryTransport` endpoint (``bus.transport("vehicle-3")``). Nodes run on it
unchanged — the same :class:`~rallypoint.runtime.participant.Participant`, codec and step
code as over Zenoh — so their logic can be tested in one process, under a fake or a fast
clock, without sockets or subprocesses.

Semantics kept from Zenoh (and relied on by the nodes):

- key expressions match with Zenoh's own ``KeyExpr.intersects`` (wildcards ``*``, ``**``);
- a publication reaches every matching subscriber of every endpoint, the publisher's own
  endpoint included, in publication order;
- delivery is never synchronous inside ``put``: it is queued on the loop, as a network
  would. (A synchronous call would re-enter a node's step while it holds its own lock.)
- liveliness: a watcher sees the tokens already alive when it is declared (Zenoh's
  ``history=True``), then every appearance and disappearance; closing an endpoint drops its
  tokens, as a killed process's link does.

Scripted faults: ``MemoryBus(fault=...)`` is called for each (publication, subscriber)
pair with the key, the payload and the subscriber's endpoint name, and returns the delays
(seconds) of the copies to deliver: ``()`` drops it, ``(0.0,)`` delivers it normally,
``(0.0, 0.0)`` duplicates it, a larger delay reorders it behind later samples.
``delivered`` and ``dropped`` count what happened.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import zenoh

from rallypoint.runtime.liveliness import AliveSet

__all__ = ["Fault", "MemoryBus", "MemoryTransport"]

#: (key, payload, receiving endpoint's name) -> delays of the copies to deliver
Fault = Callable[[str, bytes, str], Sequence[float]]


class _Declared:
    """A declaration that removes itself from the bus when undeclared."""

    def __init__(self, release: Callable[[], None]) -> None:
        self._release: Callable[[], None] | None = release

    def undeclare(self) -> None:
        if self._release is not None:
            release, self._release = self._release, None
            release()


@dataclass(eq=False)
class _Subscription:
    endpoint: MemoryTransport
    key_expr: zenoh.KeyExpr
    on_sample: Callable[[str, bytes], None] | None = None
    on_direct: Callable[[str, bytes, int], None] | None = None
    live: bool = True  # False once undeclared: copies still in flight are not delivered


class _Publisher(_Declared):
    def __init__(self, bus: MemoryBus, key: str, release: Callable[[], None]) -> None:
        super().__init__(release)
        self._bus = bus
        self.key = key
        self.sent = 0

    def put(self, payload: bytes) -> None:
        if self._release is None:
            return  # undeclared (its endpoint closed: a dead process sends nothing)
        self._bus.publish(self.key, bytes(payload))
        self.sent += 1


class MemoryBus:
    """One fleet's in-process network (all endpoints share the running loop)."""

    def __init__(self, *, fault: Fault | None = None) -> None:
        self.fault = fault
        self.delivered = 0
        self.dropped = 0
        self._subs: list[_Subscription] = []
        self._tokens: dict[str, int] = {}  # key -> number of live declarations
        self._watchers: list[tuple[zenoh.KeyExpr, AliveSet]] = []
        #: key -> the subscriptions it reaches, in declaration order (cleared on any change)
        self._routes: dict[str, list[_Subscription]] = {}

    def transport(self, name: str = "") -> MemoryTransport:
        """A new endpoint (one per simulated process); ``name`` is what ``fault`` sees."""
        return MemoryTransport(self, name)

    # --- matching -----------------------------------------------------------------------

    def _route(self, key: str) -> list[_Subscription]:
        """The subscriptions ``key`` reaches: matched once per key while nobody subscribes
        or leaves (matching every subscription per publication was most of an in-process
        fleet's time, cProfile)."""
        subs = self._routes.get(key)
        if subs is None:
            kx = zenoh.KeyExpr(key)
            subs = self._routes[key] = [s for s in self._subs if s.key_expr.intersects(kx)]
        return subs

    # --- data ---------------------------------------------------------------------------

    def publish(self, key: str, payload: bytes) -> None:
        """Queue ``payload`` for every subscriber whose key expression matches ``key``."""
        loop = asyncio.get_running_loop()
        for sub in self._route(key):
            delays: Sequence[float] = (0.0,)
            if self.fault is not None:
                delays = self.fault(key, payload, sub.endpoint.name)
            if not delays:
                self.dropped += 1
            for delay in delays:
                if delay <= 0.0:
                    loop.call_soon(self._deliver, sub, key, payload)
                else:
                    loop.call_later(delay, self._deliver, sub, key, payload)

    def _deliver(self, sub: _Subscription, key: str, payload: bytes) -> None:
        if not sub.live:  # undeclared (or its endpoint closed) while in flight
            return
        self.delivered += 1
        if sub.on_direct is not None:
            sub.on_direct(key, payload, time.monotonic_ns())
        elif sub.on_sample is not None:
            sub.on_sample(key, payload)

    def _add(self, sub: _Subscription) -> _Declared:
        self._subs.append(sub)
        self._routes = {}
        return _Declared(lambda: self._remove(sub))

    def _remove(self, sub: _Subscription) -> None:
        sub.live = False
        self._subs.remove(sub)
        self._routes = {}

    # --- liveliness ---------------------------------------------------------------------

    def _declare_token(self, key: str) -> _Declared:
        zenoh.KeyExpr(key)  # reject what Zenoh would reject
        self._tokens[key] = self._tokens.get(key, 0) + 1
        if self._tokens[key] == 1:
            self._announce(key, alive=True)

        def release() -> None:
            self._tokens[key] -= 1
            if self._tokens[key] == 0:
                del self._tokens[key]
                self._announce(key, alive=False)

        return _Declared(release)

    def _announce(self, key: str, *, alive: bool) -> None:
        loop = asyncio.get_running_loop()
        for expr, watcher in list(self._watchers):
            if expr.intersects(zenoh.KeyExpr(key)):
                loop.call_soon(watcher.apply, key, alive)

    def _watch(self, watcher: AliveSet) -> None:
        expr = zenoh.KeyExpr(watcher.selector)
        entry = (expr, watcher)
        self._watchers.append(entry)
        loop = asyncio.get_running_loop()
        for key in list(self._tokens):  # history: the tokens already alive
            if expr.intersects(zenoh.KeyExpr(key)):
                loop.call_soon(watcher.apply, key, True)

        def release() -> None:
            if entry in self._watchers:
                self._watchers.remove(entry)

        watcher._undeclare = release


class MemoryTransport:
    """One endpoint of a :class:`MemoryBus`: a :class:`~rallypoint.runtime.transport.Transport`."""

    def __init__(self, bus: MemoryBus, name: str = "") -> None:
        self.bus = bus
        self.name = name
        self.closed = False
        self._owned: list[_Declared] = []

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything this endpoint declared (its tokens vanish for watchers)."""
        owned, self._owned = self._owned, []
        for handle in reversed(owned):
            handle.undeclare()
        self.closed = True

    def _own(self, handle: _Declared) -> _Declared:
        self._owned.append(handle)
        return handle

    def publisher(self, key: str, *, reliable: bool = True, express: bool = False) -> _Publisher:
        """A publisher on ``key`` (reliability and batching have no meaning in memory)."""
        zenoh.KeyExpr(key)
        pub = _Publisher(self.bus, key, lambda: None)
        self._own(pub)
        return pub

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> _Declared:
        """``on_sample(key, payload)`` on the loop for every matching publication."""
        sub = _Subscription(self, zenoh.KeyExpr(key_expr), on_sample=on_sample)
        return self._own(self.bus._add(sub))

    def subscribe_direct(
        self, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> _Declared:
        """Like :meth:`subscribe` with a receive timestamp (the loop is the receive thread)."""
        sub = _Subscription(self, zenoh.KeyExpr(key_expr), on_direct=on_sample)
        return self._own(self.bus._add(sub))

    def token(self, key: str) -> _Declared:
        """A liveliness token at ``key``, alive until undeclared or this endpoint closes."""
        return self._own(self.bus._declare_token(key))

    def alive_watcher(
        self,
        selector: str,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> AliveSet:
        """Watch the tokens matching ``selector``, those already alive included."""
        watcher = AliveSet(selector, asyncio.get_running_loop(), on_alive=on_alive, on_lost=on_lost)
        self.bus._watch(watcher)
        self._own(_Declared(watcher.undeclare))
        return watcher
