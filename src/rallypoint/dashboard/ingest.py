"""What the dashboard does with everything it hears, from the Zenoh callback to the logger.

Receiving is split from logging. Zenoh's thread only appends ``(receive time, key,
payload)`` to an inbox (a deque; no per-sample wake-up of the event loop). Every tick
(``tick_s`` of wall time) :meth:`DashboardIngest.tick` drains the inbox, decodes, assembles
per-step rows of all N vehicles (:class:`~rallypoint.dashboard.step_rows.StepRows`) and
hands them to :class:`~rallypoint.dashboard.logger.DashboardLogger`, which sends one
``send_columns`` per entity. If the oldest waiting sample has waited longer than
``max_lag_s``, the dashboard is behind: it says so (an event, a line in its log, the
``/dashboard/downsample`` series) and logs only every m-th step (m doubling up to 64) until
it has caught up, rather than lagging forever. The fleet's liveliness (processes alive,
done or lost) and its network health are shown from here too.

No Zenoh session and no process here: :class:`~rallypoint.dashboard.node.DashboardNode`
adds those.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import deque

import numpy as np
import zenoh

from rallypoint.dashboard import layout
from rallypoint.dashboard.fast_decode import fast_control, peek_k
from rallypoint.dashboard.layout import LayoutFacts
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.network_health import NetworkHealth
from rallypoint.dashboard.sample_counts import SampleCounts
from rallypoint.dashboard.step_rows import StepRows
from rallypoint.runtime.briefs import DashboardBrief
from rallypoint.runtime.clock import RealtimeClock
from rallypoint.wire.codec import MESSAGE_FOR_KIND, decode
from rallypoint.wire.fast import estimate_fields, share_fields
from rallypoint.wire.keys import KeyKind, Keys, ParsedKey, Role, UnknownKey
from rallypoint.wire.messages import (
    CommandMsg,
    ControlMsg,
    DecodeError,
    HealthMsg,
    MembersMsg,
    Message,
    ReferenceMsg,
    StartMsg,
    StopMsg,
    TruthMsg,
)

__all__ = [
    "MAX_BACKLOG",
    "MAX_BATCH",
    "MAX_FACTOR",
    "ROW_MAX_AGE_S",
    "STEP_KINDS",
    "DashboardIngest",
    "facts_from_brief",
    "share_columns",
]

ROW_MAX_AGE_S = 0.5
"""A per-step row still missing a vehicle after this long is written with NaN there."""
MAX_FACTOR = 64
MAX_BATCH = 60_000
"""Most samples handled per tick (the loop stays responsive; the rest waits)."""
MAX_BACKLOG = 2_000_000
"""Beyond this many waiting samples the oldest are dropped unseen (and counted)."""
STEP_KINDS = frozenset({KeyKind.TRUTH, KeyKind.ESTIMATE, KeyKind.CONTROL, KeyKind.REFERENCE})
#: step kinds whose stamp is peeked before decoding whatever their encoding
_PEEK_FIRST = frozenset({KeyKind.TRUTH, KeyKind.REFERENCE})
_FAST = b"\xc1"  # byte 0 of a fast record (wire.fast.FAST_TAG): its stamp is peeked cheaply


def ordinal(n: int) -> str:
    """``1st``, ``2nd``, ``3rd``, ``4th``, ``11th``, ``12th``, ``22nd`` ..."""
    if n % 100 in (11, 12, 13):
        return f"{n}th"
    suffix = {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def share_columns(
    shares: tuple[str, ...], nz: int
) -> tuple[int | None, int | None, tuple[int, ...] | None]:
    """Where a law's share holds x̂, v̂ and ẑ_1 … ẑ_nz: the columns named ``x``, ``v``,
    ``z1`` … ``z<nz>`` (None where it has none; ẑ only if it has all nz), as the
    one-process reference reads them (:func:`rallypoint.model.law_reference.simulate_law`)."""
    where = {name: c for c, name in enumerate(shares)}
    zs = [where.get(f"z{m + 1}") for m in range(nz)]
    z_cols = tuple(c for c in zs if c is not None)
    return where.get("x"), where.get("v"), z_cols if len(z_cols) == nz and nz else None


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
        stop_interval=_interval(spec.stop_interval),
    )


def _interval(value: list[float] | None) -> tuple[float, float] | None:
    """A brief's [p05, p95] as the layout's pair (None: none, or not a pair)."""
    if value is None or len(value) != 2:
        return None
    return float(value[0]), float(value[1])


class DashboardIngest:
    """The dashboard's data path: inbox, decoding, rows, counters, liveliness, health.

    ``logger`` is set by whoever opens the recording; :meth:`tick` needs it.
    """

    def __init__(self, spec: DashboardBrief, *, tick_s: float) -> None:
        self.spec = spec
        self.run = spec.run
        self.tick_s = tick_s
        self.facts = facts_from_brief(spec)
        self.n = self.run.n
        self.keys = Keys(self.run.fleet)
        self.counts = SampleCounts()
        self.inbox: deque[tuple[int, str, bytes]] = deque()
        self._ignored = itertools.count()
        self._parsed: dict[str, ParsedKey | None] = {}
        self.C_d = tuple(float(c) for c in spec.C_d)
        #: a user law's share names (docs/laws.md): its estimate keys carry shares records,
        #: read by width; empty: estimate records (the built-in laws), the hot path
        self.shares = tuple(str(s) for s in spec.shares)
        self._share_width = len(self.shares)
        self._share_cols = share_columns(self.shares, len(self.C_d))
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
        #: vehicles the physics dropped from the fleet (``continue``): id -> step
        self.dropped: dict[int, int] = {}
        self.newest_ns = 0
        self.run_complete = False
        self.clock: RealtimeClock | None = None
        self.final_health: set[int] = set()
        self.events: list[str] = []
        self._states: dict[str, str] = {}  # liveliness key -> alive | done | lost
        self.network = NetworkHealth(self.facts, self.run)
        self.logger: DashboardLogger | None = None

    # --- receiving (zenoh thread) --------------------------------------------------------

    def _on_zenoh(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key.endswith("/sensor"):
            next(self._ignored)
            return
        self.inbox.append((time.monotonic_ns(), key, sample.payload.to_bytes()))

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
                f"logging every {ordinal(self.factor)} step",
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
                + ("every step" if self.factor == 1 else f"every {ordinal(self.factor)} step"),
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
            if (
                self.factor > 1
                and kind in STEP_KINDS
                and (payload[:1] == _FAST or kind in _PEEK_FIRST)
            ):
                # Behind: drop the steps not logged before decoding them. A msgpack estimate
                # or control is decoded first instead (one unpack, not two) and dropped below.
                k = peek_k(payload)
                if k is not None and k % self.factor:
                    c.downsampled += 1
                    return
            if kind is KeyKind.ESTIMATE:
                if self._share_width:
                    self._on_share(pk, payload, t_ns)
                    return
                # wire's estimate decoder: a fast record, else the general codec; the id
                # the record names must be the key's
                vehicle, k, _t, x, v, z, _u = estimate_fields(payload, pk.vehicle or 0)
                if self.factor > 1 and k % self.factor:
                    c.downsampled += 1
                else:
                    self._on_estimate(pk, vehicle, k, x, v, z, t_ns)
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
            self.network.latency(i, (t_ns - due) / 1e9)

    def _on_share(self, pk: ParsedKey, payload: bytes, t_ns: int) -> None:
        """A user law's share on vehicle i's estimate key: shown as the estimate x̂, v̂ where
        the law shares floats named ``x``, ``v`` (else NaN), d̂ = C_d ẑ from ``z1`` …
        ``z<nz>`` (else NaN). A record of another width or vehicle is a DecodeError."""
        i = pk.vehicle
        if i is None or not 1 <= i <= self.n:
            raise DecodeError(f"SharesMsg: the key of vehicle {i}, not one of 1..{self.n}", "key")
        k, share = share_fields(payload, i, self._share_width)
        if self.factor > 1 and k % self.factor:
            self.counts.downsampled += 1
            return
        xc, vc, zc = self._share_cols
        x = share[xc] if xc is not None else math.nan
        v = share[vc] if vc is not None else math.nan
        dh = (
            sum(cd * share[c] for cd, c in zip(self.C_d, zc, strict=True))
            if zc is not None
            else math.nan
        )
        if not self.est_rows.put(k, i - 1, (x, v, dh), t_ns):
            self.counts.late += 1
        if self.clock is not None and k >= 1:
            due = self.clock.deadline_mono_ns(k - 1)
            self.network.latency(i, (t_ns - due) / 1e9)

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
        elif isinstance(msg, MembersMsg):
            for j, k in zip(msg.lost, msg.since, strict=True):
                if j not in self.dropped:
                    self.dropped[j] = k
                    self._say(f"vehicle {j} dropped from the fleet from step {k}", "WARN")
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
        self.network.on_health(msg, physics=physics)
        if physics:
            return
        if msg.extra.get("final"):
            self.final_health.add(msg.vehicle)
        self._color_links()

    def _color_links(self) -> None:
        lg = self.logger
        if lg is None:
            return
        lost = {int(key.rsplit("/", 1)[1]) for key in self._lost_keys() if "/alive/vehicle/" in key}
        self.network.color_links(lg, lost)

    def _lost_keys(self) -> list[str]:
        return [k for k, state in self._states.items() if state == layout.LOST]

    def _log_network(self) -> None:
        lg = self.logger
        assert lg is not None
        self.network.log(lg, max(self.newest_k, 0))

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
