"""Several nodes on one connection: each node's own view of a transport another opened.

K vehicle nodes packed in one OS process share one Zenoh session (and so the process's
Zenoh thread pools, one set of links to the fleet, one liveliness lease) while each keeps
its own keys, publishers, subscriptions and liveliness token. :class:`SharedTransport` is
what each node is given: it declares through the shared transport and, when its node
closes it, undeclares only what that node declared; the host that opened the shared
transport closes it after the last node (docs/runtime.md, "Hosts").
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from types import TracebackType
from typing import Self, TypeVar

from rallypoint.runtime.liveliness import AliveSet
from rallypoint.runtime.transport import KeyPublisher, Transport, Undeclarable

__all__ = ["SharedTransport"]

_U = TypeVar("_U", bound=Undeclarable)


class SharedTransport:
    """One node's share of ``base`` (a :class:`Transport` the host keeps open)."""

    def __init__(self, base: Transport) -> None:
        self.base = base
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
        return self._own(self.base.publisher(key, reliable=reliable, express=express))

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Undeclarable:
        """A subscription delivering on the running loop, this node's."""
        return self._own(self.base.subscribe(key_expr, on_sample))

    def subscribe_direct(
        self, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> Undeclarable:
        """A subscription delivering on the receive thread, this node's."""
        return self._own(self.base.subscribe_direct(key_expr, on_sample))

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
