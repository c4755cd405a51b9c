"""A whole lockstep fleet in one process: the real nodes on an in-memory bus.

The physics, the leader and every vehicle run as the same :mod:`rallypoint.runtime` node
objects a fleet process runs — same participant, codec, mailboxes, impairment and step
code — but as tasks of one asyncio loop, each with its own endpoint of a
:class:`~rallypoint.runtime.memory_bus.MemoryBus` instead of a Zenoh session. A small
launcher does what ``rallypoint up``'s does for a run: it waits for every ``ready`` token,
publishes the start, follows the truth to the last step and stops what is left.

What it is for: tests of the nodes' logic (lockstep equality with the reference, faults
scripted at the transport) in seconds, without sockets or subprocesses. What it is not:
the product (no OS processes, no Zenoh, no realtime clock — realtime nodes need a wall
clock per process and the physics' stepping thread; ``rallypoint up`` runs those).
"""

from __future__ import annotations

import asyncio
import functools
import secrets
import time
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rallypoint.fleet.assemble import build_briefs, run_value_bound
from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.fleet.going_on import GoingOn
from rallypoint.fleet.run_summary import RunFacts, summary_body
from rallypoint.fleet.run_watch import RunWatch
from rallypoint.model.law import LawError
from rallypoint.report.verdict import judge
from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.leader_node import LeaderNode
from rallypoint.runtime.memory_bus import Fault, MemoryBus, MemoryTransport
from rallypoint.runtime.participant import exit_code_for
from rallypoint.runtime.physics_node import PhysicsNode
from rallypoint.runtime.vehicle_node import VehicleNode
from rallypoint.runtime.virtual_clock import (
    RUNTIME_TIME_MODULES,
    VirtualClock,
    VirtualLoop,
    patched_time,
    run_on,
)
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import LostMsg, StartMsg, StopMsg

__all__ = ["InProcessRun", "run_in_process", "run_virtual_realtime"]

FloatArray = NDArray[np.float64]
#: a peer of its own on the bus, started with the run: ``rogue(endpoint, keys)``
Rogue = Callable[[MemoryTransport, Keys], Coroutine[Any, Any, None]]


@dataclass
class InProcessRun:
    """What an in-process run ends with."""

    k: NDArray[np.int64]  # the steps seen, 0..steps
    x: FloatArray  # (steps + 1, N) true positions
    v: FloatArray  # (steps + 1, N) true velocities
    exit_codes: dict[str, int | None]  # per node; None: had to be cancelled
    launcher_rejects: int = 0  # what the launcher's side refused to believe
    truth_conflicts: int = 0  # truths contradicting an earlier copy of the same step
    reference_final: float | None = None  # the leader's rally point heard last
    stop_reasons: dict[str, str] = field(default_factory=dict)
    #: what summary.json is made of (:attr:`summary`)
    _summary_of: Callable[[], dict[str, Any]] | None = field(default=None, repr=False)

    @functools.cached_property
    def summary(self) -> dict[str, Any]:
        """summary.json's body and verdict, from the report code ``rallypoint up`` uses
        (computed when first read: it runs the reference)."""
        return self._summary_of() if self._summary_of is not None else {}

    bus: MemoryBus | None = None
    vehicles: list[VehicleNode] = field(default_factory=list)
    physics: PhysicsNode | None = None


async def run_in_process(
    res: Resolved,
    *,
    fault: Fault | None = None,
    fleet: str = "in-process",
    lockstep_timeout_s: float = 20.0,
    lockstep_resend_s: float = 0.2,
    timeout_s: float = 600.0,
    rogue: Rogue | None = None,
    kill: Mapping[int, int] | None = None,
    fail_fast: bool = True,
) -> InProcessRun:
    """Run ``res`` as a lockstep fleet on a :class:`MemoryBus` with ``fault`` scripted on it.

    ``rogue(endpoint, keys)``, if given, runs from the start as a task on an endpoint of its
    own: a peer that publishes whatever it likes (the attack tests). The launcher's side
    applies the launcher's rules (:class:`~rallypoint.fleet.run_watch.RunWatch`), and start
    and stop carry a run token.

    ``kill`` maps a vehicle id to the step at whose start it dies as a scripted ``kill``
    does (its endpoint closes: nothing more leaves it); the launcher's side then tells the
    physics to go on without it, as ``[supervision] vehicle = "continue"`` does. Raises
    ``ValueError`` for a realtime scenario and ``TimeoutError`` if the run is not over
    within ``timeout_s`` wall seconds.

    A node that fails (exits non-zero, raises) raises ``RuntimeError`` here, unless
    ``fail_fast`` is False: then, as ``rallypoint up``'s launcher does, the run is stopped,
    the failure is its ``died`` (``physics exited with code 1``) and the summary judges it.
    """
    t0 = time.monotonic()
    ready_s = run_phase_s = 0.0
    t = res.scenario.timing
    if t.clock != "lockstep" and not isinstance(asyncio.get_running_loop(), VirtualLoop):
        raise ValueError(
            "run_in_process: a realtime scenario needs virtual time (run_virtual_realtime)"
        )
    if res.scenario.faults:  # a scripted kill would take this whole process with it
        raise ValueError("run_in_process: [[faults]] need real processes (rallypoint up)")
    run = RunInfo(
        fleet=fleet,
        n=res.topology.n,
        sample_period=t.sample_period,
        steps=t.steps,
        clock=t.clock,
        time_scale=t.time_scale,
        zenoh={},
        has_leader=res.profile is not None,
        lockstep_timeout_s=lockstep_timeout_s,
        lockstep_resend_s=lockstep_resend_s,
        seed=res.scenario.seed,
        value_bound=run_value_bound(res),
        run_token=secrets.token_hex(8),
    )
    physics_brief, vehicle_briefs, leader_brief = build_briefs(res, run)
    bus = MemoryBus(fault=fault)
    keys = Keys(fleet)
    reasons: dict[str, str] = {}
    tasks: dict[str, asyncio.Task[int]] = {}
    died: list[str] = []

    def stopper(name: str) -> Any:
        def on_stop(why: str) -> None:
            reasons[name] = why
            tasks[name].cancel()

        return on_stop

    physics = PhysicsNode(
        physics_brief,
        stopper("physics"),
        bus.transport("physics"),
        steps_on_loop=t.clock == "realtime",
    )
    vehicles = [
        VehicleNode(b, stopper(f"vehicle-{b.id}"), bus.transport(f"vehicle-{b.id}"))
        for b in vehicle_briefs
    ]
    coros: dict[str, Coroutine[Any, Any, int]] = {"physics": physics.run_async()}
    if leader_brief is not None:
        leader = LeaderNode(leader_brief, stopper("leader"), bus.transport("leader"))
        coros["leader"] = leader.run_async()
    for v in vehicles:
        coros[f"vehicle-{v.spec.id}"] = v.run_async()
    killed: set[str] = set()

    report = FleetReport(run.n)
    watch = RunWatch(
        report,
        steps=run.steps,
        sample_period=run.sample_period,
        value_bound=run.value_bound,
        physics_health_key=keys.physics_health,
        out=None,
    )
    done = watch.done
    rogue_task: asyncio.Task[None] | None = None

    launcher = bus.transport("launcher")
    async with launcher:
        launcher.subscribe(keys.truth, watch.on_truth)
        launcher.subscribe(keys.reference, watch.on_reference)
        launcher.subscribe(keys.all_health, watch.on_health)
        launcher.subscribe(keys.physics_health, watch.on_health)
        ready = launcher.alive_watcher(keys.ready_all)
        launcher.token(keys.alive("launcher"))
        put_start = launcher.publisher(keys.start)
        put_stop = launcher.publisher(keys.stop)
        put_lost = launcher.publisher(keys.lost)

        def die(v: VehicleNode) -> None:
            name = f"vehicle-{v.spec.id}"
            assert isinstance(v.transport, MemoryTransport)
            v.transport.close()
            killed.add(name)
            reasons[name] = "SIGKILL (in-process)"
            loop = asyncio.get_running_loop()
            loop.call_soon(tasks[name].cancel)
            loop.call_soon(put_lost.put, encode(LostMsg(v.spec.id, run.run_token)))

        for v in vehicles:
            if kill and v.spec.id in kill:
                v.script = _Kill(kill[v.spec.id], v, die)  # type: ignore[assignment]
        for name, coro in coros.items():
            tasks[name] = asyncio.ensure_future(coro)
            tasks[name].set_name(name)
        expected = [keys.ready("physics")] + [keys.ready("vehicle", i + 1) for i in range(run.n)]
        if leader_brief is not None:
            expected.append(keys.ready("leader"))
        all_tasks = list(tasks.values())
        try:
            async with asyncio.timeout(timeout_s):
                t_ready = time.monotonic()
                await _until(ready.wait_for(expected, None), all_tasks, killed)
                ready_s = time.monotonic() - t_ready
                start = StartMsg(time.time_ns(), run.time_scale, run.sample_period, run.run_token)
                put_start.put(encode(start))
                if rogue is not None:
                    rogue_task = asyncio.ensure_future(rogue(bus.transport("rogue"), keys))
                t_run = time.monotonic()
                await _until(done.wait(), all_tasks, killed, None if fail_fast else died)
                run_phase_s = time.monotonic() - t_run
                if died:  # the launcher's way: stop the rest at once, read what they say
                    put_stop.put(encode(StopMsg(died[0], run.run_token)))
                await report.wait_final(run.n - len(killed), timeout=3.0)
                # Lockstep nodes linger (re-sending their last messages) until the stop,
                # which is repeated until all have left: it can be lost like any message.
                stop = encode(StopMsg("run over", run.run_token))
                for _ in range(50):
                    put_stop.put(stop)
                    _, pending = await asyncio.wait(all_tasks, timeout=0.1)
                    if not pending:
                        break
        finally:
            if not all(task.done() for task in all_tasks):
                put_stop.put(encode(StopMsg("in-process run over", run.run_token)))
                await asyncio.wait(all_tasks, timeout=2.0)
            for task in [*all_tasks, *([rogue_task] if rogue_task else [])]:
                task.cancel()
            await asyncio.gather(*all_tasks, return_exceptions=True)
            if rogue_task is not None:
                await asyncio.gather(rogue_task, return_exceptions=True)
    codes = {name: _exit_code(task, reasons.get(name)) for name, task in tasks.items()}
    wall = time.monotonic() - t0

    def summary_of() -> dict[str, Any]:
        return _summary(res, run, report, codes, ready_s, run_phase_s, wall, died)

    ks = sorted(report.truth)
    return InProcessRun(
        k=np.array(ks, dtype=np.int64),
        x=np.array([report.truth[k][0] for k in ks], dtype=np.float64),
        v=np.array([report.truth[k][1] for k in ks], dtype=np.float64),
        launcher_rejects=report.rejects,
        truth_conflicts=report.truth_conflicts,
        reference_final=report.final_reference(),
        exit_codes=codes,
        stop_reasons=reasons,
        _summary_of=summary_of,
        bus=bus,
        vehicles=vehicles,
        physics=physics,
    )


def _summary(
    res: Resolved,
    run: RunInfo,
    report: FleetReport,
    codes: dict[str, int | None],
    ready_s: float,
    run_phase_s: float,
    wall: float,
    died: list[str],
) -> dict[str, Any]:
    """summary.json's body and verdict as ``rallypoint up`` writes them (fleet/run_summary.py,
    report/verdict.py), from what this host saw."""
    going_on = GoingOn(res)
    facts = RunFacts(
        res=res,
        run_info=run,
        report=report,
        going_on=going_on,
        run_id="in-process",
        fleet=run.fleet,
        started=True,
        ready_after_s=ready_s,
        wall_time_s=wall,
        run_phase_s=run_phase_s,
        died=died,
        exit_codes=codes,
        pids={},
        host="in-process",
    )
    try:
        ref = reference_run(res, record_every=max(1, run.steps // 2000))
    except LawError:
        ref = None
    summary = summary_body(facts, ref.trajectory if ref is not None else None)
    verdict = judge(summary, res.tolerances, max_stable_period=None, time_scale=run.time_scale)
    summary["verdict"], summary["verdict_reason"] = verdict.status, verdict.reason
    return summary


#: modules whose clock a virtual realtime run replaces: the runtime's and this host's
VIRTUAL_TIME_MODULES = (*RUNTIME_TIME_MODULES, "rallypoint.fleet.in_process")


def run_virtual_realtime(res: Resolved, **kw: Any) -> InProcessRun:
    """A realtime scenario, the whole fleet in this process under a virtual clock.

    The nodes run their realtime code (deadline timers, hold-last, catch-up, health ticks)
    on a :class:`~rallypoint.runtime.virtual_clock.VirtualLoop`: time moves only when every
    node is idle, so no step is ever late (a host that cannot keep up is not modelled), the
    run takes a fraction of its simulated time, and it is the same on every run. ``kw`` as
    :func:`run_in_process`; its timeouts are virtual seconds.
    """
    clock = VirtualClock()
    with patched_time(clock, VIRTUAL_TIME_MODULES):
        return run_on(VirtualLoop(clock), run_in_process(res, **kw))


class _Kill:
    """A vehicle's fault script with one entry: die at the start of step ``at``."""

    def __init__(self, at: int, node: VehicleNode, die: Callable[[VehicleNode], None]) -> None:
        self.at, self.node, self.die, self.done = at, node, die, False

    def __bool__(self) -> bool:
        return not self.done

    def check(self, k: int) -> None:
        if not self.done and k >= self.at:
            self.done = True
            self.die(self.node)


async def _until(
    wait: Coroutine[Any, Any, Any],
    tasks: list[asyncio.Task[int]],
    killed: set[str],
    died: list[str] | None = None,
) -> None:
    """Await ``wait``, unless a node fails first (a node may end cleanly before the last
    truth arrives: a vehicle is done after its last step; a killed one is expected): then
    raise, or with ``died`` given, say there which nodes failed and how, and return."""
    waiter = asyncio.ensure_future(wait)
    pending = set(tasks)
    while not waiter.done():
        await asyncio.wait([waiter, *pending], return_when=asyncio.FIRST_COMPLETED)
        ended = [t for t in pending if t.done()]
        pending -= set(ended)
        failed = [
            t
            for t in ended
            if t.get_name() not in killed and (t.cancelled() or t.exception() or t.result() != 0)
        ]
        if failed and not waiter.done():
            waiter.cancel()
            if died is not None:
                died.extend(f"{t.get_name()} {_describe([t])}" for t in failed)
                return
            raise RuntimeError(f"in-process fleet: a node failed ({_describe(failed)})")


def _exit_code(task: asyncio.Task[int], reason: str | None) -> int | None:
    """The node's exit code as its process would report it; None: it had to be cancelled."""
    if task.cancelled():
        return exit_code_for(reason) if reason is not None else None
    return None if task.exception() is not None else task.result()


def _describe(tasks: list[asyncio.Task[int]]) -> str:
    out = []
    for t in tasks:
        if t.cancelled():
            out.append("cancelled")
        elif t.exception() is not None:
            out.append(f"raised {t.exception()!r}")
        else:
            out.append(f"exited with code {t.result()}")
    return ", ".join(out)
