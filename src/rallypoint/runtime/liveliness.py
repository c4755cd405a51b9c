"""Liveliness tokens and a watcher of which processes are alive.

Each process declares a token at ``<prefix>/alive/<role>/<i>``; the launcher, the
dashboard and vehicles watch them. A killed process's token disappears within a few
milliseconds (its TCP link closes); a hung one only after its transport lease
(``ZenohSettings.lease_s``). The watcher's subscriber uses ``history=True`` so tokens
that were already alive when it was declared are reported too.

:class:`AliveSet` is the part that does not depend on Zenoh (the set, its waits and
callbacks), fed by whatever transport watches the tokens: :class:`AliveWatcher` by a Zenoh
liveliness subscriber, :class:`rallypoint.runtime.memory_bus.MemoryBus` by its own tokens.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from rallypoint.runtime.bridge import call_in_loop, zenoh_callback

__all__ = ["AliveSet", "AliveWatcher", "declare_token"]


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare a liveliness token at ``key``; it vanishes when undeclared or the session dies."""
    return session.liveliness().declare_token(key)


class AliveSet:
    """The set of alive liveliness keys matching ``selector``, fed through :meth:`apply`.

    State is only touched on ``loop``'s thread. ``on_alive(key)`` / ``on_lost(key)`` run
    there too, after the set is updated. ``alive_since_ns`` / ``lost_at_ns`` record
    ``time.monotonic_ns()`` at the moment the loop processed the change.
    """

    def __init__(
        self,
        selector: str,
        loop: asyncio.AbstractEventLoop,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> None:
        self.selector = selector
        self.alive: set[str] = set()
        self.alive_since_ns: dict[str, int] = {}
        self.lost_at_ns: dict[str, int] = {}
        self._loop = loop
        self._on_alive: list[Callable[[str], None]] = [on_alive] if on_alive else []
        self._on_lost: list[Callable[[str], None]] = [on_lost] if on_lost else []
        self._changed = asyncio.Event()
        self._undeclare: Callable[[], None] | None = None

    def add_listener(
        self,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> None:
        """Add callbacks run on the loop thread when a key appears / disappears."""
        if on_alive is not None:
            self._on_alive.append(on_alive)
        if on_lost is not None:
            self._on_lost.append(on_lost)

    def apply(self, key: str, alive: bool) -> None:
        """On the loop thread: the token at ``key`` appeared (``alive``) or vanished."""
        now = time.monotonic_ns()
        if alive:
            if key in self.alive:
                return
            self.alive.add(key)
            self.alive_since_ns[key] = now
            self.lost_at_ns.pop(key, None)
            callbacks = self._on_alive
        else:
            if key not in self.alive:
                return
            self.alive.discard(key)
            self.lost_at_ns[key] = now
            callbacks = self._on_lost
        self._changed.set()
        for callback in callbacks:
            callback(key)

    async def _wait(self, done: Callable[[], bool], timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not done():
            self._changed.clear()
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return False
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except TimeoutError:
                return done()
        return True

    async def wait_for(self, keys: Iterable[str] | int, timeout: float | None) -> bool:
        """Wait until all ``keys`` are alive, or (int) at least that many keys are.

        Returns ``False`` if ``timeout`` seconds pass first.
        """
        if isinstance(keys, int):
            count = keys
            return await self._wait(lambda: len(self.alive) >= count, timeout)
        wanted = set(keys)
        return await self._wait(lambda: wanted <= self.alive, timeout)

    async def wait_lost(self, keys: Iterable[str], timeout: float | None) -> bool:
        """Wait until none of ``keys`` is alive; ``False`` if ``timeout`` passes first."""
        wanted = set(keys)
        return await self._wait(lambda: not (wanted & self.alive), timeout)

    def undeclare(self) -> None:
        """Stop watching. Safe to call twice or after the transport closed."""
        if self._undeclare is not None:
            self._undeclare()


class AliveWatcher(AliveSet):
    """An :class:`AliveSet` fed by a Zenoh liveliness subscriber on ``session``."""

    def __init__(
        self,
        session: zenoh.Session,
        selector: str,
        loop: asyncio.AbstractEventLoop,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__(selector, loop, on_alive=on_alive, on_lost=on_lost)
        # Any: zenoh's stubs leave undeclare() untyped, which mypy strict rejects.
        sub: Any = session.liveliness().declare_subscriber(
            selector, zenoh_callback(self._on_zenoh_thread), history=True
        )
        self._undeclare = sub.undeclare

    def _on_zenoh_thread(self, sample: zenoh.Sample) -> None:
        call_in_loop(
            self._loop, self.apply, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
        )
