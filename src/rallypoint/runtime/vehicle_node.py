"""Vehicle i as a process: sense, read neighbours, compute, publish — every sample period.

Step k (docs/algorithm.md §6): take sensor[k] and every neighbour's share stamped k (and the
leader's reference for step k if the vehicle hears the leader), hand them to the vehicle's
law (:mod:`rallypoint.model.law`: whichever the brief names, the paper's or a user's), publish
control[k] and the share stamped k + 1 the law returned. The per-step messages travel as
fast records, decoded once (:mod:`rallypoint.wire.fast`); a vehicle process never imports
numpy (unless its law does).

A law that raises or returns something that is not finite fails the run, once: the vehicle
prints one line naming itself, the law and the step, stops stepping and exits 1; the rest of
the fleet is stopped by the supervisor (``fail``), and everything written so far stays.

The step runs on the zenoh thread that delivers its last missing input (under a lock): no
asyncio hand-over sits on the control loop's critical path. Realtime: if some input is still
missing at ``t_k + input_wait·T_s`` a deadline timer, armed only when a step is seen to be
incomplete (a wake-up costs ~0.2–0.4 ms of CPU here), runs the step hold-last and counts it;
the health tick catches anything else (docs/runtime.md, "Clocks"). Lockstep: the step waits
for its inputs, however long it takes.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from functools import partial

from rallypoint.model.law import (
    Heard,
    Inputs,
    Share,
)
from rallypoint.runtime.briefs import VehicleBrief
from rallypoint.runtime.clock import LoopStats, RealtimeClock
from rallypoint.runtime.fault_script import FaultScript, is_respawned
from rallypoint.runtime.impairment import FaultInjector, link_seed, params_from_dict
from rallypoint.runtime.law_seat import LawSeat
from rallypoint.runtime.lockstep_link import LockstepLink
from rallypoint.runtime.mailbox import NewestMailbox
from rallypoint.runtime.node_io import vehicle_io
from rallypoint.runtime.participant import (
    Participant,
    first_done,
    lockstep_linger,
    lockstep_watch,
)
from rallypoint.runtime.transport import Transport
from rallypoint.runtime.trust import check_stamp, check_values
from rallypoint.runtime.vehicle_health import vehicle_health
from rallypoint.wire.fast import (
    reference_fields,
    sensor_fields,
    share_fields,
)
from rallypoint.wire.messages import MembersMsg, Message

__all__ = ["HEALTH_EVERY_S", "LEADER", "SENSOR", "VehicleNode"]

_new = tuple.__new__  # a NamedTuple without its Python-level __new__ (half the cost)
SENSOR = 0  # mailbox source ids: 0 the sensor, j the neighbour j, -1 the leader
LEADER = -1
HEALTH_EVERY_S = 0.5

Put = Callable[[Message], None]
PutRaw = Callable[[bytes], None]


class VehicleNode:
    """One vehicle process."""

    def __init__(
        self,
        spec: VehicleBrief,
        on_stop: Callable[[str], None] | None = None,
        transport: Transport | None = None,
    ) -> None:
        #: the network (a Zenoh session from the brief's settings unless given one)
        self.transport = transport
        self.spec = spec
        self.on_stop = on_stop
        self.run = spec.run
        self.neighbours = spec.neighbours
        self.uses_leader = spec.run.has_leader and spec.b > 0
        #: the law, its state and its last share (runtime/law_seat.py)
        self.seat = LawSeat(spec, self.uses_leader)
        depth = max(8, self.seat.lag + 2)  # a lagged read at k − L: keep the newer stamps too
        self.box: NewestMailbox[float | Share] = NewestMailbox(depth=depth)
        self.ages: dict[int, deque[float]] = {j: deque(maxlen=2000) for j, _ in self.neighbours}
        self.ages[SENSOR] = deque(maxlen=2000)
        self.sources = (
            [SENSOR] + [j for j, _ in self.neighbours] + ([LEADER] if self.uses_leader else [])
        )
        #: neighbours dropped from the fleet (``continue``): j -> the step K from which
        #: they leave this vehicle's sums and innovation (docs/runtime.md "Vehicle loss")
        self.dropped: dict[int, int] = {}
        #: the step this process began at: 0, or where a respawned one joined the run
        self.first_step = 0
        self.missed_inputs = 0
        self.stale_steps = 0
        self.skipped_steps = 0
        ts = spec.run.sample_period
        self.lockstep = spec.run.clock == "lockstep"
        self.script = FaultScript(spec.run.faults, f"vehicle-{spec.id}")
        # Receiver-side impairment per input link, each with its own seeded stream.
        self.imp: dict[int, FaultInjector] = {}
        for name, prm in spec.impair.items():
            kind, _, peer = name.partition(":")
            src = SENSOR if kind == "sensor" else int(peer)
            seed = link_seed(spec.run.seed, kind, 0 if src == SENSOR else src, spec.id)
            self.imp[src] = FaultInjector(params_from_dict(prm), seed, reorder_extra=ts)
        # Lockstep: every input goes through a link that admits stamps in order and applies
        # its faults per stamp, so the run is the same whatever order the transport kept.
        self.links: dict[int, LockstepLink[float | Share]] = (
            {s: LockstepLink(ts, self.imp.get(s)) for s in self.sources} if self.lockstep else {}
        )
        self._link_list = tuple(self.links.values())
        # Control-loop state, guarded by the participant's lock once running.
        self.next_k: int | None = None  # None until the start message
        self._armed_k = -1  # realtime: newest step with a deadline timer armed
        self.stats: LoopStats | None = None
        self.clock: RealtimeClock | None = None
        self._put_control: PutRaw | None = None
        self._put_health: Put | None = None
        self._put_estimate: PutRaw | None = None
        self._part: Participant | None = None
        self._finished: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # --- inputs (zenoh threads) ---------------------------------------------------------

    def _on_sensor(self, payload: bytes, _key: str, now: int) -> None:
        k, _t, yr = sensor_fields(payload)
        check_stamp("SensorMsg", k, self._step_now(now))
        check_values("SensorMsg.yr", (yr,), self.run.value_bound)
        self._input(SENSOR, k, yr, now)

    def _on_estimate(self, j: int, payload: bytes, _key: str, now: int) -> None:
        """Neighbour j's estimate: j is bound at subscription, the record must name it."""
        k, share = share_fields(payload, j, self.seat.width)
        check_stamp("EstimateMsg", k, self._step_now(now))
        check_values("EstimateMsg", share, self.run.value_bound)
        self._input(j, k, share, now)

    def _on_reference(self, payload: bytes, _key: str, now: int) -> None:
        k, _t, x0 = reference_fields(payload)
        check_stamp("ReferenceMsg", k, self._step_now(now))
        check_values("ReferenceMsg.x0", (x0,), self.run.value_bound)
        self._input(LEADER, k, x0, now)

    def _on_members(self, msg: MembersMsg, _key: str, _now: int) -> None:
        """The physics says who has left the fleet and from which step (cumulative)."""
        assert self._part is not None
        self._part.check_token("MembersMsg", msg.token, "physics")
        for since in msg.since:
            check_stamp("MembersMsg.since", since, self._step_now())
        if self.spec.id in msg.lost:
            # We were given up for lost (hung past the lease, say): our estimates and controls
            # are ignored from now on, so stop rather than run a loop nobody listens to.
            self._part.leave("dropped from the fleet")
            return
        nbrs = {j for j, _ in self.neighbours}
        with self._part.lock:
            fresh = False
            for j, since in zip(msg.lost, msg.since, strict=True):
                if j in nbrs and j not in self.dropped:
                    self.dropped[j] = since
                    fresh = True
            if fresh:
                self._advance()

    def _active(self, source: int, k: int) -> bool:
        """Whether step k needs (and uses) this input: not a neighbour dropped by then."""
        since = self.dropped.get(source)
        return since is None or k < since

    def _step_now(self, now: int | None = None) -> int:
        """The step an honest sender's stamps are measured against (runtime/trust.py), at
        ``now`` (time.monotonic_ns; the present if None)."""
        k = self.next_k or 0
        clock = self.clock
        return k if self.lockstep or clock is None else max(k, clock.step_at(now))

    def _input(self, source: int, k: int, value: float | Share, now: int) -> None:
        assert self._part is not None
        if k >= self.run.steps:
            return  # the run's last stamps feed no step: ignore them (and count nothing)
        with self._part.lock:
            nk = self.next_k
            # Only stamp next_k can complete step next_k: every input is complete up to
            # next_k − 1, or that step would not have run (each clock's _ready).
            if self.lockstep:
                if not self.links[source].arrive(k, value, now):
                    counters = self.box.counters(source)
                    counters.received += 1
                    counters.duplicates += 1
                elif nk is not None and k <= nk:
                    self._run_ready()  # (lockstep has no period to be over)
                return
            imp = self.imp.get(source)
            if imp is None:
                self.box.put(source, k, value, now)
            else:
                self._impaired(imp, source, k, value, now)
            # The clock read now, under the lock, not at receipt: a step whose period ended
            # while its last input waited for the lock is skipped (_catch_up), never run late.
            clock = self.clock
            if nk is not None and clock is not None:
                if clock.step_at() > nk:
                    self._advance()  # the period is over: _catch_up skips it
                elif k == nk:
                    self._run_ready()
            self._arm_if_incomplete(source, k)

    def _arm_if_incomplete(self, source: int, k: int) -> None:
        """Lock held, after an input of stamp k: a step that this input should have completed
        but did not (sensor[k] without some estimate[k], or any stamp beyond the step) gets
        its deadline timer."""
        nk = self.next_k
        if nk is not None and nk < self.run.steps and (k > nk or (k == nk and source == SENSOR)):
            self._arm(nk)

    def _impaired(
        self, imp: FaultInjector, source: int, k: int, value: float | Share, now: int
    ) -> None:
        """Realtime, lock held: apply the link's faults, delays by timers (lockstep has its
        :class:`LockstepLink` per input)."""
        for d in imp.decide(k * self.run.sample_period):
            if d <= 0.0:
                self.box.put(source, k, value, now)
            elif self._loop is not None:
                wall = d / self.run.time_scale
                self._loop.call_soon_threadsafe(
                    self._loop.call_later, wall, self._deliver_late, source, k, value
                )

    def _deliver_late(self, source: int, k: int, value: float | Share) -> None:
        assert self._part is not None
        with self._part.lock:
            self.box.put(source, k, value, time.monotonic_ns())
            self._advance()
            self._arm_if_incomplete(source, k)

    def _release(self, k: int) -> None:
        """Lockstep: messages whose (virtual) delivery step has come join the mailbox."""
        for source, link in self.links.items():
            for stamp, value, now in link.release(k):
                self.box.put(source, stamp, value, now)

    # --- the control loop ---------------------------------------------------------------

    def _ready(self, k: int) -> bool:
        if self.lockstep:
            if not self.dropped:  # every link counts (LockstepLink.complete, inlined)
                for link in self._link_list:  # noqa: SIM110 - a loop, no generator per input
                    if link.next <= k:
                        return False
                return True
            return all(link.complete(k) for s, link in self.links.items() if self._active(s, k))
        # Realtime: the stamp itself, not a newer one — a stamp k+1 that overtook k must not
        # start step k on a held value while k may still come within the input wait.
        box = self.box
        if not self.dropped:
            for s in self.sources:  # noqa: SIM110 - a loop, no generator per input
                if box.get(s, k) is None:
                    return False
            return True
        return all(box.get(s, k) is not None for s in self.sources if self._active(s, k))

    def _advance(self) -> None:
        """Run every step whose inputs are complete (lock held)."""
        self._catch_up()
        self._run_ready()

    def _run_ready(self) -> None:
        """Run every step whose inputs are complete, the period not being over (lock held)."""
        while (
            self.seat.failure is None
            and self.next_k is not None
            and self.next_k < self.run.steps
            and self._ready(self.next_k)
        ):
            self._run_step(self.next_k)

    def _catch_up(self) -> None:
        """Realtime, lock held: never act on a period that is already over.

        A vehicle that fell a whole period behind (an overloaded host) would otherwise compute
        controls for the past and have them applied late — an actuation delay of many periods,
        which destabilises the loop. Instead it skips to the current step, carrying its
        observer forward open loop with the control the physics has been holding, publishes
        that estimate so its neighbours are not kept waiting, and counts the skipped steps.
        """
        if self.lockstep or self.clock is None or self.next_k is None or self.seat.failure:
            return
        now_k = min(self.clock.step_at(), self.run.steps - 1)
        if now_k <= self.next_k:
            return
        assert self._put_estimate is not None
        if not self.seat.coast(self.next_k, now_k):
            self._law_failed()
            return
        self.skipped_steps += now_k - self.next_k
        self.next_k = now_k
        self._put_estimate(self.seat.payload(now_k, self.seat.share))

    def _run_step(self, k: int) -> None:
        """Compute and publish step k (lock held)."""
        if self.seat.failure is not None:
            return
        assert self._put_control is not None and self._put_estimate is not None
        assert self.stats is not None
        if self.script:
            self.script.check(k)
        t0 = time.monotonic_ns()
        self._release(k)
        inputs, stale = self._inputs(k)
        records = self.seat.step(inputs)
        if records is None:
            self._law_failed()
            return
        control, estimate = records
        if stale:
            self.stale_steps += 1
        self._put_control(control)
        self._put_estimate(estimate)
        self.stats.record(k, t0, time.monotonic_ns())
        self.next_k = k + 1
        if self.lockstep and self._put_health is not None and self.next_k < self.run.steps:
            # Lockstep has no health tick: report every HEALTH_EVERY_S of simulated time,
            # so the dashboard's link panels move during the run, not only at its end.
            every = max(1, round(HEALTH_EVERY_S / self.run.sample_period))
            if self.next_k % every == 0:
                self._put_health(vehicle_health(self, final=False))
        if self.next_k >= self.run.steps and self._loop is not None:
            finished = self._finished
            assert finished is not None
            self._loop.call_soon_threadsafe(finished.set)

    def _due_ns(self, k: int) -> int:
        assert self.clock is not None
        return self.clock.deadline_mono_ns(k) + int(self.run.input_wait * self.clock.period_ns)

    def _arm(self, k: int) -> None:
        """Realtime, lock held: make sure a deadline timer will run step k (once per step)."""
        if self.lockstep or self._loop is None or self.clock is None or k <= self._armed_k:
            return
        self._armed_k = k
        # asyncio's clock is time.monotonic, the clock deadlines are kept in.
        when = self._due_ns(k) / 1e9
        self._loop.call_soon_threadsafe(self._loop.call_at, when, self._on_deadline, k)

    def _on_deadline(self, k: int) -> None:
        """On the loop at t_k + input_wait·T_s: run step k with what there is, if still due."""
        assert self._part is not None
        with self._part.lock:
            self._catch_up()
            if self.next_k != k:
                # Ran, or skipped by the catch-up: a step already complete (its last input
                # came while k still waited) runs now; only stamp next_k would start it.
                self._run_ready()
                return
            now, due = time.monotonic_ns(), self._due_ns(k)
            if now < due:  # woken a hair early (float seconds): come back at the deadline
                assert self._loop is not None
                self._loop.call_at(due / 1e9 + 1e-6, self._on_deadline, k)
                return
            self.missed_inputs += 1
            self._run_step(k)
            self._advance()

    def _check_overdue(self) -> None:
        """Realtime safety net (health tick, lock held): a step past its deadline whose
        timer was never armed — nothing at all arrived for it — runs now, or is skipped."""
        k = self.next_k
        if self.clock is None or k is None or k >= self.run.steps or k <= self._armed_k:
            return
        if time.monotonic_ns() >= self._due_ns(k):
            self._armed_k = k
            assert self._loop is not None
            self._loop.call_soon(self._on_deadline, k)

    async def run_async(self) -> int:
        """Run the whole mission; returns a process exit code."""
        spec, run = self.spec, self.run
        async with Participant(run, "vehicle", spec.id, self.on_stop, self.transport) as part:
            self._part = part
            self._loop = asyncio.get_running_loop()
            self._finished = asyncio.Event()
            io = vehicle_io(part.keys, spec)  # every key below is a declared port
            # Lockstep remembers what it sent, to re-send it when the fleet goes quiet.
            remember = 2 if self.lockstep else 0
            self._put_control = part.raw_publisher(io.key("control"), remember=remember)
            self._put_estimate = part.raw_publisher(io.key("estimate"), remember=remember)
            put_health = part.publisher(io.key("health"))
            self._put_health = put_health
            part.on_direct_raw(io.key("sensor"), self._on_sensor)
            for j, _ in self.neighbours:  # j bound here: a record must name it
                part.on_direct_raw(io.key(f"estimate:{j}"), partial(self._on_estimate, j))
            if self.uses_leader:
                part.on_direct_raw(io.key("reference"), self._on_reference)
            part.on_direct(io.key("members"), MembersMsg, self._on_members)
            peers = [part.peer_alive("physics")] + [
                part.peer_alive("vehicle", j) for j, _ in self.neighbours
            ]
            if self.uses_leader:
                peers.append(part.peer_alive("leader"))
            if run.dashboard:
                peers.append(part.peer_alive("dashboard"))
            await part.ready(peers, timeout=60.0)
            with part.lock:
                self.seat.warm_up(self._inputs(-1)[0])
            start = await part.wait_start(timeout=120.0)
            self.clock = RealtimeClock(start.epoch_ns, run.sample_period, run.time_scale)
            with part.lock:
                self.stats = LoopStats(self.clock if run.clock == "realtime" else None)
                self._put_estimate(self.seat.payload(0, self.seat.share))
                self.next_k = 0
                self._catch_up()  # a respawned vehicle joins at the current step
                self.first_step = self.next_k
                if is_respawned():
                    # Its steps before the join were the outage's (summary.json's
                    # restart_outages), not periods this process let pass: not misses.
                    self.skipped_steps = 0
                self._advance()
            ok = True
            try:
                if run.clock == "lockstep":
                    watch = lockstep_watch(
                        part, self._finished, lambda: -1 if self.next_k is None else self.next_k
                    )
                    ok = await first_done(watch, self._finished.wait(), part.stopped.wait())
                else:
                    while not (self._finished.is_set() or part.stopped.is_set()):
                        await first_done(
                            self._finished.wait(),
                            part.stopped.wait(),
                            asyncio.sleep(HEALTH_EVERY_S),
                        )
                        with part.lock:
                            self._check_overdue()
                            put_health(vehicle_health(self, final=False))
            except asyncio.CancelledError:
                # Stopped before the end (the launcher, a signal): the counts still go out,
                # a stalled fleet's conflicts and rejects among them (summary.json).
                with part.lock:
                    put_health(vehicle_health(self, final=True))
                await asyncio.sleep(0.2)
                raise
            ok = ok and self.seat.failure is None
            with part.lock:
                self.next_k = run.steps if self.next_k is None else self.next_k
                put_health(vehicle_health(self, final=True))
            if run.clock == "lockstep" and ok:
                await lockstep_linger(part)
            # Let the last messages leave before the session closes.
            await asyncio.sleep(0.2)
        return 0 if ok else 1

    def _inputs(self, k: int) -> tuple[Inputs, bool]:
        """Step k's inputs from the mailbox (hold-last where stamp k is missing), and whether
        any of them is stale."""
        now = time.monotonic_ns()
        stale = False
        ts = self.run.sample_period
        # Counted at use (box.use), in both clocks and whichever path ran the step: each
        # stamp a step needs, once; missing if not here (lost unless it turns up: late).
        box = self.box
        sensor = box.use(SENSOR, k, now)
        reading: float | None = None
        reading_age = 0
        if sensor is not None:
            reading_age = k - sensor.k
            stale |= reading_age != 0
            self.ages[SENSOR].append(reading_age * ts)  # age of information at use
            reading = sensor.value  # type: ignore[assignment]
        else:
            stale = True
        heard: list[Heard] = []
        lag = self.seat.lag
        lagged = lag > 0 and k >= lag
        for j, w in self.neighbours:
            if self.dropped and not self._active(j, k):
                continue  # gone from the fleet: out of the sums and the innovation alike
            got = box.use(j, k, now)
            if got is None:
                continue  # never heard from j: leave it out rather than invent a value
            age = k - got.k
            stale |= age != 0
            self.ages[j].append(age * ts)
            share: Share = got.value  # type: ignore[assignment]
            if lagged:
                old = box.peek(j, k - lag) or got
                heard.append(_new(Heard, (j, w, share, age, old.value, old.k)))
            else:
                heard.append(_new(Heard, (j, w, share, age, None, -1)))
        ref: float | None = None
        if self.uses_leader:
            got_ref = box.use(LEADER, k, now)
            ref = float(got_ref.value) if got_ref is not None else None  # type: ignore[arg-type]
        return _new(Inputs, (k, reading, reading_age, heard, ref)), stale

    def _law_failed(self) -> None:
        """Lock held: the law broke its contract (the seat said so, once). Stop stepping
        and end the mission (exit 1): a law that failed once is not run again."""
        if self._loop is not None and self._finished is not None:
            self._loop.call_soon_threadsafe(self._finished.set)
