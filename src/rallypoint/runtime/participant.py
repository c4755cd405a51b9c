"""What every fleet process does the same way: join Zenoh, hold a liveliness token, decode
safely, get ready, wait for the launcher's start, and hear a stop.

Readiness: a process declares ``ready/<role>/<i>`` only after its subscriptions exist and
it has seen the ``alive`` token of every peer it exchanges data with — a peer's token
arriving means that peer's declarations reached us, so our first puts are not lost.

The network is a :class:`~rallypoint.runtime.transport.Transport`: a Zenoh session built
from the run's settings unless the caller passes another (the in-memory bus in tests).

Failures are loud: a payload that does not decode (or that a handler rejects with a
:class:`DecodeError`) is counted and dropped — the wire is untrusted — but any other
exception inside a handler is a bug: its traceback is printed once, it is counted in
``handler_errors``, and the process stops with reason ``error: ...`` (exit code 1).
"""

from __future__ import annotations

import asyncio
import gc
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Self, TypeVar

from rallypoint.runtime.bridge import call_in_loop
from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.liveliness import AliveSet
from rallypoint.runtime.session import ZenohNode
from rallypoint.runtime.transport import KeyPublisher, Transport
from rallypoint.wire.codec import RejectCounter, decode, encode
from rallypoint.wire.fast import encode_fast
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import DecodeError, Message, StartMsg, StopMsg

__all__ = [
    "ERROR_PREFIX",
    "EXIT_LAUNCHER_LOST",
    "LAUNCHER_LOST",
    "Participant",
    "exit_code_for",
    "fast_encode",
    "first_done",
    "lockstep_linger",
    "lockstep_watch",
]

#: the reason a process stops when one of its handlers raised (exit code 1)
ERROR_PREFIX = "error: "
#: the reason a process stops when the launcher's liveliness token went (exit code 75)
LAUNCHER_LOST = "launcher lost"
#: the exit code of a process that lost its launcher: not a failure of its own (EX_TEMPFAIL)
EXIT_LAUNCHER_LOST = 75


def fast_encode(msg: Message) -> bytes:
    """A message's fast record (:mod:`rallypoint.wire.fast`) if it has one, else its general
    codec payload: the encoder of the per-step publishers."""
    payload = encode_fast(msg)
    return payload if payload is not None else encode(msg)


def exit_code_for(reason: str | None) -> int:
    """A stopped process's exit code from why it stopped.

    0 the launcher said stop; 1 a handler raised; 75 the launcher was lost (its token
    went: it died, or its links timed out while a loaded host starved it or us — not a
    failure of this process, and the launcher's supervisor reads it so); 130 a signal
    (``SIGINT``, ``SIGTERM``) or no reason at all.
    """
    if reason is None:
        return 130
    if reason == LAUNCHER_LOST:
        return EXIT_LAUNCHER_LOST
    if reason.startswith(ERROR_PREFIX):
        return 1
    return 130 if reason.startswith("SIG") else 0


M = TypeVar("M", bound=Message)


class Participant:
    """One process's membership in a fleet (use as ``async with``)."""

    def __init__(
        self,
        run: RunInfo,
        role: str,
        index: int = 0,
        on_stop: Callable[[str], None] | None = None,
        transport: Transport | None = None,
    ) -> None:
        self.run = run
        self.role = role
        self.index = index
        self.keys = Keys(run.fleet)
        self.rejects = RejectCounter()
        #: exceptions raised inside handlers (each one stops the process)
        self.handler_errors = 0
        #: guards state touched from zenoh threads (direct handlers) and the loop
        self.lock = threading.RLock()
        self.node: Transport = (
            transport if transport is not None else ZenohNode(run.zenoh_settings())
        )
        self.start_msg: StartMsg | None = None
        self._started = asyncio.Event()
        self.stopped = asyncio.Event()
        self._watcher: AliveSet | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._recent: list[tuple[KeyPublisher, deque[bytes]]] = []
        #: payloads re-published by :meth:`resend_recent`
        self.resent = 0
        #: called (on the loop thread) when the launcher says stop or disappears
        self.on_stop = on_stop

    async def __aenter__(self) -> Self:
        self._loop = asyncio.get_running_loop()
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
            self.on_stop(LAUNCHER_LOST)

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
                    self.rejects.add(err, key)
            except Exception as exc:
                self._handler_failed(key, exc)

        self.node.subscribe(key_expr, deliver)

    def on_direct(
        self, key_expr: str, expect: type[M], handler: Callable[[M, str, int], None]
    ) -> None:
        """Like :meth:`on`, but decode and ``handler`` run on the zenoh receive thread.

        For the control loop's inputs: no asyncio hand-over per message. The handler must
        be thread-safe; rejects are counted under the participant's lock.
        """

        def decoded(payload: bytes, key: str, now: int) -> None:
            handler(decode(payload, expect), key, now)

        self.on_direct_raw(key_expr, decoded)

    def on_direct_raw(self, key_expr: str, handler: Callable[[bytes, str, int], None]) -> None:
        """Like :meth:`on_direct`, but ``handler`` gets the payload and decodes it itself
        (the hot path's one decode, :mod:`rallypoint.wire.fast`); a DecodeError it raises is
        counted as a reject on the key, any other exception stops the process."""

        def deliver(key: str, payload: bytes, now: int) -> None:
            try:
                handler(payload, key, now)
            except DecodeError as err:
                with self.lock:
                    self.rejects.add(err, key)
            except Exception as exc:
                self._handler_failed(key, exc)

        self.node.subscribe_direct(key_expr, deliver)

    def rejects_by_key(self) -> dict[str, int]:
        """Rejects per key, keys relative to the fleet (``vehicle/3/estimate``), lock held."""
        prefix = self.keys.prefix + "/"
        return {
            (k[len(prefix) :] if k.startswith(prefix) else k): n
            for k, n in self.rejects.by_key().items()
        }

    def _handler_failed(self, key: str, exc: Exception) -> None:
        """A handler raised (any thread): print the first traceback, count, stop the process.

        A bug in a step must not look like a missed deadline or a stall: it ends the process
        with exit code 1 and the cause in its log, where the launcher reports it.
        """
        with self.lock:
            self.handler_errors += 1
            first = self.handler_errors == 1
        if not first:
            return
        print(f"{self.role} {self.index}: handler for {key} raised:", file=sys.stderr)
        traceback.print_exception(exc, file=sys.stderr)
        sys.stderr.flush()
        reason = f"{ERROR_PREFIX}{type(exc).__name__}: {exc} (handling {key})"
        if self._loop is not None:
            call_in_loop(self._loop, self._fail, reason)

    def leave(self, reason: str) -> None:
        """Stop this process from any thread, for ``reason`` (as if told to stop)."""
        if self._loop is not None:
            call_in_loop(self._loop, self._fail, reason)

    def _fail(self, reason: str) -> None:
        self.stopped.set()
        if self.on_stop is not None:
            self.on_stop(reason)

    def raw_publisher(
        self, key: str, *, express: bool = False, remember: int = 0
    ) -> Callable[[bytes], None]:
        """Like :meth:`publisher`, for payloads already encoded (fast records)."""
        pub: KeyPublisher = self.node.publisher(key, reliable=True, express=express)
        if not remember:
            return pub.put
        recent: deque[bytes] = deque(maxlen=remember)
        self._recent.append((pub, recent))

        def put_remembered(payload: bytes) -> None:
            recent.append(payload)
            pub.put(payload)

        return put_remembered

    def publisher(
        self,
        key: str,
        *,
        express: bool = False,
        remember: int = 0,
        encoder: Callable[[Message], bytes] = encode,
    ) -> Callable[[Message], None]:
        """A reliable (congestion BLOCK) publisher; returns ``put(msg)``.

        Not ``express`` by default: Zenoh's batching sends a message at once when its link
        is idle (no added latency measured: loop latency of the pair p50 519–560 µs either
        way), and when several are queued it sends them together, one write for many.
        With this and the physics' direct packing, the physics' CPU went ×0.6 and the
        router's ×0.75 at ring-20 (a vehicle's unchanged; docs/benchmarks.md, "Issue 14,
        third pass"). With BLOCK nothing is dropped. ``remember`` keeps the last that many
        payloads for :meth:`resend_recent`. ``encoder`` turns a message into its payload
        (the general codec; :func:`fast_encode` for the per-step messages).
        """
        put_raw = self.raw_publisher(key, express=express, remember=remember)

        def put(msg: Message) -> None:
            put_raw(encoder(msg))

        return put

    def resend_recent(self) -> int:
        """Re-publish every remembered payload (lockstep, after no progress); returns how many.

        Lockstep messages are idempotent by stamp (each receiver admits a stamp once), so a
        copy of a message that did arrive costs nothing, and one that was lost is replaced.
        Why the last *two*: a neighbour may be one step ahead and still need the estimate
        before the newest.
        """
        with self.lock:
            batch = [(pub, list(recent)) for pub, recent in self._recent]
        count = 0
        for pub, payloads in batch:
            for payload in payloads:
                pub.put(payload)
                count += 1
        self.resent += count
        return count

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

    def check_token(self, what: str, token: str, sender: str = "launcher") -> None:
        """Raise a counted DecodeError (reason ``token``) unless ``token`` is this run's."""
        if self.run.run_token and token != self.run.run_token:
            raise DecodeError(f"{what}.token: not this run's {sender}", "token")

    def _on_start(self, msg: StartMsg, _key: str, _now: int) -> None:
        self.check_token("StartMsg", msg.token)
        if self.start_msg is None:
            self.start_msg = msg
            self._started.set()

    def _on_stop(self, msg: StopMsg, _key: str, _now: int) -> None:
        self.check_token("StopMsg", msg.token)  # only the launcher may stop the run
        self.stopped.set()
        if self.on_stop is not None:
            self.on_stop(msg.reason)

    def peer_alive(self, role: str, index: int = 0) -> str:
        """The alive-token key of a peer."""
        return self.keys.alive(role, index)


async def first_done(*aws: object) -> bool:
    """Await the first of several awaitables; cancel the rest. True unless one that finished
    returned False (a watchdog that gave up)."""
    tasks = [asyncio.ensure_future(a) for a in aws]  # type: ignore[call-overload]
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for p in pending:
        p.cancel()
    return all(t.result() is not False for t in done if not t.cancelled())


async def lockstep_watch(
    part: Participant, done: asyncio.Event, progress: Callable[[], int]
) -> bool:
    """Lockstep: wait for ``done``; re-publish recent messages after every quiet period.

    ``progress()`` is the node's step counter. While it does not move, the node re-sends
    what it last published every ``lockstep_resend_s``, so a message lost on the way (a link
    re-established, a dropped sample) costs time, never the run. True when done or stopped;
    False, saying so on stdout (the process's log), when nothing moved for
    ``lockstep_timeout_s``: a real stall, a peer gone, not slow.
    """
    stalled = await _quiet_for(
        part, done, progress, part.run.lockstep_resend_s, part.run.lockstep_timeout_s
    )
    if stalled is None:
        return True
    name = "physics" if part.role == "physics" else f"{part.role} {part.index}"
    print(
        f"{name}: no progress at step {stalled} for {part.run.lockstep_timeout_s:g} s",
        flush=True,
    )
    return False


async def _quiet_for(
    part: Participant,
    done: asyncio.Event,
    progress: Callable[[], int],
    resend_after_s: float,
    give_up_after_s: float,
) -> int | None:
    last, quiet = progress(), 0.0
    while not (done.is_set() or part.stopped.is_set()):
        try:
            await asyncio.wait_for(done.wait(), resend_after_s)
        except TimeoutError:
            now = progress()
            if now != last:
                last, quiet = now, 0.0
                continue
            quiet += resend_after_s
            if quiet >= give_up_after_s:
                return now
            part.resend_recent()
    return None


async def lockstep_linger(part: Participant) -> None:
    """Lockstep, after this node's last step: keep re-sending until the launcher says stop.

    A neighbour may still wait for our last message; if that one was lost, only we can
    replace it. Re-sends every ``lockstep_resend_s``; gives up after ``lockstep_timeout_s``
    (the launcher is gone or late).
    """
    resend_after_s, give_up_after_s = part.run.lockstep_resend_s, part.run.lockstep_timeout_s
    waited = 0.0
    while not part.stopped.is_set() and waited < give_up_after_s:
        try:
            await asyncio.wait_for(part.stopped.wait(), resend_after_s)
        except TimeoutError:
            waited += resend_after_s
            part.resend_recent()
