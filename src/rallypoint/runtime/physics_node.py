"""The physics process: the only holder of the truth (states, disturbances).

Each step it publishes every vehicle's relative output y_ri[k] (docs/algorithm.md §1) and the
truth (for the dashboard and the launcher), then advances the plant exactly
(docs/algorithm.md §6: the augmented plant is linear, so e^{A_o τ} with u held is exact).

Lockstep: after sensor[k] it waits for all controls[k] (and the leader's reference for
k+1), then steps by T_s — the sampled reference, bit for bit. Realtime: at every sample
instant it advances each vehicle through the period with the control that was in force,
switching at the moment a new control arrived (quantised to T_s/64), so a late actuation
is applied late rather than lost.

Controls (and the leader's reference) are decoded once, by :mod:`rallypoint.wire.fast`
(fast record or the general codec), the vehicle id bound to each control key when the
node is built; the trust rules (runtime/trust.py) then apply as to any input.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

import numpy as np

from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.sampled import zoh_blocks
from rallypoint.runtime.briefs import PhysicsBrief, topology_of
from rallypoint.runtime.clock import LoopStats, RealtimeClock
from rallypoint.runtime.fault_script import FaultScript
from rallypoint.runtime.impairment import FaultInjector, link_seed, params_from_dict
from rallypoint.runtime.lockstep_link import LockstepLink
from rallypoint.runtime.mailbox import NewestMailbox
from rallypoint.runtime.node_io import physics_io
from rallypoint.runtime.participant import (
    Participant,
    lockstep_linger,
    lockstep_watch,
)
from rallypoint.runtime.physics_health import physics_health
from rallypoint.runtime.transport import Transport
from rallypoint.runtime.trust import check_stamp, check_values
from rallypoint.wire.codec import encode_truth
from rallypoint.wire.fast import control_fields, pack_sensor, reference_fields
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    DecodeError,
    LostMsg,
    MembersMsg,
    Message,
)

__all__ = ["LEADER", "MEMBERS_REPEAT", "QUANTA", "PhysicsNode"]

QUANTA = 64  # realtime actuation switch times are rounded to T_s / QUANTA
LEADER = -1
#: realtime: stamps per vehicle whose first control is kept, to spot a second sender
RECENT_CONTROLS = 16
#: steps after a loss on which the membership is published again (with its sensors), so a
#: lost copy costs nobody the run; it is cumulative and idempotent
MEMBERS_REPEAT = 20


class PhysicsNode:
    """The plant of all N vehicles."""

    def __init__(
        self,
        spec: PhysicsBrief,
        on_stop: Callable[[str], None] | None = None,
        transport: Transport | None = None,
        *,
        steps_on_loop: bool = False,
    ) -> None:
        #: the network (a Zenoh session from the brief's settings unless given one)
        self.transport = transport
        #: realtime steps as timers of the event loop, not on a thread of their own: for a
        #: host whose loop keeps virtual time (runtime/virtual_clock.py)
        self.steps_on_loop = steps_on_loop
        self.spec = spec
        self.on_stop = on_stop
        self.run = spec.run
        self.law = spec.gains.law(spec.run.sample_period)
        self.topology = topology_of(spec)
        self.fleet = FleetMatrices.build(self.law.design, self.topology)
        self.state = np.array(spec.plant0, dtype=np.float64)
        self.n = self.run.n
        self.u = np.zeros(self.n)
        self.box: NewestMailbox[float] = NewestMailbox(depth=8)
        self.x0 = 0.0
        # realtime: per vehicle, (offset quanta within the current period, u) switches
        self.switches: list[list[tuple[int, float]]] = [[] for _ in range(self.n)]
        self.applied_k = np.full(self.n, -1)
        #: realtime, per vehicle: the first control heard for each recent stamp
        self._recent_u: list[dict[int, float]] = [{} for _ in range(self.n)]
        #: realtime: vehicle i -> controls that differed from the first one of their stamp
        self.control_conflicts: dict[int, int] = {}
        self.late_controls = 0
        #: steps the plant advanced with some vehicle's control for the step not in (lost or
        #: late: its last control held) — the physics' HealthMsg.missed_inputs
        self.missed_inputs = 0
        self._clock: RealtimeClock | None = None
        # control-loop latency: vehicle i's sensor[k] put -> its control[k] back here
        self._sensor_sent_ns: dict[int, list[int]] = {}
        self.loop_latency_ns: list[int] = []
        self._zoh_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._switch_tables: tuple[np.ndarray, np.ndarray] | None = None
        self._period_k = 0  # realtime: the open period [t_k, t_k+1) controls now land in
        self._vehicle_ids = list(range(1, self.n + 1))
        keys = Keys(self.run.fleet)
        #: control key -> its vehicle id, bound once: a control names the vehicle of its key
        self._control_ids = {keys.control(i): i for i in self._vehicle_ids}
        self.script = FaultScript(spec.run.faults, "physics")
        # Receiver-side impairment of the control links (network.impair_control).
        self.imp: dict[int, FaultInjector] = {}
        for name, prm in spec.impair.items():
            i = int(name.partition(":")[2])
            seed = link_seed(spec.run.seed, "control", i, 0)
            self.imp[i] = FaultInjector(params_from_dict(prm), seed, spec.run.sample_period)
        # Lockstep inputs (every control link, and the leader's reference), in stamp order.
        sources = [*self._vehicle_ids, *([LEADER] if self.run.has_leader else [])]
        ts = spec.run.sample_period
        self.links: dict[int, LockstepLink[float]] = {
            s: LockstepLink(ts, self.imp.get(s)) for s in sources
        }
        self._part: Participant | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._finished: asyncio.Event | None = None
        self._started = False
        self.published = -1  # last step whose sensors went out (lockstep)
        self._stats = LoopStats(None)
        self._put_sensor: list[Callable[[bytes], None]] = []
        self._put_truth: Callable[[bytes], None] = lambda _p: None
        self._put_members: Callable[[Message], None] = lambda _m: None
        #: vehicles dropped from the fleet (``continue``): id -> the step K from which the
        #: graph is without them (docs/runtime.md "Vehicle loss")
        self.lost: dict[int, int] = {}
        self._index_active()
        self._members_due = 0
        self.controls_from_lost = 0

    def _on_lost(self, msg: LostMsg, _key: str, _now: int) -> None:
        """The launcher says: go on without vehicle j. The physics, which alone paces the
        steps, picks the step K from which the graph is without j and tells everyone.

        Lockstep, K = (last sensors published) + 1: the fleet is waiting for j's control of
        the published step, which a dead j never sends; its actuator is zero for that step
        and the sensors of step K leave without j's edges, so the choice is the same in
        every run of a scripted fault. Realtime, K is the next period."""
        assert self._part is not None
        self._part.check_token("LostMsg", msg.token)
        j = msg.vehicle
        if not 1 <= j <= self.n:
            raise DecodeError(f"LostMsg.vehicle: expected 1..{self.n}, got {j}", "value")
        with self._part.lock:
            if j in self.lost:
                self._put_members(self._members_msg())  # a repeat: say it again, nothing more
                return
            since = (self.published if self._clock is None else self._period_k) + 1
            self.lost[j] = max(since, 1)
            self.u[j - 1] = 0.0  # a dead computer commands nothing: the actuator is zeroed
            self.switches[j - 1].clear()
            self.fleet = FleetMatrices.build(
                self.law.design, self.topology.without_edges_of(i - 1 for i in self.lost)
            )
            self._members_due = MEMBERS_REPEAT
            self._index_active()
            self._put_members(self._members_msg())
            print(f"physics: going on without vehicle {j} from step {self.lost[j]}", flush=True)
            if self._clock is None:
                self._lockstep_advance()

    def _members_msg(self) -> MembersMsg:
        ids = sorted(self.lost)
        return MembersMsg(tuple(ids), tuple(self.lost[i] for i in ids), self.run.run_token)

    def _index_active(self) -> None:
        """Cache the vehicles still in the fleet and their control links (on a loss): the
        lockstep readiness check runs on every control's arrival."""
        self._active_ids = tuple(i for i in self._vehicle_ids if i not in self.lost)
        self._active_links = tuple(self.links[i] for i in self._active_ids)

    def _on_control(self, payload: bytes, key: str, now: int) -> None:
        """Vehicle i's control, decoded once (a fast record, or the general codec's).

        i is the id of the key it came on, bound when the fleet's keys were made (a key of no
        vehicle of this fleet binds none); the record must name it."""
        i = self._control_ids.get(key, 0)
        vehicle, k, _t, u = control_fields(payload)
        if vehicle != i:
            raise DecodeError(
                f"ControlMsg.vehicle: expected {i or 'a vehicle of this fleet'} (the key's id), "
                f"got {vehicle}",
                "key",
            )
        check_stamp("ControlMsg", k, self._step_now())
        check_values("ControlMsg.u", (u,), self.run.value_bound)
        if i in self.lost:
            self.controls_from_lost += 1  # a dropped vehicle that woke up: not obeyed
            return
        sent = self._sensor_sent_ns.get(k)
        # 0: a control computed before its sensor left (a realtime hold-last step) — no loop.
        if sent is not None and 0 < sent[i - 1] <= now and len(self.loop_latency_ns) < 1_000_000:
            self.loop_latency_ns.append(now - sent[i - 1])
        if self._clock is None:
            self._lockstep_input(i, k, u, now)
            return
        imp = self.imp.get(i)
        if imp is None:
            self._apply_realtime(i, k, u, now)
            return
        assert self._part is not None and self._loop is not None
        with self._part.lock:
            copies = imp.decide(k * self.run.sample_period)
        for d in copies:
            if d <= 0.0:
                self._apply_realtime(i, k, u, now)
            else:
                self._loop.call_soon_threadsafe(self._later, d / self.run.time_scale, i, k, u)

    def _later(self, wall_s: float, i: int, k: int, u: float) -> None:
        """On the loop: apply a delayed control when its (injected) delay has passed."""
        assert self._loop is not None
        self._loop.call_later(wall_s, lambda: self._apply_realtime(i, k, u, time.monotonic_ns()))

    def _apply_realtime(self, i: int, k: int, u: float, now: int) -> None:
        """Switch vehicle i to control u at its arrival time within the open period.

        A control that arrives after the period it belongs to (k < the open period, or past
        the open period's end before the physics woke up) is a late actuation: applied late,
        and counted."""
        assert self._part is not None and self._clock is not None
        with self._part.lock:
            recent = self._recent_u[i - 1]
            first = recent.setdefault(k, u)
            if first != u:  # a second, different control for one stamp: two senders on i's key
                self.control_conflicts[i] = self.control_conflicts.get(i, 0) + 1
            elif len(recent) > RECENT_CONTROLS:
                del recent[next(iter(recent))]
            if k <= self.applied_k[i - 1]:
                return  # older than what is in force
            self.applied_k[i - 1] = k
            due = self._clock.deadline_mono_ns(self._period_k)
            q = int((now - due) * QUANTA / self._clock.period_ns)
            if k < self._period_k or q >= QUANTA:
                self.late_controls += 1
            self.switches[i - 1].append((min(max(q, 0), QUANTA), u))

    def _step_now(self) -> int:
        """The step an honest sender's stamps are measured against (runtime/trust.py)."""
        return max(self.published, 0) if self._clock is None else self._period_k

    def _on_reference(self, payload: bytes, _key: str, now: int) -> None:
        k, _t, x0 = reference_fields(payload)
        # The leader publishes reference k+1 on truth k: one step more than a vehicle.
        check_stamp("ReferenceMsg", k, self._step_now() + 1)
        check_values("ReferenceMsg.x0", (x0,), self.run.value_bound)
        if self._clock is None:
            self._lockstep_input(LEADER, k, x0, now)
        else:
            assert self._part is not None
            with self._part.lock:
                self.box.put(LEADER, k, x0, now)

    def _zoh(self, quanta: int) -> tuple[np.ndarray, np.ndarray]:
        if quanta not in self._zoh_cache:
            tau = self.run.sample_period * quanta / QUANTA
            phi, integ = zoh_blocks(self.law.design.A_o, tau)
            self._zoh_cache[quanta] = (phi, integ @ self.law.design.B_u)
        return self._zoh_cache[quanta]

    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Per switch instant q: the exact effect over one period of the old control held
        for q/QUANTA of it and the new one for the rest, e^{A(T-τ)}Γ(τ) and Γ(T-τ)."""
        if self._switch_tables is None:
            phi_full = self._zoh(QUANTA)[0]
            old = np.empty((QUANTA + 1, phi_full.shape[0]))
            new = np.empty_like(old)
            for q in range(QUANTA + 1):
                old[q] = self._zoh(QUANTA - q)[0] @ self._zoh(q)[1]
                new[q] = self._zoh(QUANTA - q)[1]
            self._switch_tables = (old, new)
        return self._switch_tables

    def _advance_realtime(self) -> None:
        """Integrate every vehicle through the period just ended, control switches included.

        Vehicles with no new control, or exactly one (the usual case), advance together in
        one vectorised exact step; several switches in one period take the general path."""
        counts = [len(sw) for sw in self.switches]
        held = [i for i in range(self.n) if counts[i] == 0]
        if held and (not self.lost or any(i + 1 not in self.lost for i in held)):
            self.missed_inputs += 1  # a vehicle's control of the period did not come in it
        if held:  # no new control this period: one exact step with u held, all at once
            self.state[held] = self.law.plant_step(self.state[held], self.u[held])
        one = [i for i in range(self.n) if counts[i] == 1]
        if one:
            old, new = self._tables()
            qs = np.array([self.switches[i][0][0] for i in one])
            u_new = np.array([self.switches[i][0][1] for i in one])
            idx = np.array(one)
            self.state[idx] = (
                self.state[idx] @ self._zoh(QUANTA)[0].T
                + old[qs] * self.u[idx, None]
                + new[qs] * u_new[:, None]
            )
            self.u[idx] = u_new
            for i in one:
                self.switches[i].clear()
        for i in range(self.n):
            sw = self.switches[i]
            if not sw:
                continue
            pos = 0
            s = self.state[i]
            for q, u in sorted(sw, key=lambda e: e[0]):
                if q > pos:
                    phi, gam = self._zoh(q - pos)
                    s = phi @ s + gam * self.u[i]
                    pos = q
                self.u[i] = u
            if pos < QUANTA:
                phi, gam = self._zoh(QUANTA - pos)
                s = phi @ s + gam * self.u[i]
            self.state[i] = s
            sw.clear()

    def _messages(self, k: int) -> tuple[list[bytes], bytes]:
        """Step k's sensor records and truth payload, from the state at t_k (lock held):
        packed straight from the arrays, no message objects on the way (docs/wire.md)."""
        t = k * self.run.sample_period
        x, v = self.state[:, 0], self.state[:, 1]
        yr = self.fleet.sensor_readings(x, v, self.x0)
        sensors = [pack_sensor(k, t, y) for y in yr.tolist()]
        d = self.state[:, 2:] @ self.law.design.shape.C_d
        return sensors, encode_truth(k, t, x, v, d)

    def _send(self, k: int, sensors: list[bytes], truth: bytes) -> None:
        """Publish step k: every sensor first (the control loops wait on them), then truth.

        Needs no lock: realtime, the controls that arrive meanwhile are applied at once."""
        sent = self._sensor_sent_ns[k] = [0] * self.n
        self._sensor_sent_ns.pop(k - 8, None)
        for i, payload in enumerate(sensors):
            sent[i] = time.monotonic_ns()
            self._put_sensor[i](payload)
        self._put_truth(truth)
        if self._members_due > 0:
            self._members_due -= 1
            self._put_members(self._members_msg())

    def _publish(self, k: int) -> None:
        self._send(k, *self._messages(k))

    # --- lockstep: driven from the zenoh threads ----------------------------------------

    def _lockstep_input(self, source: int, k: int, value: float, now: int) -> None:
        assert self._part is not None
        with self._part.lock:
            if not self.links[source].arrive(k, value, now):
                counters = self.box.counters(source)
                counters.received += 1
                counters.duplicates += 1
            self._lockstep_advance()

    def _release(self, k: int) -> None:
        """Lockstep, lock held: inputs whose (virtual) delivery step has come join the box."""
        for source, link in self.links.items():
            for stamp, value, now in link.release(k):
                self.box.put(source, stamp, value, now)

    def _have(self, source: int, k: int) -> bool:
        return self.links[source].complete(k)

    def _lockstep_advance(self) -> None:
        """Publish step 0, then step the plant whenever every control[k] is in (lock held)."""
        run = self.run
        while self._started and self.published < run.steps:
            k = self.published
            if self.script:
                self.script.check(k + 1)
            if k >= 0:
                for link in self._active_links:  # a loop, no generator per control
                    if link.next <= k:  # LockstepLink.complete, inlined
                        return
                if run.has_leader and not self._have(LEADER, k + 1):
                    return
                t0 = time.monotonic_ns()
                self._release(k)
                missed = False
                for i in self._active_ids:
                    got = self.box.take(i, k)  # newest delivered by now (hold-last)
                    if got is None:
                        missed = True
                        continue
                    missed |= got.k != k
                    self.u[i - 1] = float(got.value)
                self.missed_inputs += missed
                self.state = self.law.plant_step(self.state, self.u)
                self._stats.record(k, t0, time.monotonic_ns())
            elif run.has_leader and not self._have(LEADER, 0):
                return
            if run.has_leader:
                self._release(k + 1)
                ref = self.box.take(LEADER, k + 1)
                self.x0 = float(ref.value) if ref is not None else self.x0
            self._publish(k + 1)
            self.published = k + 1
        if self.published >= run.steps and self._loop is not None and self._finished is not None:
            self._loop.call_soon_threadsafe(self._finished.set)

    async def run_async(self) -> int:
        """Run the whole mission; returns a process exit code."""
        run = self.run
        async with Participant(run, "physics", 0, self.on_stop, self.transport) as part:
            self._part = part
            self._loop = asyncio.get_running_loop()
            self._finished = asyncio.Event()
            io = physics_io(part.keys, self.spec)  # every key below is a declared port
            remember = 2 if run.clock == "lockstep" else 0  # re-sent when the fleet is quiet
            self._put_sensor = [
                part.raw_publisher(io.key(f"sensor:{i + 1}"), remember=remember)
                for i in range(self.n)
            ]
            self._put_truth = part.raw_publisher(io.key("truth"), remember=remember)
            put_health = part.publisher(io.key("health"))
            self._put_members = part.publisher(io.key("members"), remember=remember)
            part.on_direct_raw(io.key("controls"), self._on_control)
            part.on_direct(io.key("lost"), LostMsg, self._on_lost)
            if run.has_leader:
                part.on_direct_raw(io.key("reference"), self._on_reference)
            peers = [part.peer_alive("vehicle", i + 1) for i in range(self.n)]
            if run.has_leader:
                peers.append(part.peer_alive("leader"))
            if run.dashboard:
                peers.append(part.peer_alive("dashboard"))
            await part.ready(peers, timeout=60.0)
            # Warm the numeric paths so step 0 is not late.
            self.fleet.sensor_readings(self.state[:, 0], self.state[:, 1], 0.0)
            encode_truth(0, 0.0, self.state[:, 0], self.state[:, 1], self.state[:, 0])
            self.law.plant_step(self.state[:1], self.u[:1])
            start = await part.wait_start(timeout=120.0)
            ts = run.sample_period
            ok = True
            stats = self._stats
            try:
                if run.clock == "lockstep":
                    stats = self._stats = LoopStats(None)
                    with part.lock:
                        self._started = True
                        self._lockstep_advance()
                    ok = await lockstep_watch(part, self._finished, lambda: self.published)
                else:
                    clock = RealtimeClock(start.epoch_ns, ts, run.time_scale)
                    self._clock = clock
                    stats = LoopStats(clock)
                    self._tables()
                    await self._run_realtime(clock, stats, part)
            except asyncio.CancelledError:
                # Stopped before the end (the launcher, a signal): the counts still go out,
                # a stalled fleet's conflicts and rejects among them (summary.json).
                with part.lock:
                    put_health(physics_health(self, stats, part))
                await asyncio.sleep(0.2)
                raise
            put_health(physics_health(self, stats, part))
            if run.clock == "lockstep" and ok:
                await lockstep_linger(part)
            await asyncio.sleep(0.2)
        return 0 if ok else 1

    async def _run_realtime(
        self, clock: RealtimeClock, stats: LoopStats, part: Participant
    ) -> None:
        """The realtime loop, on a thread of its own until the last step or a stop.

        The loop only sleeps to deadlines, integrates and publishes, none of which needs the
        event loop; on its own thread it wakes once per step instead of three times (timer
        thread, then the event loop): measured, 25 % less physics CPU at 10 vehicles."""
        halt = threading.Event()
        stop_watch = asyncio.ensure_future(part.stopped.wait())
        steps = (
            self._realtime_steps_on_loop(clock, stats, part)
            if self.steps_on_loop
            else asyncio.to_thread(self._realtime_steps, clock, stats, part, halt)
        )
        worker = asyncio.ensure_future(steps)
        try:
            await asyncio.wait({worker, stop_watch}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            halt.set()
            stop_watch.cancel()
            # The thread ends within one step once halted: wait for it before the session
            # closes, and let an error of its own propagate as the old in-loop code did.
            await asyncio.shield(worker)

    async def _realtime_steps_on_loop(
        self, clock: RealtimeClock, stats: LoopStats, part: Participant
    ) -> None:
        """:meth:`_realtime_steps` with the deadlines as the event loop's timers."""
        loop = asyncio.get_running_loop()
        for k in range(self.run.steps + 1):
            delay = clock.deadline_mono_ns(k) / 1e9 - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            self._realtime_step(k, stats, part)

    def _realtime_steps(
        self, clock: RealtimeClock, stats: LoopStats, part: Participant, halt: threading.Event
    ) -> None:
        """Steps 0..steps on deadlines (realtime thread): integrate the period just ended,
        then publish step k's sensors and truth."""
        for k in range(self.run.steps + 1):
            if clock.block_until(k, halt) is None:
                return
            self._realtime_step(k, stats, part)

    def _realtime_step(self, k: int, stats: LoopStats, part: Participant) -> None:
        """Step k: integrate the period just ended, then publish step k's sensors and truth."""
        if self.script:
            self.script.check(k)
        t0 = time.monotonic_ns()
        with part.lock:
            if k > 0:
                self._advance_realtime()  # the period [t_k-1, t_k) just ended
            self._period_k = k
            if self.run.has_leader:
                ref = self.box.newest(LEADER)
                self.x0 = float(ref.value) if ref is not None else self.x0
            sensors, truth = self._messages(k)
        self._send(k, sensors, truth)
        stats.record(k, t0, time.monotonic_ns())
