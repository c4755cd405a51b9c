"""Vehicle i as a process: sense, read neighbours, compute, publish — every sample period.

Step k (ALGORITHM.md §6): take sensor[k] and every neighbour's estimate stamped k (and the
leader's reference for step k if b_i = 1 in leader-follower), compute the innovation and
u_i[k] with :class:`rallypoint.model.sampled.SampledLaw` (the same arithmetic the reference
simulator runs), publish control[k], propagate the observer, publish estimate[k+1].

Realtime: step k starts at its absolute deadline and waits for missing inputs up to
``input_wait·T_s`` past it; whatever is still missing is replaced by the newest older value
(hold-last) and counted. Lockstep: it waits for its inputs, however long the physics takes.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from rallypoint.model.design import Controller
from rallypoint.model.sampled import relative_terms
from rallypoint.runtime.briefs import VehicleBrief
from rallypoint.runtime.clock import LoopStats, RealtimeClock, process_usage
from rallypoint.runtime.mailbox import NewestMailbox
from rallypoint.runtime.participant import Participant
from rallypoint.wire.messages import (
    ControlMsg,
    DecodeError,
    EstimateMsg,
    HealthMsg,
    LinkHealth,
    ReferenceMsg,
    SensorMsg,
)

SENSOR = 0  # mailbox source ids: 0 the sensor, j the neighbour j, -1 the leader
LEADER = -1
HEALTH_EVERY_S = 0.5


def _pct(values: deque[float], q: float) -> float:
    if not values:
        return 0.0
    return float(np.percentile(np.fromiter(values, float), q))


def _finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0


class VehicleNode:
    """One vehicle process."""

    def __init__(self, spec: VehicleBrief, on_stop: Callable[[str], None] | None = None) -> None:
        self.spec = spec
        self.on_stop = on_stop
        self.run = spec.run
        self.law = spec.gains.law(spec.run.sample_period)
        self.neighbours = spec.neighbours
        self.uses_leader = self.law.design.controller is Controller.LEADER_FOLLOWER and spec.b > 0
        self.box: NewestMailbox[float | EstimateMsg] = NewestMailbox(depth=8)
        self.ages: dict[int, deque[float]] = {j: deque(maxlen=2000) for j, _ in self.neighbours}
        self.ages[SENSOR] = deque(maxlen=2000)
        self.missed_inputs = 0
        self.stale_steps = 0

    # --- inputs -------------------------------------------------------------------------

    def _on_sensor(self, msg: SensorMsg, _key: str, now: int) -> None:
        self.box.put(SENSOR, msg.k, msg.yr, now)

    def _on_estimate(self, msg: EstimateMsg, key: str, now: int) -> None:
        j = int(key.rsplit("/", 2)[-2])
        if msg.vehicle != j:
            raise DecodeError(
                f"EstimateMsg.vehicle: expected {j} (the key's id), got {msg.vehicle}", "key"
            )
        self.box.put(j, msg.k, msg, now)

    def _on_reference(self, msg: ReferenceMsg, _key: str, now: int) -> None:
        self.box.put(LEADER, msg.k, msg.x0, now)

    # --- the loop -----------------------------------------------------------------------

    async def run_async(self) -> int:
        """Run the whole mission; returns a process exit code."""
        spec, run = self.spec, self.run
        async with Participant(run, "vehicle", spec.id, self.on_stop) as part:
            keys = part.keys
            part.on(keys.sensor(spec.id), SensorMsg, self._on_sensor)
            for j, _ in self.neighbours:
                part.on(keys.estimate(j), EstimateMsg, self._on_estimate)
            if self.uses_leader:
                part.on(keys.reference, ReferenceMsg, self._on_reference)
            put_control = part.publisher(keys.control(spec.id))
            put_estimate = part.publisher(keys.estimate(spec.id))
            put_health = part.publisher(keys.health(spec.id))
            peers = [part.peer_alive("physics")] + [
                part.peer_alive("vehicle", j) for j, _ in self.neighbours
            ]
            if self.uses_leader:
                peers.append(part.peer_alive("leader"))
            if run.dashboard:
                peers.append(part.peer_alive("dashboard"))
            await part.ready(peers, timeout=60.0)
            self._step(-1, np.array(spec.observer0, dtype=np.float64))  # warm the code paths
            start = await part.wait_start(timeout=120.0)
            clock = RealtimeClock(start.epoch_ns, run.sample_period, run.time_scale)
            stats = LoopStats(clock if run.clock == "realtime" else None)
            est = np.array(spec.observer0, dtype=np.float64)
            put_estimate(self._estimate_msg(0, est, 0.0))
            sources = (
                [SENSOR] + [j for j, _ in self.neighbours] + ([LEADER] if self.uses_leader else [])
            )
            last_health = time.monotonic()
            ts = run.sample_period
            for k in range(run.steps):
                if part.stopped.is_set():
                    break
                if run.clock == "realtime":
                    await clock.sleep_until(k)
                    budget = (clock.deadline_mono_ns(k) - time.monotonic_ns()) / 1e9
                    timeout = max(0.0, budget + run.input_wait * ts / run.time_scale)
                else:
                    timeout = run.lockstep_timeout_s
                t_start = time.monotonic_ns()
                if not await self.box.wait_for(sources, k, timeout):
                    self.missed_inputs += 1
                    if run.clock == "lockstep":
                        print(f"vehicle {spec.id}: inputs of step {k} missing after {timeout} s")
                        return 1
                u, est, stale = self._step(k, est)
                if stale:
                    self.stale_steps += 1
                put_control(ControlMsg(vehicle=spec.id, k=k, t=k * ts, u=u))
                put_estimate(self._estimate_msg(k + 1, est, u))
                stats.record(k, t_start, time.monotonic_ns())
                if time.monotonic() - last_health > HEALTH_EVERY_S:
                    put_health(self._health(k, stats, part.rejects.total, final=False))
                    last_health = time.monotonic()
            put_health(self._health(run.steps, stats, part.rejects.total, final=True))
            # Let the last messages leave before the session closes.
            await asyncio.sleep(0.2)
        return 0

    def _step(self, k: int, est: np.ndarray) -> tuple[float, np.ndarray, bool]:
        """One sampled step from the mailbox's inputs (hold-last where stamp k is missing)."""
        now = time.monotonic_ns()
        stale = False
        sensor = self.box.take(SENSOR, k, now)
        if sensor is not None:
            stale |= sensor.k != k
            self.ages[SENSOR].append((now - sensor.received_ns) / 1e9)
        else:
            stale = True
        nbrs: list[tuple[float, float, float]] = []
        for j, w in self.neighbours:
            got = self.box.take(j, k, now)
            if got is None:
                continue  # never heard from j: leave it out rather than invent a value
            stale |= got.k != k
            self.ages[j].append((now - got.received_ns) / 1e9)
            msg = got.value
            assert isinstance(msg, EstimateMsg)
            nbrs.append((w, msg.x, msg.v))
        x0 = 0.0
        if self.uses_leader:
            ref = self.box.take(LEADER, k, now)
            x0 = float(ref.value) if ref is not None else 0.0  # type: ignore[arg-type]
        sx, sv, sy = relative_terms(self.law.design, est[0], est[1], nbrs, self.spec.b, x0)
        u = float(self.law.control(est[1], est[2:], sx, sv))
        # No reading yet at all: run the observer open loop (ε = 0) rather than guess one.
        eps = sy - float(sensor.value) if sensor is not None else 0.0  # type: ignore[arg-type]
        nxt = self.law.observer_step(est, u, eps)
        return u, nxt, stale

    def _estimate_msg(self, k: int, est: np.ndarray, u: float) -> EstimateMsg:
        return EstimateMsg(
            vehicle=self.spec.id,
            k=k,
            t=k * self.run.sample_period,
            x=float(est[0]),
            v=float(est[1]),
            z=tuple(float(a) for a in est[2:]),
            u=u,
        )

    def _health(self, k: int, stats: LoopStats, rejects: int, *, final: bool) -> HealthMsg:
        s = stats.summary()
        links = []
        for j, _ in self.neighbours:
            c = self.box.counters(j)
            links.append(
                LinkHealth(
                    peer=j,
                    received=c.received,
                    lost=c.missing,
                    late=c.late,
                    age_p50=_pct(self.ages[j], 50),
                    age_p99=_pct(self.ages[j], 99),
                )
            )
        sc = self.box.counters(SENSOR)
        extra: dict[str, float | int] = {
            "final": int(final),
            "deadline_misses": stats.deadline_misses,
            "stale_steps": self.stale_steps,
            "work_p50_ms": _finite_or_zero(s["work"]["p50_ms"]),
            "work_p99_ms": _finite_or_zero(s["work"]["p99_ms"]),
            "work_max_ms": _finite_or_zero(s["work"]["max_ms"]),
            "lateness_p50_ms": _finite_or_zero(s["lateness"]["p50_ms"]),
            "lateness_p99_ms": _finite_or_zero(s["lateness"]["p99_ms"]),
            "lateness_max_ms": _finite_or_zero(s["lateness"]["max_ms"]),
            "sensor_received": sc.received,
            "sensor_missing": sc.missing,
            "sensor_age_p50_ms": _pct(self.ages[SENSOR], 50) * 1e3,
            "sensor_age_p99_ms": _pct(self.ages[SENSOR], 99) * 1e3,
            **process_usage(),
        }
        return HealthMsg(
            vehicle=self.spec.id,
            t=k * self.run.sample_period,
            k=k,
            period_p50=_finite_or_zero(s["period"]["p50_ms"]) / 1e3,
            period_p99=_finite_or_zero(s["period"]["p99_ms"]) / 1e3,
            period_max=_finite_or_zero(s["period"]["max_ms"]) / 1e3,
            late_steps=stats.deadline_misses,
            missed_inputs=self.missed_inputs,
            links=tuple(links),
            rejects=rejects,
            extra=extra,
        )
