"""A test rig for one real :class:`VehicleNode` on a MemoryBus: the test is its physics and
its neighbours, on a virtual clock (``tests/virtual_clock.py``).

The node under test is vehicle 1 of the worked example (neighbours 2 and 3, b = 1), with a
non-zero initial observer so every term of the law shows in its controls. :class:`Rig`
declares the peers' alive tokens, publishes the start, sensor[k] and estimate[k] from its
own endpoint, and records the control, estimate and health messages the node publishes.
:func:`expected` recomputes the controls the node should publish from the same inputs
with ``SampledLaw`` and ``relative_terms`` (docs/algorithm.md §6).
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Awaitable, Callable
from dataclasses import replace

import numpy as np
import pytest

from rallypoint.fleet.assemble import build_briefs
from rallypoint.model.sampled import SampledLaw, relative_terms
from rallypoint.runtime.briefs import RunInfo, VehicleBrief
from rallypoint.runtime.memory_bus import MemoryBus
from rallypoint.runtime.vehicle_node import VehicleNode
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    ControlMsg,
    EstimateMsg,
    HealthMsg,
    LinkHealth,
    SensorMsg,
    StartMsg,
    StopMsg,
)
from tests.fleet_run import config
from tests.virtual_clock import VirtualClock, run_virtual

TS = 0.01
ME = 1
FLEET = "vehicle-sm"
TOL = 1e-12

#: per neighbour, the (x̂_j, v̂_j) step k should use
Used = Callable[[int], dict[int, tuple[float, float]]]


@functools.cache
def _base_brief() -> VehicleBrief:
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": 1.0}))
    run = RunInfo(FLEET, res.topology.n, TS, 1, "realtime", 1.0, {}, has_leader=False)
    b = build_briefs(res, run)[1][ME - 1]
    assert [j for j, _ in b.neighbours] == [2, 3] and b.b > 0
    return b


def brief(clock: str, steps: int, staleness: str = "hold") -> VehicleBrief:
    """Vehicle 1's brief for a run of ``steps`` steps (observer starts away from zero)."""
    base = _base_brief()
    nz = len(base.observer0) - 2
    observer0 = [0.7, -0.3, *(0.25 * (i + 1) for i in range(nz))]
    run = replace(base.run, clock=clock, steps=steps)
    params = {**base.law_params, "staleness": staleness}  # the law reads its own policy
    return replace(base, run=run, observer0=observer0, staleness=staleness, law_params=params)


class Inputs:
    """Seeded sensor readings and neighbour estimates (with their u) for every step."""

    def __init__(self, b: VehicleBrief, seed: int = 1) -> None:
        rng = np.random.default_rng(seed)
        nz = len(b.observer0) - 2

        def est(j: int, k: int) -> EstimateMsg:
            x, v = rng.normal(0.0, 5.0, 2)
            return EstimateMsg(j, k, k * TS, x, v, tuple(rng.normal(0, 1, nz)), rng.normal(0, 2))

        self.yr = [float(y) for y in rng.normal(0.0, 3.0, b.run.steps)]
        self.est = {j: [est(j, k) for k in range(b.run.steps)] for j, _ in b.neighbours}

    def at(self, k: int) -> dict[int, EstimateMsg]:
        return {j: msgs[k] for j, msgs in self.est.items()}

    def fresh(self) -> Used:
        """Every neighbour's estimate stamped k, at step k."""
        return lambda k: {j: (m.x, m.v) for j, m in self.at(k).items()}


def law_step(
    b: VehicleBrief, est: np.ndarray, yr: float, used: dict[int, tuple[float, float]]
) -> tuple[float, np.ndarray]:
    """u[k] and ê[k+1] of docs/algorithm.md §6 from ê[k], y_r[k] and the neighbours'."""
    law = b.gains.law(TS)
    nbrs = [(w, *used[j]) for j, w in b.neighbours]
    sx, sv, sy = relative_terms(law.design, float(est[0]), float(est[1]), nbrs, b.b)
    u = float(law.control(est[1], est[2:], sx, sv))
    return u, law.observer_step(est, u, sy - yr)


def expected(b: VehicleBrief, inputs: Inputs, used: Used) -> tuple[list[float], list[np.ndarray]]:
    """u[k] for every step and ê[k] for k = 0..steps (ê[0] the brief's observer0)."""
    ests = [np.array(b.observer0, dtype=np.float64)]
    us = []
    for k in range(b.run.steps):
        u, nxt = law_step(b, ests[-1], inputs.yr[k], used(k))
        us.append(u)
        ests.append(nxt)
    return us, ests


def carried(law: SampledLaw, msg: EstimateMsg, d: int) -> tuple[float, float]:
    """(x, v) of Φ^d ê + Σ_{i<d} Φ^i Γ_u u: closed form, not the node's loop."""
    e = np.array([msg.x, msg.v, *msg.z])
    powers = [np.linalg.matrix_power(law.Phi, i) for i in range(d + 1)]
    out = powers[d] @ e + sum((p @ law.Gamma_u for p in powers[:d]), np.zeros_like(e)) * msg.u
    return float(out[0]), float(out[1])


class Rig:
    """The bus, the node's task, its fake physics and neighbours, and what it published."""

    def __init__(self, b: VehicleBrief, clock: VirtualClock) -> None:
        self.brief, self.clock, self.keys = b, clock, Keys(FLEET)
        self.bus = MemoryBus()
        self.stops: list[str] = []
        self.node = VehicleNode(b, self.stops.append, self.bus.transport("vehicle-1"))
        self.peers = self.bus.transport("rig")
        self.controls: list[tuple[float, ControlMsg]] = []  # (virtual arrival time, message)
        self.estimates: list[EstimateMsg] = []
        self.health: list[HealthMsg] = []
        self.epoch = 0.0

    def _record(self, raw: bytes) -> None:
        self.controls.append((asyncio.get_running_loop().time(), decode(raw, ControlMsg)))

    async def __aenter__(self) -> Rig:
        keys, p = self.keys, self.peers
        p.subscribe(keys.control(ME), lambda _k, raw: self._record(raw))
        p.subscribe(
            keys.estimate(ME), lambda _k, raw: self.estimates.append(decode(raw, EstimateMsg))
        )
        p.subscribe(keys.health(ME), lambda _k, raw: self.health.append(decode(raw, HealthMsg)))
        ready = p.alive_watcher(keys.ready("vehicle", ME))
        p.token(keys.alive("physics"))
        for j, _ in self.brief.neighbours:
            p.token(keys.alive("vehicle", j))
        self._sensor = p.publisher(keys.sensor(ME))
        self._est = {j: p.publisher(keys.estimate(j)) for j, _ in self.brief.neighbours}
        self.task = asyncio.ensure_future(self.node.run_async())
        assert await ready.wait_for([keys.ready("vehicle", ME)], 5.0), "node never got ready"
        return self

    async def __aexit__(self, *exc: object) -> None:
        if not self.task.done():
            self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)
        self.peers.close()

    async def _start_in(self, delay_ns: int) -> None:
        """The run's start, step 0 due ``delay_ns`` from now (in the past if negative)."""
        epoch_mono_ns = self.clock.ns + delay_ns
        self.epoch = epoch_mono_ns / 1e9
        start = StartMsg(epoch_mono_ns + self.clock.wall_offset_ns, 1.0, TS)
        self.peers.publisher(self.keys.start).put(encode(start))
        await self.settle()

    async def start(self, lead_s: float = 0.1) -> None:
        """Step 0 due ``lead_s`` from now; returns once the node published estimate[0]."""
        await self._start_in(round(lead_s * 1e9))
        assert [m.k for m in self.estimates] == [0]

    async def start_late(self, periods_ago: float) -> None:
        """The run's start heard ``periods_ago`` sample periods after step 0 was due (a
        respawned vehicle, or a host that starved this one through the start)."""
        await self._start_in(-round(periods_ago * TS * 1e9))

    def t(self, k: float) -> float:
        """Loop time of t_k (a fractional k for an instant inside a period)."""
        return self.epoch + k * TS

    async def until(self, when: float) -> None:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        loop.call_at(when, fut.set_result, None)
        await fut

    async def settle(self) -> None:
        """Until everything in flight is delivered: virtual time moves only once the loop is
        idle, so by 1 µs later every queued delivery (and what it set off) has run."""
        await self.until(asyncio.get_running_loop().time() + 1e-6)

    def sensor(self, k: int, yr: float) -> None:
        self._sensor.put(encode(SensorMsg(k, k * TS, yr)))

    def estimate(self, msg: EstimateMsg, on: int | None = None) -> None:
        """Publish ``msg`` on its vehicle's key, or on neighbour ``on``'s."""
        self._est[msg.vehicle if on is None else on].put(encode(msg))

    def raw_estimate(self, on: int, payload: bytes) -> None:
        self._est[on].put(payload)

    async def stalled_with(self, k: int, inputs: Inputs, periods: float) -> None:
        """Step k's inputs are queued, then the host does not run the node for ``periods``."""
        self.sensor(k, inputs.yr[k])
        for msg in inputs.at(k).values():
            self.estimate(msg)
        self.clock.stall(periods * TS)
        await self.settle()

    async def inputs(self, k: int, inputs: Inputs, skip: tuple[int, ...] = ()) -> None:
        """sensor[k] and every neighbour's estimate[k] but ``skip``'s, delivered."""
        self.sensor(k, inputs.yr[k])
        for j, msg in inputs.at(k).items():
            if j not in skip:
                self.estimate(msg)
        await self.settle()

    def control_ks(self) -> list[int]:
        return [m.k for _, m in self.controls]

    def control_at(self, k: int) -> tuple[float, float]:
        """(arrival time, u) of the one control stamped k."""
        ((t, u),) = [(t, m.u) for t, m in self.controls if m.k == k]
        return t, u

    def u(self, k: int) -> float:
        return self.control_at(k)[1]

    def estimate_at(self, k: int) -> EstimateMsg:
        (msg,) = [m for m in self.estimates if m.k == k]
        return msg

    async def finish(self) -> HealthMsg:
        """The node's own end of the run: exit code 0 and its one final health report.

        A lockstep vehicle that has finished lingers, re-sending its last messages, until
        the launcher says stop: the rig, playing the launcher, says it once the final
        health report is in.
        """
        deadline = asyncio.get_running_loop().time() + 5.0
        while not any(h.extra.get("final") == 1 for h in self.health):
            assert not self.task.done(), self.stops
            assert asyncio.get_running_loop().time() < deadline, "no final health report"
            await asyncio.sleep(0.001)
        self.peers.publisher(self.keys.stop).put(encode(StopMsg("run over")))
        code = await asyncio.wait_for(asyncio.shield(self.task), 5.0)
        assert code == 0, (code, self.stops)
        finals = [h for h in self.health if h.extra.get("final") == 1]
        assert len(finals) == 1
        return finals[0]


def drive(
    monkeypatch: pytest.MonkeyPatch, b: VehicleBrief, scenario: Callable[[Rig], Awaitable[None]]
) -> None:
    """Run ``scenario(rig)`` against a fresh node on a fresh virtual clock."""
    clock = VirtualClock()

    async def main() -> None:
        async with Rig(b, clock) as rig:
            await scenario(rig)

    run_virtual(monkeypatch, main(), clock)


def link(h: HealthMsg, peer: int) -> LinkHealth:
    (found,) = [lk for lk in h.links if lk.peer == peer]
    return found


def assert_estimate(msg: EstimateMsg, est: np.ndarray, u: float) -> None:
    """A published estimate is ê (x̂, v̂, ẑ) with the control u of the step behind it."""
    np.testing.assert_allclose([msg.x, msg.v, *msg.z], est, rtol=0, atol=TOL)
    assert msg.u == pytest.approx(u, abs=TOL)
