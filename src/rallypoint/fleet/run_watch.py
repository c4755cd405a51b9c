"""What the launcher hears of a running fleet: truth, health, references — checked, recorded.

Nothing on the wire is trusted (:mod:`rallypoint.runtime.trust`): a truth or reference
stamped more than a step or two beyond the newest truth, or holding values beyond the run's
bound, is rejected and counted (``launcher_rejects``), so one forged ``truth`` stamped
k ≥ steps can no longer end a run as converged, nor a forged reference stamped 2^62 set the
predicted stop point, and a forged "last" truth cannot end the run before the real one's
predecessor is in (at most one step early, and then contradicted by the genuine copy: a
counted conflict that fails the verdict). The accepted messages go to the
:class:`FleetReport` the summary is built from; the truth also drives the progress line and
tells when the run is done.

The truth comes every step (800+ a second in a fast lockstep run): it is gathered on the
receive thread and handled on the loop in batches (:class:`Batched`), one loop wake-up per
``DRAIN_S`` instead of one per step. The launcher's main thread went from 11 % to 4.3 % of a
core in a lockstep paper-leaderless run, CPU the fleet's own processes need on 2 cores
(docs/benchmarks.md, "Issue 14, third pass"). The run's end is timed by when its last truth
was received, not when its batch was handled.
"""

from __future__ import annotations

import asyncio
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import TextIO

import numpy as np

from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.runtime.bridge import call_in_loop
from rallypoint.runtime.trust import check_stamp, check_values
from rallypoint.wire.codec import MAX_REJECT_KEYS, decode
from rallypoint.wire.messages import DecodeError, HealthMsg, ReferenceMsg, TruthMsg

__all__ = ["DRAIN_S", "Batched", "RunWatch"]

#: how long a sample waits on the receive thread before its batch is handled on the loop
DRAIN_S = 0.05


class Batched:
    """A subscription handler, ``handle(key, payload, received_ns)`` on the loop, fed from
    the receive thread in batches, in arrival order: the first sample of a batch arms a
    drain :data:`DRAIN_S` later, and the samples that come meanwhile join it.

    A handler that raises loses its own sample only: the error is printed with its
    traceback and counted in ``errors``, and the rest of the batch is handled.
    """

    def __init__(
        self, loop: asyncio.AbstractEventLoop, handle: Callable[[str, bytes, int], None]
    ) -> None:
        self._loop = loop
        self._handle = handle
        self._lock = threading.Lock()
        self._pending: list[tuple[str, bytes, int]] = []
        #: samples whose handler raised
        self.errors = 0

    def on_sample(self, key: str, payload: bytes, now: int) -> None:
        """On the receive thread: keep the sample; the first of a batch arms the drain."""
        with self._lock:
            self._pending.append((key, payload, now))
            if len(self._pending) > 1:
                return
        call_in_loop(self._loop, self._loop.call_later, DRAIN_S, self.drain)

    def drain(self) -> None:
        """On the loop: handle every sample kept so far."""
        with self._lock:
            batch, self._pending = self._pending, []
        for key, payload, now in batch:
            try:
                self._handle(key, payload, now)
            except Exception:  # a bug, not the wire (decode errors are counted as rejects)
                self.errors += 1
                print(f"rallypoint: handler for {key} raised:", file=sys.stderr)
                traceback.print_exc(file=sys.stderr)


class RunWatch:
    """The launcher's subscriptions' handlers (on the asyncio loop)."""

    def __init__(
        self,
        report: FleetReport,
        *,
        steps: int,
        sample_period: float,
        value_bound: float,
        physics_health_key: str,
        out: TextIO | None,
    ) -> None:
        self.report = report
        self.steps = steps
        self.sample_period = sample_period
        self.value_bound = value_bound
        self.physics_health_key = physics_health_key
        self.out = out
        #: set when the last step's truth is in
        self.done = asyncio.Event()
        #: when (time.monotonic, s) the truth that ended the run was received
        self.done_at_s: float | None = None
        self.newest_k = -1
        self.sim_time: float | None = None
        self._last_progress = 0.0
        self._stamped: Batched | None = None

    def batched(self, loop: asyncio.AbstractEventLoop) -> Batched:
        """The batched handler of the truth and reference subscriptions (:meth:`on_stamped`)."""
        self._stamped = Batched(loop, self.on_stamped)
        return self._stamped

    def newest_sim_time(self) -> float | None:
        """The newest truth's simulated time, counting the truth received but not yet
        handled: a fault is stamped with the newest step heard when it was noticed, not with
        one up to :data:`DRAIN_S` older (a scripted kill at 1.0 s was once stamped 0.91)."""
        if self._stamped is not None:
            self._stamped.drain()
        return self.sim_time

    def _reject(self, key: str) -> None:
        self.report.rejects += 1
        by_key = self.report.rejects_by_key
        # keys relative to the fleet, as every process names them (``physics/truth``); a
        # wildcard subscription hears keys a sender chooses: at most MAX_REJECT_KEYS of them
        name = key.split("/", 2)[-1] if key.startswith("rallypoint/") else key
        if name not in by_key and len(by_key) >= MAX_REJECT_KEYS:
            name = "other"
        by_key[name] = by_key.get(name, 0) + 1

    def on_truth(self, key: str, payload: bytes, received_ns: int = 0) -> None:
        """truth[k]: record it; the last step's ends the run (``received_ns``: when it was
        received, time.monotonic_ns; 0 for now)."""
        try:
            msg = decode(payload, TruthMsg)
            check_stamp("TruthMsg", msg.k, self.newest_k)
            check_values("TruthMsg", (*msg.x, *msg.v), self.value_bound)
            if len(msg.x) != self.report.n:
                raise DecodeError(f"TruthMsg: expected {self.report.n} vehicles, got {len(msg.x)}")
        except DecodeError:
            self._reject(key)
            return
        self.report.add_truth(msg)
        self.newest_k = max(self.newest_k, msg.k)
        self.sim_time = msg.t if self.sim_time is None else max(self.sim_time, msg.t)
        # Done on the last step's truth only once the step before it is in too: a forged
        # "last" truth inside the stamp window could otherwise cut the run short. (The
        # physics re-sends its last two truths while it waits for the stop, so a lost
        # genuine one still arrives.)
        if msg.k >= self.steps and (self.steps - 1) in self.report.truth and not self.done.is_set():
            self.done_at_s = received_ns / 1e9 if received_ns else time.monotonic()
            self.done.set()
        self._progress(msg)

    def on_stamped(self, key: str, payload: bytes, received_ns: int) -> None:
        """A truth or a reference (one stream, in arrival order: see :class:`Batched`)."""
        if key.endswith("/leader/reference"):
            self.on_reference(key, payload)
        else:
            self.on_truth(key, payload, received_ns)

    def on_health(self, key: str, payload: bytes) -> None:
        """A process's health (the final one of each goes into the summary)."""
        try:
            msg = decode(payload, HealthMsg)
        except DecodeError:
            self._reject(key)
            return
        self.report.add_health(msg, physics=key == self.physics_health_key)

    def on_reference(self, key: str, payload: bytes) -> None:
        """The leader's rally point (the one in force at the end is the prediction)."""
        try:
            msg = decode(payload, ReferenceMsg)
            check_stamp("ReferenceMsg", msg.k, self.newest_k + 1)
            check_values("ReferenceMsg.x0", (msg.x0,), self.value_bound)
        except DecodeError:
            self._reject(key)
            return
        self.report.add_reference(msg)

    def _progress(self, msg: TruthMsg) -> None:
        now = time.monotonic()
        if self.out is None or now - self._last_progress < 0.5:
            return
        self._last_progress = now
        x, v = np.asarray(msg.x), np.asarray(msg.v)
        total = self.steps * self.sample_period
        line = (
            f"t = {msg.t:7.2f} / {total:.1f} s   spread {x.max() - x.min():10.4g}   "
            f"max|v| {np.abs(v).max():10.4g}"
        )
        if self.out.isatty():
            self.out.write("\r" + line)
        else:
            self.out.write(line + "\n")
        self.out.flush()
