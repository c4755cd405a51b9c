"""What every fleet process does the same way: join Zenoh, hold a liveliness token, decode
safely, get ready, wait for the launcher's start, and hear a stop.

Readiness: a process declares ``ready/<role>/<i>`` only after its subscriptions exist and
it has seen the ``alive`` token of every peer it exchanges data with — a peer's token
arriving means that peer's declarations reached us, so our first puts are not lost.
"""

from __future__ import annotations

import asyncio
import gc
import threading
import time
from collections.abc import Callable
from typing import Self, TypeVar

from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.liveliness import AliveWatcher
from rallypoint.runtime.session import ZenohNode
from rallypoint.wire.codec import RejectCounter, decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import DecodeError, Message, StartMsg, StopMsg

M = TypeVar("M", bound=Message)


class Participant:
    """One process's membership in a fleet (use as ``async with``)."""

    def __init__(
        self,
        run: RunInfo,
        role: str,
        index: int = 0,
        on_stop: Callable[[str], None] | None = None,
    ) -> None:
        self.run = run
        self.role = role
        self.index = index
        self.keys = Keys(run.fleet)
        self.rejects = RejectCounter()
        #: guards state touched from zenoh threads (direct handlers) and the loop
        self.lock = threading.RLock()
        self.node = ZenohNode(run.zenoh_settings())
        self.start_msg: StartMsg | None = None
        self.stop_msg: StopMsg | None = None
        self._started = asyncio.Event()
        self.stopped = asyncio.Event()
        self._watcher: AliveWatcher | None = None
        #: called (on the loop thread) when the launcher says stop or disappears
        self.on_stop = on_stop

    async def __aenter__(self) -> Self:
        await self.node.__aenter__()
        self.on(self.keys.start, StartMsg, self._on_start)
        self.on(self.keys.stop, StopMsg, self._on_stop)
        self._watcher = self.node.alive_watcher(self.keys.alive_all)
        self._watcher.add_listener(on_lost=self._on_lost)
        self.node.token(self.keys.alive(self.role, self.index))
        return self

    def _on_lost(self, key: str) -> None:
        # The launcher gone means nobody will stop us or read our results: stop too.
        if key == self.keys.alive("launcher") and self.on_stop is not None:
            self.on_stop("launcher lost")

    async def __aexit__(self, *exc: object) -> None:
        await self.node.__aexit__(None, None, None)

    def on(self, key_expr: str, expect: type[M], handler: Callable[[M, str, int], None]) -> None:
        """Subscribe; decode every sample as ``expect``; count and drop anything bad."""

        def deliver(key: str, payload: bytes) -> None:
            now = time.monotonic_ns()
            try:
                msg = decode(payload, expect)
                handler(msg, key, now)
            except DecodeError as err:  # bad payload, or a handler's own consistency check
                with self.lock:
                    self.rejects.add(err)

        self.node.subscribe(key_expr, deliver)

    def on_direct(
        self, key_expr: str, expect: type[M], handler: Callable[[M, str, int], None]
    ) -> None:
        """Like :meth:`on`, but decode and ``handler`` run on the zenoh receive thread.

        For the control loop's inputs: no asyncio hand-over per message. The handler must
        be thread-safe; rejects are counted under the participant's lock.
        """

        def deliver(key: str, payload: bytes, now: int) -> None:
            try:
                msg = decode(payload, expect)
                handler(msg, key, now)
            except DecodeError as err:
                with self.lock:
                    self.rejects.add(err)

        self.node.subscribe_direct(key_expr, deliver)

    def publisher(self, key: str, *, express: bool = True) -> Callable[[Message], None]:
        """A reliable (congestion BLOCK) publisher; returns ``put(msg)``.

        ``express`` (default) sends each message at once instead of batching: the control
        loop is latency-bound, and with BLOCK nothing is dropped (only express + DROP lost
        messages in our measurements).
        """
        pub = self.node.publisher(key, reliable=True, express=express)

        def put(msg: Message) -> None:
            pub.put(encode(msg))

        return put

    async def ready(self, peers: list[str], timeout: float) -> None:
        """Wait for every peer's alive token, then declare our readiness token."""
        assert self._watcher is not None
        if peers and not await self._watcher.wait_for(peers, timeout):
            missing = sorted(set(peers) - set(self._watcher.alive))
            raise TimeoutError(f"peers not seen within {timeout:g} s: {', '.join(missing[:8])}")
        self.node.token(self.keys.ready(self.role, self.index))

    async def wait_start(self, timeout: float) -> StartMsg:
        """The launcher's start message (shared epoch)."""
        await asyncio.wait_for(self._started.wait(), timeout)
        assert self.start_msg is not None
        # Everything allocated so far lives for the whole run: freezing it keeps the
        # collector's full passes (milliseconds, on the control loop's thread) short.
        gc.collect()
        gc.freeze()
        return self.start_msg

    def _on_start(self, msg: StartMsg, _key: str, _now: int) -> None:
        if self.start_msg is None:
            self.start_msg = msg
            self._started.set()

    def _on_stop(self, msg: StopMsg, _key: str, _now: int) -> None:
        self.stop_msg = msg
        self.stopped.set()
        if self.on_stop is not None:
            self.on_stop(msg.reason)

    def peer_alive(self, role: str, index: int = 0) -> str:
        """The alive-token key of a peer."""
        return self.keys.alive(role, index)
