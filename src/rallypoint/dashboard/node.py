"""The dashboard process: everything the fleet publishes, into one Rerun recording.

It joins the fleet as a :class:`~rallypoint.runtime.participant.Participant` with role
``dashboard``; the vehicles, the physics and the leader wait for its alive token before
they declare ready, and its data subscription on ``<prefix>/**`` exists *before* that token
(so no sample of the run is published before the dashboard can hear it).

Receiving is split from logging. Zenoh's thread only appends ``(receive time, key,
payload)`` to an inbox (a deque; no per-sample wake-up of the event loop). Every tick
(``TICK_S`` of wall time) the loop drains the inbox, decodes, assembles per-step rows of
all N vehicles and hands them to :class:`~rallypoint.dashboard.logger.DashboardLogger`,
which sends one ``send_columns`` per entity. If the oldest waiting sample has waited longer
than ``max_lag_s``, the dashboard is behind: it says so (an event, a line in its log, the
``/dashboard/downsample`` series) and logs only every m-th step (m doubling up to 64) until
it has caught up, rather than lagging forever. On SIGINT (how the launcher stops it) or
the launcher's disappearance it stops receiving, drains the inbox, flushes and closes the
recording, and writes its counters to ``dashboard.json``; a StopMsg is only an event (the
fleet takes a moment to stop, and that is recorded too).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import rerun as rr
import zenoh

from rallypoint.dashboard import layout
from rallypoint.dashboard.from_trajectory import APPLICATION_ID
from rallypoint.dashboard.layout import LayoutFacts
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.sinks import SinkError, SinkInfo, open_sink
from rallypoint.runtime.bridge import zenoh_callback
from rallypoint.runtime.briefs import DashboardBrief
from rallypoint.runtime.clock import RealtimeClock
from rallypoint.runtime.participant import Participant
from rallypoint.runtime.session import ZenohNode, ZenohSettings
from rallypoint.wire.codec import MESSAGE_FOR_KIND, decode
from rallypoint.wire.keys import KeyKind, Keys, ParsedKey, Role, UnknownKey
from rallypoint.wire.messages import (
    CommandMsg,
    ControlMsg,
    DecodeError,
    EstimateMsg,
    HealthMsg,
    Message,
    ReferenceMsg,
    StartMsg,
    StopMsg,
    TruthMsg,
)

TICK_S = 0.1
"""Wall seconds between drains of the inbox (decode, assemble rows)."""
ROW_MAX_AGE_S = 0.5
"""A per-step row still missing a vehicle after this long is written with NaN there."""
MAX_FACTOR = 64
MAX_BATCH = 60_000
"""Most samples handled per tick (the loop stays responsive; the rest waits)."""
MAX_BACKLOG = 2_000_000
"""Beyond this many waiting samples the oldest are dropped unseen (and counted)."""
STEP_KINDS = frozenset({KeyKind.TRUTH, KeyKind.ESTIMATE, KeyKind.CONTROL, KeyKind.REFERENCE})


def facts_from_brief(spec: DashboardBrief) -> LayoutFacts:
    """The layout facts of a dashboard brief."""
    run = spec.run
    return LayoutFacts(
        n=run.n,
        sample_period=run.sample_period,
        edges=tuple((int(i), int(j)) for i, j, _ in spec.edges),
        controller=spec.controller,
        has_leader=run.has_leader,
        absolute=tuple(spec.absolute),
        C_d=tuple(spec.C_d),
        time_scale=run.time_scale,
        steps=run.steps,
        predicted_stop=spec.predicted_stop,
        x_range=(spec.x_range[0], spec.x_range[1]) if spec.x_range else None,
        title=spec.title,
        design=dict(spec.design),
    )


@dataclass
class SampleCounts:
    """Every data sample the dashboard received ends in exactly one of these bins.

    ``received == logged + downsampled + dropped + rejected + late + unknown``.
    Sensor samples (raw relative outputs, N per step; everything they carry is in the
    truth and the estimates) are not logged by design and counted apart, as ``ignored``.
    """

    received: int = 0
    logged: int = 0
    downsampled: int = 0
    dropped: int = 0
    rejected: int = 0
    late: int = 0
    unknown: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able counters."""
        return {
            "received": self.received,
            "logged": self.logged,
            "downsampled": self.downsampled,
            "dropped": self.dropped,
            "rejected": self.rejected,
            "late": self.late,
            "unknown": self.unknown,
            "by_kind": dict(self.by_kind),
        }


class StepRows:
    """Per-step rows of all N vehicles, assembled from one message per vehicle.

    A row is released when every expected vehicle has reported, or once its first sample
    is ``max_age_ns`` older than the newest sample handled (receive time, so a backlog does
    not tear rows apart); rows are released in step order, missing vehicles as NaN. A
    sample for a row already released (a vehicle running late) completes a copy of that
    row, which is released again at the same step — in the viewer the later row wins —
    as long as the row is among the last ``keep`` released; older than that it is late.
    """

    def __init__(self, n: int, width: int, max_age_ns: int, keep: int = 4096) -> None:
        self.n = n
        self.width = width
        self.max_age_ns = max_age_ns
        self.keep = keep
        self.expected = np.ones(n, dtype=bool)
        self.floor = -1  # every step <= floor has been released
        self.corrections = 0
        self._rows: dict[int, tuple[np.ndarray, np.ndarray, list[int]]] = {}
        self._released: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._again: dict[int, int] = {}  # released rows completed since: step -> samples

    def put(self, k: int, j: int, values: tuple[float, ...], t_ns: int) -> bool:
        """Record vehicle j's (0-based) values at step k; False if too late or a duplicate."""
        if k <= self.floor:
            old = self._released.get(k)
            if old is None or old[1][j]:
                return False
            old[0][:, j] = values
            old[1][j] = True
            self._again[k] = self._again.get(k, 0) + 1
            return True
        row = self._rows.get(k)
        if row is None:
            row = (np.full((self.width, self.n), np.nan), np.zeros(self.n, dtype=bool), [t_ns, 0])
            self._rows[k] = row
        block, seen, meta = row
        if seen[j]:
            return False
        block[:, j] = values
        seen[j] = True
        meta[1] += 1
        return True

    def release(
        self, newest_ns: int, *, force: bool = False
    ) -> tuple[list[int], list[np.ndarray], int]:
        """Rows ready now: (steps, blocks (width, n), samples in them); corrected rows of
        steps already released come first, then new rows in step order."""
        ks: list[int] = []
        blocks: list[np.ndarray] = []
        samples = 0
        if self._again:
            for k, count in sorted(self._again.items()):
                ks.append(k)
                blocks.append(self._released[k][0].copy())
                samples += count
            self.corrections += len(self._again)
            self._again.clear()
        for k in sorted(self._rows):
            block, seen, meta = self._rows[k]
            complete = bool(np.all(seen | ~self.expected))
            if not (force or complete or newest_ns - meta[0] >= self.max_age_ns):
                break
            del self._rows[k]
            ks.append(k)
            blocks.append(block)
            samples += meta[1]
            self.floor = k
            if not seen.all():  # someone may still report: keep the row to complete it
                self._released[k] = (block.copy(), seen)
        if len(self._released) > self.keep:
            for k in sorted(self._released)[: len(self._released) - self.keep]:
                del self._released[k]
        return ks, blocks, samples

    def __len__(self) -> int:
        return len(self._rows)


class _DashboardSession(ZenohNode):
    """A ZenohNode that runs a hook just before its first liveliness token is declared.

    The Participant declares the ``alive`` token while entering; the dashboard's data
    subscription must exist before it, so the hook declares it.
    """

    def __init__(self, settings: ZenohSettings, before_token: Callable[[ZenohNode], None]) -> None:
        super().__init__(settings)
        self._before_token: Callable[[ZenohNode], None] | None = before_token

    def token(self, key: str) -> zenoh.LivelinessToken:
        hook, self._before_token = self._before_token, None
        if hook is not None:
            hook(self)
        return super().token(key)


class _Undeclare:
    """Owns a raw zenoh subscriber (its stubs leave undeclare untyped)."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def undeclare(self) -> None:
        self._sub.undeclare()


_INT64_MAX = 2**63 - 1
_ESTIMATE_KEYS = frozenset(("v", "type", "vehicle", "k", "t", "x", "vel", "z", "u"))
_CONTROL_KEYS = frozenset(("v", "type", "vehicle", "k", "t", "u"))


def _finite(value: object) -> bool:
    return type(value) is float and value - value == 0.0


def _unpack_small(payload: bytes) -> dict[str, Any] | None:
    if len(payload) > 16_384:
        return None
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_ext_len=0)
    except Exception:
        return None
    if type(obj) is not dict:
        return None
    version = obj.get("v")
    if type(version) is not int or version != 1:
        return None
    return obj


def fast_estimate(payload: bytes) -> tuple[int, int, float, float, tuple[float, ...]] | None:
    """``(vehicle, k, x, v, z)`` of a canonical estimate payload, else None.

    The hot path of the dashboard (N estimates per step). It accepts only payloads exactly
    as rallypoint writes them — every field present, floats as float64, finite — which
    :func:`rallypoint.wire.decode` accepts too; anything else (None) goes through that
    decoder, which accepts what it may or rejects with its reason.
    """
    obj = _unpack_small(payload)
    if obj is None or obj.get("type") != "estimate" or obj.keys() != _ESTIMATE_KEYS:
        return None
    vehicle, k, z = obj["vehicle"], obj["k"], obj["z"]
    if type(vehicle) is not int or not 1 <= vehicle <= _INT64_MAX:
        return None
    if type(k) is not int or not 0 <= k <= _INT64_MAX:
        return None
    x, v = obj["x"], obj["vel"]
    if not (_finite(obj["t"]) and _finite(x) and _finite(v) and _finite(obj["u"])):
        return None
    if type(z) is not list or len(z) > 1024 or not all(_finite(a) for a in z):
        return None
    return vehicle, k, x, v, tuple(z)


def fast_control(payload: bytes) -> tuple[int, int, float] | None:
    """``(vehicle, k, u)`` of a canonical control payload, else None (see fast_estimate)."""
    obj = _unpack_small(payload)
    if obj is None or obj.get("type") != "control" or obj.keys() != _CONTROL_KEYS:
        return None
    vehicle, k, u = obj["vehicle"], obj["k"], obj["u"]
    if type(vehicle) is not int or not 1 <= vehicle <= _INT64_MAX:
        return None
    if type(k) is not int or not 0 <= k <= _INT64_MAX:
        return None
    if not (_finite(obj["t"]) and _finite(u)):
        return None
    return vehicle, k, u


def _peek_k(payload: bytes) -> int | None:
    """The step index of a payload without the full validating decode (for downsampling)."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    k = obj.get("k") if isinstance(obj, dict) else None
    return k if type(k) is int else None


def _count_value(counter: itertools.count[int]) -> int:
    """How many times ``next`` was called on an ``itertools.count()`` (its repr: count(N))."""
    return int(repr(counter)[len("count(") : -1])


def _pcts_ms(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
    a = np.asarray(values) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


class DashboardNode:
    """The dashboard process (``agents/dashboard.py``)."""

    def __init__(
        self,
        spec: DashboardBrief,
        on_stop: Callable[[str], None] | None = None,
        *,
        tick_s: float = TICK_S,
    ) -> None:
        self.spec = spec
        self.run = spec.run
        self.on_stop = on_stop
        self.tick_s = tick_s
        self.facts = facts_from_brief(spec)
        self.n = self.run.n
        self.keys = Keys(self.run.fleet)
        self.counts = SampleCounts()
        self.inbox: deque[tuple[int, str, bytes]] = deque()
        self._ignored = itertools.count()
        self._parsed: dict[str, ParsedKey | None] = {}
        self.C_d = tuple(float(c) for c in spec.C_d)
        self._truth_rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._ref_rows: list[tuple[int, float]] = []
        age = int(ROW_MAX_AGE_S * 1e9)
        self.est_rows = StepRows(self.n, 3, age)
        self.ctl_rows = StepRows(self.n, 1, age)
        self.factor = 1
        self.factor_max = 1
        self.factor_changes = 0
        self._factor_changed_ns = 0
        self.backlog_max = 0
        self.lag_max_s = 0.0
        self.tick_s_values: deque[float] = deque(maxlen=100_000)
        self._ticks_since_flush = 0
        self._window_backlog = 0
        self._window_lag_s = 0.0
        self.newest_k = -1
        self.newest_ns = 0
        self.run_complete = False
        self.clock: RealtimeClock | None = None
        self.final_health: set[int] = set()
        self.events: list[str] = []
        self._states: dict[str, str] = {}  # liveliness key -> alive | done | lost
        # network state, one slot per directed link / vehicle
        self._link_index = {link: m for m, link in enumerate(self.facts.links)}
        nl = len(self._link_index)
        self.loss = np.full(nl, np.nan)
        self.age50 = np.full(nl, np.nan)
        self.age99 = np.full(nl, np.nan)
        self._link_prev: dict[int, tuple[int, int]] = {}
        self.jitter = np.full(self.n, np.nan)
        self.misses = np.full(self.n, np.nan)
        self._latency: list[list[float]] = [[] for _ in range(self.n)]
        self._network_dirty = False
        self._physics_misses: float | None = None
        self.logger: DashboardLogger | None = None
        self.rec: rr.RecordingStream | None = None
        self.sink: SinkInfo | None = None
        self._sub: _Undeclare | None = None
        self._t_ready = 0.0
        self._cpu_ready = 0.0
        self._closed = False

    # --- receiving (zenoh thread) --------------------------------------------------------

    def _on_zenoh(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key.endswith("/sensor"):
            next(self._ignored)
            return
        self.inbox.append((time.monotonic_ns(), key, sample.payload.to_bytes()))

    def _declare(self, node: ZenohNode) -> None:
        sub = node.session.declare_subscriber(self.keys.everything, zenoh_callback(self._on_zenoh))
        self._sub = node.own(_Undeclare(sub))

    # --- the run ---------------------------------------------------------------------------

    async def run_async(self) -> int:
        """Run until stopped (SIGINT, StopMsg, launcher gone); returns an exit code."""
        spec = self.spec
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=spec.recording)
        self.rec = rec
        path = Path(spec.rrd_path) if spec.rrd_path else None
        try:
            self.sink = open_sink(
                rec,
                spec.sink,
                path=path,
                blueprint=layout.blueprint(self.facts),
                url=spec.url,
                web_port=spec.web_port,
                grpc_port=spec.grpc_port,
            )
        except SinkError as exc:
            print(f"rallypoint dashboard: error: {exc}", file=sys.stderr, flush=True)
            self._write_report(error=str(exc))
            return 2
        rec.send_recording_name(spec.recording)
        self.logger = DashboardLogger(rec, self.facts)
        self.logger.start()
        self.logger.flush()
        if self.sink.viewer_url:
            print(f"rallypoint dashboard: web viewer at {self.sink.viewer_url}", flush=True)
        if path is not None:
            print(f"rallypoint dashboard: recording to {path}", flush=True)
        part = Participant(self.run, Role.DASHBOARD.value, 0, self._participant_stop)
        part.node = _DashboardSession(self.run.zenoh_settings(), self._declare)
        try:
            async with part:
                part.node.alive_watcher(
                    self.keys.alive_all, on_alive=self._on_alive, on_lost=self._on_lost
                )
                await part.ready([], timeout=60.0)
                self._t_ready = time.monotonic()
                self._cpu_ready = time.process_time()
                try:
                    while True:
                        await asyncio.sleep(self.tick_s)
                        self.tick()
                except asyncio.CancelledError:
                    pass
                finally:
                    self.finish()
        finally:
            self.finish()
        return 0

    def _participant_stop(self, reason: str) -> None:
        """A StopMsg does not stop the dashboard: the fleet takes a moment to stop and it
        records that too (the StopMsg is an event); the launcher then stops it by pid,
        and a dashboard started by hand stops when the launcher goes."""
        if reason == "launcher lost" and self.on_stop is not None:
            self.on_stop(reason)

    def finish(self) -> None:
        """Stop receiving, log everything still waiting, close the recording, write the report."""
        if self._closed:
            return
        self._closed = True
        if self._sub is not None:
            with contextlib.suppress(Exception):
                self._sub.undeclare()
        if self.logger is not None:
            self.tick(final=True)
            self.logger.event(max(self.newest_k, 0), "dashboard stopped: recording closed")
            self.logger.flush()
        if self.rec is not None:
            with contextlib.suppress(Exception):
                self.rec.flush(timeout_sec=10.0)
            with contextlib.suppress(Exception):
                self.rec.disconnect()
        self._write_report()

    # --- one tick ---------------------------------------------------------------------------

    def tick(self, *, final: bool = False) -> None:
        """Drain the inbox, release rows, flush to Rerun, adapt the downsampling factor."""
        assert self.logger is not None
        t0 = time.perf_counter()
        now = time.monotonic_ns()
        inbox = self.inbox
        backlog = len(inbox)
        lag_s = (now - inbox[0][0]) / 1e9 if backlog else 0.0
        self.backlog_max = max(self.backlog_max, backlog)
        self.lag_max_s = max(self.lag_max_s, lag_s)
        if not final:
            self._adapt(lag_s, now)
        while len(inbox) > MAX_BACKLOG:
            inbox.popleft()
            self.counts.received += 1
            self.counts.dropped += 1
        self._drain(len(inbox) if final else MAX_BATCH)
        newest = self.newest_ns if self.newest_ns else now
        self._release(newest, force=final)
        self._window_backlog = max(self._window_backlog, backlog)
        self._window_lag_s = max(self._window_lag_s, lag_s)
        self._ticks_since_flush += 1
        if final or self._ticks_since_flush * self.tick_s >= self.spec.flush_s - 1e-9:
            self._ticks_since_flush = 0
            self._log_network()
            if self.newest_k >= 0 and not final:
                lg = self.logger
                lg.series(layout.DASH_BACKLOG, self.newest_k, [self._window_backlog])
                lg.series(layout.DASH_LAG, self.newest_k, [self._window_lag_s * 1e3])
                lg.series(layout.DASH_DOWNSAMPLE, self.newest_k, [self.factor])
            self._window_backlog, self._window_lag_s = 0, 0.0
            self.logger.flush()
        self.tick_s_values.append(time.perf_counter() - t0)

    def _drain(self, limit: int) -> None:
        inbox = self.inbox
        for _ in range(min(len(inbox), limit)):
            t_ns, key, payload = inbox.popleft()
            self._handle(t_ns, key, payload)

    def _adapt(self, lag_s: float, now: int) -> None:
        max_lag = self.spec.max_lag_s
        if lag_s > max_lag and self.factor < MAX_FACTOR:
            self.factor *= 2
            self._say(
                f"dashboard behind by {lag_s:.1f} s ({len(self.inbox)} samples waiting): "
                f"logging every {self.factor}th step",
                "WARN",
            )
        elif (
            self.factor > 1
            and lag_s < max_lag / 4
            and now - self._factor_changed_ns > 2_000_000_000
        ):
            self.factor //= 2
            self._say(
                "dashboard caught up: logging "
                + ("every step" if self.factor == 1 else f"every {self.factor}th step"),
                "INFO",
            )
        else:
            return
        self._factor_changed_ns = now
        self.factor_changes += 1
        self.factor_max = max(self.factor_max, self.factor)

    def _say(self, text: str, level: str = "INFO") -> None:
        self.events.append(text)
        print(f"rallypoint dashboard: {text}", flush=True)
        if self.logger is not None:
            self.logger.event(max(self.newest_k, 0), text, level)

    def _parse(self, key: str) -> ParsedKey | None:
        if key in self._parsed:
            return self._parsed[key]
        try:
            pk: ParsedKey | None = self.keys.parse(key)
        except UnknownKey:
            pk = None
        if len(self._parsed) < 100_000:
            self._parsed[key] = pk
        return pk

    def _handle(self, t_ns: int, key: str, payload: bytes) -> None:
        c = self.counts
        c.received += 1
        self.newest_ns = t_ns
        pk = self._parse(key)
        if pk is None or pk.kind not in MESSAGE_FOR_KIND:
            c.unknown += 1
            return
        kind = pk.kind
        c.by_kind[kind.value] = c.by_kind.get(kind.value, 0) + 1
        try:
            if kind is KeyKind.ESTIMATE:
                est = fast_estimate(payload)
                if est is None:
                    e = decode(payload, EstimateMsg)
                    est = (e.vehicle, e.k, e.x, e.v, e.z)
                if self.factor > 1 and est[1] % self.factor:
                    c.downsampled += 1
                else:
                    self._on_estimate(pk, *est, t_ns)
                return
            if kind is KeyKind.CONTROL:
                ctl = fast_control(payload)
                if ctl is None:
                    m = decode(payload, ControlMsg)
                    ctl = (m.vehicle, m.k, m.u)
                if self.factor > 1 and ctl[1] % self.factor:
                    c.downsampled += 1
                else:
                    self._on_control(pk, *ctl, t_ns)
                return
            if self.factor > 1 and kind in STEP_KINDS:
                k = _peek_k(payload)
                if k is not None and k % self.factor:
                    c.downsampled += 1
                    return
            self._dispatch(kind, decode(payload, MESSAGE_FOR_KIND[kind]))
        except DecodeError:
            c.rejected += 1

    def _on_estimate(
        self,
        pk: ParsedKey,
        vehicle: int,
        k: int,
        x: float,
        v: float,
        z: tuple[float, ...],
        t_ns: int,
    ) -> None:
        i = pk.vehicle
        if i is None or vehicle != i or not 1 <= i <= self.n:
            raise DecodeError(f"EstimateMsg.vehicle: {vehicle} on the key of {i}", "key")
        if len(z) != len(self.C_d):
            raise DecodeError(f"EstimateMsg.z: expected {len(self.C_d)} entries, got {len(z)}")
        dh = sum(cd * zz for cd, zz in zip(self.C_d, z, strict=True))
        if not self.est_rows.put(k, i - 1, (x, v, dh), t_ns):
            self.counts.late += 1
        if self.clock is not None and k >= 1:
            due = self.clock.deadline_mono_ns(k - 1)
            self._latency[i - 1].append((t_ns - due) / 1e9)

    def _on_control(self, pk: ParsedKey, vehicle: int, k: int, u: float, t_ns: int) -> None:
        i = pk.vehicle
        if i is None or vehicle != i or not 1 <= i <= self.n:
            raise DecodeError(f"ControlMsg.vehicle: {vehicle} on the key of {i}", "key")
        if not self.ctl_rows.put(k, i - 1, (u,), t_ns):
            self.counts.late += 1

    def _dispatch(self, kind: KeyKind, msg: Message) -> None:
        c = self.counts
        if isinstance(msg, TruthMsg):
            if len(msg.x) != self.n:
                raise DecodeError(f"TruthMsg: expected {self.n} vehicles, got {len(msg.x)}")
            x, v, d = msg.as_arrays()
            self._truth_rows.append((msg.k, x, v, d))
            c.logged += 1
            if msg.k > self.newest_k:
                self.newest_k = msg.k
            if msg.k >= self.run.steps and not self.run_complete:
                self.run_complete = True
                self._say(f"run complete: step {msg.k}, t = {msg.t:g} s")
        elif isinstance(msg, ReferenceMsg):
            self._ref_rows.append((msg.k, msg.x0))
            c.logged += 1
        elif isinstance(msg, HealthMsg):
            self._on_health(msg, physics=kind is KeyKind.PHYSICS_HEALTH)
            c.logged += 1
        elif isinstance(msg, StartMsg):
            if self.run.clock == "realtime":
                self.clock = RealtimeClock(msg.epoch_ns, msg.sample_period, msg.time_scale)
            if not any(e.startswith("run started") for e in self.events):
                self._say(f"run started: {self.run.clock} clock, time scale {msg.time_scale:g}")
            c.logged += 1
        elif isinstance(msg, StopMsg):
            self._say(f"stop requested: {msg.reason}", "WARN")
            c.logged += 1
        elif isinstance(msg, CommandMsg):
            self._say(f"rally point commanded to {msg.x0:g}")
            c.logged += 1
        else:  # design replies and anything else carried on the key space
            c.logged += 1

    def _release(self, newest_ns: int, *, force: bool) -> None:
        lg = self.logger
        assert lg is not None
        if self._truth_rows:
            rows, self._truth_rows = self._truth_rows, []
            lg.truth(
                [r[0] for r in rows],
                np.stack([r[1] for r in rows]),
                np.stack([r[2] for r in rows]),
                np.stack([r[3] for r in rows]),
            )
        if self._ref_rows:
            refs, self._ref_rows = self._ref_rows, []
            lg.reference([r[0] for r in refs], [r[1] for r in refs])
        ks, blocks, samples = self.est_rows.release(newest_ns, force=force)
        if ks:
            block = np.stack(blocks)  # (rows, 3, n)
            lg.estimates(ks, block[:, 0], block[:, 1], block[:, 2])
            self.counts.logged += samples
        ks, blocks, samples = self.ctl_rows.release(newest_ns, force=force)
        if ks:
            lg.controls(ks, np.stack(blocks)[:, 0])
            self.counts.logged += samples

    # --- health and liveliness ---------------------------------------------------------

    def _on_health(self, msg: HealthMsg, *, physics: bool) -> None:
        if physics:
            self._physics_misses = float(msg.late_steps)
            self._network_dirty = True
            return
        i = msg.vehicle
        if not 1 <= i <= self.n:
            raise DecodeError(f"HealthMsg.vehicle: {i} is not a vehicle of this fleet")
        for link in msg.links:
            m = self._link_index.get((link.peer, i))
            if m is None:
                continue
            prev_rx, prev_lost = self._link_prev.get(m, (0, 0))
            d_rx, d_lost = link.received - prev_rx, link.lost - prev_lost
            if d_rx + d_lost > 0:
                self.loss[m] = d_lost / (d_rx + d_lost)
            self._link_prev[m] = (link.received, link.lost)
            self.age50[m] = link.age_p50 * 1e3
            self.age99[m] = link.age_p99 * 1e3
        self.jitter[i - 1] = float(msg.extra.get("lateness_p99_ms", 0.0))
        self.misses[i - 1] = float(msg.late_steps)
        if msg.extra.get("final"):
            self.final_health.add(i)
        self._network_dirty = True
        self._color_links()

    def _link_level(self, m: int) -> int:
        """0 unknown, 1 good, 2 degraded, 3 bad."""
        loss, age = self.loss[m], self.age99[m]
        if math.isnan(loss) and math.isnan(age):
            return 0
        period_ms = self.run.sample_period / self.run.time_scale * 1e3
        if (loss == loss and loss >= 0.2) or (age == age and age > 5 * period_ms):
            return 3
        if (loss == loss and loss >= 0.02) or (age == age and age > 2 * period_ms):
            return 2
        return 1

    def _color_links(self) -> None:
        lg = self.logger
        if lg is None:
            return
        palette = [layout.UNKNOWN, layout.GOOD, layout.WARN, layout.BAD]
        lost = {int(key.rsplit("/", 1)[1]) for key in self._lost_keys() if "/alive/vehicle/" in key}
        for e, (i, j) in enumerate(self.facts.edges):
            if i in lost or j in lost:
                level = 3
            else:
                level = max(
                    self._link_level(self._link_index[(i, j)]),
                    self._link_level(self._link_index[(j, i)]),
                )
            lg.link_colors[e] = palette[level]

    def _lost_keys(self) -> list[str]:
        return [k for k, state in self._states.items() if state == layout.LOST]

    def _log_network(self) -> None:
        lg = self.logger
        assert lg is not None
        k = max(self.newest_k, 0)
        if any(self._latency[j] for j in range(self.n)):
            lat = np.array([np.mean(v) * 1e3 if v else np.nan for v in self._latency])
            lg.series(layout.LATENCY, k, lat)
            self._latency = [[] for _ in range(self.n)]
        if not self._network_dirty:
            return
        self._network_dirty = False
        if len(self.loss):
            lg.series(layout.LINK_LOSS, k, self.loss)
            lg.series(layout.LINK_AGE_P50, k, self.age50)
            lg.series(layout.LINK_AGE_P99, k, self.age99)
        lg.series(layout.JITTER, k, self.jitter)
        lg.series(layout.DEADLINE_MISSES, k, self.misses)
        if self._physics_misses is not None:
            lg.series(layout.PHYSICS_MISSES, k, [self._physics_misses])

    def _role_of(self, key: str) -> tuple[str, int] | None:
        pk = self._parse(key)
        if pk is None or pk.kind is not KeyKind.ALIVE or pk.role is None:
            return None
        index = int(pk.vehicle or 0)
        if pk.role is Role.VEHICLE and not 1 <= index <= self.n:
            return None  # not a vehicle of this fleet's layout
        return pk.role.value, index

    def _on_alive(self, key: str) -> None:
        got = self._role_of(key)
        if got is None or self.logger is None:
            return
        role, index = got
        self._states[key] = layout.ALIVE
        if role in ("dashboard", "launcher"):
            return
        k = max(self.newest_k, 0)
        self.logger.process_state(k, role, index, layout.ALIVE)
        if role == "vehicle":
            self.logger.vehicle_state(k, index, layout.ALIVE)
            self.est_rows.expected[index - 1] = True
            self.ctl_rows.expected[index - 1] = True
        self._color_links()

    def _on_lost(self, key: str) -> None:
        got = self._role_of(key)
        if got is None or self.logger is None:
            return
        role, index = got
        if role == "dashboard":
            return
        # What the process said before it went (its final health) may still be waiting.
        self._drain(MAX_BATCH)
        finished = self.run_complete or (role == "vehicle" and index in self.final_health)
        state = layout.DONE if finished else layout.LOST
        self._states[key] = state
        k = max(self.newest_k, 0)
        if role == "launcher":
            if not finished:
                self._say("launcher lost", "WARN")
            return
        self.logger.process_state(k, role, index, state)
        name = f"{role} {index}" if role == "vehicle" else role
        if state == layout.LOST:
            t = k * self.run.sample_period
            self._say(f"{name} LOST at t = {t:.2f} s (step {k})", "ERROR")
        if role == "vehicle":
            self.logger.vehicle_state(k, index, state)
            self.est_rows.expected[index - 1] = False
            self.ctl_rows.expected[index - 1] = False
        self._color_links()

    # --- the report ---------------------------------------------------------------------

    def report(self, error: str | None = None) -> dict[str, Any]:
        """The dashboard's own counters (``dashboard.json``; ``summary.json["dashboard"]``)."""
        wall = time.monotonic() - self._t_ready if self._t_ready else 0.0
        cpu = time.process_time() - self._cpu_ready if self._t_ready else 0.0
        stats = self.logger.stats.as_dict() if self.logger else {}
        c = self.counts.as_dict()
        c["ignored_sensor"] = _count_value(self._ignored)
        return {
            "sink": self.spec.sink,
            "recording": self.spec.rrd_path or None,
            "recording_name": self.spec.recording,
            "viewer_url": self.sink.viewer_url if self.sink else None,
            "grpc_url": self.sink.grpc_url if self.sink else None,
            "error": error,
            "samples": c,
            "backlog_max": self.backlog_max,
            "lag_max_ms": self.lag_max_s * 1e3,
            "rows_completed_late": self.est_rows.corrections + self.ctl_rows.corrections,
            "downsample_max": self.factor_max,
            "downsample_changes": self.factor_changes,
            "events": self.events[-50:],
            "ticks": len(self.tick_s_values),
            "tick": _pcts_ms(list(self.tick_s_values)),
            "logger": stats,
            "wall_s": wall,
            "cpu_s": cpu,
            "cpu_share": cpu / wall if wall > 0 else None,
            "values_per_s": stats.get("values", 0) / wall if wall > 0 else None,
            "rerun_sdk": rr.__version__,
            "pid": os.getpid(),
        }

    def _write_report(self, error: str | None = None) -> None:
        if not self.spec.report_path:
            return
        out = Path(self.spec.report_path)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.report(error), indent=1, default=float))
        tmp.replace(out)
