"""Zenoh subscribers in two flavours, and reliable publishers.

Zenoh runs subscriber callbacks on its own receive threads. Two ways on from there:

- :class:`BridgeSubscriber` copies the key and payload out of the sample and schedules the
  handler on an asyncio loop with ``loop.call_soon_threadsafe`` (~7 µs): for everything
  that is not on the control loop's critical path (launcher, dashboard, start and stop).
  Once the loop is closed that call raises ``RuntimeError``; the callback swallows it,
  because the sample is unwanted then anyway.
- :class:`DirectSubscriber` runs the handler on the zenoh thread itself, no hand-over: the
  control loop's inputs (sensor, estimates, controls), whose handlers take a lock. An
  exception escaping into a zenoh thread would only be logged by Zenoh at trace level, so
  it is printed here with its traceback (the participant above also stops the process).
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import random
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import zenoh

__all__ = [
    "BridgeSubscriber",
    "DirectSubscriber",
    "Publisher",
    "call_in_loop",
    "declare_publisher",
    "keep_thread_state",
    "subscribe",
    "subscribe_direct",
    "zenoh_callback",
]


_kept = threading.local()


def keep_thread_state() -> None:
    """Keep the calling zenoh thread's Python thread state for the thread's whole life.

    A zenoh thread is foreign to Python: every callback enters Python through
    ``PyGILState_Ensure``, which, finding no thread state, creates one (a 16 KiB frame
    stack, mmap'd) and destroys it again on the way out (munmap, which in a threaded
    process sends TLB-shootdown interrupts to every CPU running it). Measured with strace
    on a lockstep vehicle: one mmap/munmap pair per message received. One extra
    ``PyGILState_Ensure`` that is never released keeps the state alive, so later callbacks
    only take and drop the GIL: 10–25 % faster lockstep, 10 % less vehicle CPU
    (docs/benchmarks.md). Call it with the GIL held (it is, in any Python callback);
    ``ctypes.pythonapi`` keeps the GIL across the call. The state is reclaimed when the
    interpreter finalises; rallypoint closes every session before that, so no callback
    runs later.
    """
    if not getattr(_kept, "done", False):
        ctypes.pythonapi.PyGILState_Ensure()
        _kept.done = True


def zenoh_callback(fn: Callable[[zenoh.Sample], None]) -> Any:
    """Wrap ``fn`` as a zenoh callback handler.

    ``fn`` runs on a zenoh thread; it should only copy data out of the sample and hand it
    on with :func:`call_in_loop`. ``indirect=False`` makes Zenoh call it directly from its
    receive thread instead of through an extra Python-side dispatch thread, and
    :func:`keep_thread_state` spares that thread a new Python thread state per sample.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        keep_thread_state()
        fn(sample)

    return _direct(on_sample)


def _direct(fn: Callable[[zenoh.Sample], None]) -> Any:
    """``fn`` as a handler Zenoh calls from its receive thread (``indirect=False``)."""
    try:
        return zenoh.handlers.Callback(fn, indirect=False)
    except TypeError:  # older zenoh-python without the keyword
        return fn


def call_in_loop(loop: asyncio.AbstractEventLoop, fn: Callable[..., Any], *args: Any) -> bool:
    """Schedule ``fn(*args)`` on ``loop`` from any thread; ``False`` if the loop is gone."""
    if loop.is_closed():
        return False
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:  # closed between the check and the call
        return False
    return True


class BridgeSubscriber:
    """A Zenoh subscriber whose samples arrive as ``on_sample(key, payload)`` in a loop.

    ``received`` counts samples seen on the zenoh side, ``dropped`` those that could not
    be scheduled because the loop was closed.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        loop: asyncio.AbstractEventLoop,
        on_sample: Callable[[str, bytes], None],
    ) -> None:
        self.key_expr = key_expr
        self.received = 0
        self.dropped = 0
        self._loop = loop
        self._on_sample = on_sample
        # Any: zenoh's stubs leave undeclare() untyped, which mypy strict rejects.
        self._sub: Any = session.declare_subscriber(key_expr, zenoh_callback(self._on_zenoh_thread))

    def _on_zenoh_thread(self, sample: zenoh.Sample) -> None:
        # Copy out of the sample here: it must not be touched after the callback returns.
        self.received += 1
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        if not call_in_loop(self._loop, self._on_sample, key, payload):
            self.dropped += 1

    def undeclare(self) -> None:
        """Stop receiving. Safe to call twice or after the session closed."""
        self._sub.undeclare()


def subscribe(
    session: zenoh.Session,
    key_expr: str,
    loop: asyncio.AbstractEventLoop,
    on_sample: Callable[[str, bytes], None],
) -> BridgeSubscriber:
    """Subscribe to ``key_expr``; each sample calls ``on_sample(key, payload)`` on ``loop``.

    Samples from one publisher are handed over in the order Zenoh delivers them.
    """
    return BridgeSubscriber(session, key_expr, loop, on_sample)


#: Test aid: the probability that a put is silently dropped *at the transport* (below the
#: impairment layer), to prove that a lockstep fleet survives lost messages over real Zenoh.
#: Read once per process from the environment; unset (the default) drops nothing.
DROP_ENV = "RALLYPOINT_TEST_DROP_PUTS"


def _test_drop() -> tuple[float, random.Random | None]:
    raw = os.environ.get(DROP_ENV, "")
    try:
        p = float(raw) if raw else 0.0
    except ValueError:
        p = 0.0
    return (p, random.Random(os.getpid())) if 0.0 < p < 1.0 else (0.0, None)


_DROP_P, _DROP_RNG = _test_drop()


class Publisher:
    """A declared Zenoh publisher for one key; ``sent`` counts successful puts."""

    def __init__(self, publisher: zenoh.Publisher, key: str, reliable: bool) -> None:
        self.key = key
        self.reliable = reliable
        self.sent = 0
        self.test_dropped = 0
        self._pub: Any = publisher

    def put(self, payload: bytes) -> None:
        """Publish ``payload``.

        With ``reliable=True`` this may block the calling thread while Zenoh's transmit
        queue is full (congestion control BLOCK) instead of dropping the message.
        """
        if _DROP_RNG is not None and _DROP_RNG.random() < _DROP_P:
            self.test_dropped += 1
            return
        self._pub.put(payload)
        self.sent += 1

    def undeclare(self) -> None:
        """Undeclare the publisher. Safe to call twice or after the session closed."""
        self._pub.undeclare()


def declare_publisher(
    session: zenoh.Session,
    key: str,
    *,
    reliable: bool = True,
    express: bool = False,
    remote_only: bool = False,
) -> Publisher:
    """Declare a publisher on ``key``.

    ``reliable=True`` (estimates, controls, sensors) uses ``CongestionControl.BLOCK``: at
    2 kHz ``DROP`` was measured to lose messages. ``reliable=False`` (truth for the
    dashboard, health) uses ``DROP`` so a slow consumer never stalls a control loop.
    ``express`` skips Zenoh's batching (lower latency, more packets). ``remote_only``: the
    session's own subscribers never get these puts (Zenoh would call them inside ``put``,
    on the publisher's thread; a pack delivers between its nodes itself, see
    :mod:`rallypoint.runtime.shared_transport`).
    """
    congestion = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
    where = zenoh.Locality.REMOTE if remote_only else None
    zpub = session.declare_publisher(
        key, congestion_control=congestion, express=express, allowed_destination=where
    )
    return Publisher(zpub, key, reliable)


class DirectSubscriber:
    """A Zenoh subscriber whose ``on_sample(key, payload, received_ns)`` runs on the zenoh
    receive thread itself — no hand-over to asyncio.

    For the latency-bound control loop: the handler must be thread-safe (take a lock) and
    quick. Exceptions never reach Zenoh (which would bury them in a trace log): they are
    printed with their traceback.
    """

    def __init__(
        self, session: zenoh.Session, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> None:
        self.key_expr = key_expr
        self.received = 0
        self._on_sample = on_sample
        # A subscription to one key hands over that key, the string made once: the link
        # the sample came on (a put on a wildcard that matches it, e.g. a forged one on
        # <prefix>/**, is handled, and its rejects counted, as that link's). A wildcard
        # subscription's handler needs the sample's own key, made per sample.
        self._one_key = not any(c in key_expr for c in "*$")
        # The handler itself, not zenoh_callback's wrapper: one frame less per sample.
        self._sub: Any = session.declare_subscriber(key_expr, _direct(self._on_zenoh_thread))

    def _on_zenoh_thread(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if not _kept.__dict__:
            keep_thread_state()  # (zenoh_callback's wrapper, inlined: once per thread)
        self.received += 1
        key = self.key_expr if self._one_key else str(sample.key_expr)
        try:
            self._on_sample(key, sample.payload.to_bytes(), now)
        except Exception:
            print(f"rallypoint: handler for {self.key_expr} raised:", file=sys.stderr)
            traceback.print_exc(file=sys.stderr)

    def undeclare(self) -> None:
        """Stop receiving."""
        self._sub.undeclare()


def subscribe_direct(
    session: zenoh.Session, key_expr: str, on_sample: Callable[[str, bytes, int], None]
) -> DirectSubscriber:
    """Subscribe with the handler on the zenoh thread (see :class:`DirectSubscriber`)."""
    return DirectSubscriber(session, key_expr, on_sample)
