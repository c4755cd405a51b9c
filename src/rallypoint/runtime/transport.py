"""The seam between a fleet process and the network: what a node needs, nothing more.

A node (vehicle, physics, leader, dashboard, launcher) publishes payloads on keys,
subscribes to key expressions, declares liveliness tokens and watches other processes'
tokens. :class:`Transport` is that, as a protocol with two implementations:

- :class:`rallypoint.runtime.session.ZenohNode`, one real Zenoh session (the product);
- :class:`rallypoint.runtime.memory_bus.MemoryTransport`, an endpoint of an in-process
  :class:`~rallypoint.runtime.memory_bus.MemoryBus` (a test double, in the spirit of
  httpx's ``MockTransport``: same protocol, scripted delivery and faults, no sockets).

Delivery contract both keep: samples from one publisher arrive in publication order (unless
a fault script reorders them); a :meth:`Transport.subscribe` handler runs on the asyncio
loop that declared it; a :meth:`Transport.subscribe_direct` handler runs on the transport's
receive thread (Zenoh) or the loop (memory bus) and must be thread-safe; a token's watchers
hear it appear and, when it is undeclared or its transport closes, vanish.
"""

from __future__ import annotations

from collections.abc import Callable
from types import TracebackType
from typing import Protocol, Self

from rallypoint.runtime.liveliness import AliveSet

__all__ = ["KeyPublisher", "Transport", "Undeclarable"]


class Undeclarable(Protocol):
    """Anything a transport declared that must be undeclared before it closes."""

    def undeclare(self) -> None:
        """Release the declaration (idempotent)."""


class KeyPublisher(Undeclarable, Protocol):
    """A declared publisher on one key."""

    def put(self, payload: bytes) -> None:
        """Publish ``payload`` (reliable publishers may block rather than drop)."""


class Transport(Protocol):
    """One process's connection to the fleet's key space (use as ``async with``)."""

    async def __aenter__(self) -> Self:
        """Open the connection."""

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Undeclare everything declared through it and close; never raises."""

    def close(self) -> None:
        """Undeclare everything and close. Idempotent, never raises."""

    def publisher(self, key: str, *, reliable: bool = True, express: bool = False) -> KeyPublisher:
        """Declare a publisher on ``key`` (``reliable``: block, never drop, when congested)."""

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Undeclarable:
        """Deliver every sample matching ``key_expr`` as ``on_sample(key, payload)`` on the
        running asyncio loop."""

    def subscribe_direct(
        self, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> Undeclarable:
        """Deliver ``on_sample(key, payload, received_monotonic_ns)`` on the receive thread."""

    def token(self, key: str) -> Undeclarable:
        """Declare a liveliness token at ``key``."""

    def alive_watcher(
        self,
        selector: str,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> AliveSet:
        """Watch the tokens matching ``selector`` (those already alive included)."""
