"""The floor benchmark's child processes: a physics and N vehicles on bare zenoh-python.

bench/floor_bench.py starts each as ``floor_bench.py --child physics|vehicle SPEC`` and reads
the physics' JSON lines; this module is what those children run (the floor's work, or with
``"work": "bound"`` in the spec bench/floor_bound.py's), and the message sizes, periods
and graphs both sides share.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from rallypoint.runtime.bridge import zenoh_callback
from rallypoint.runtime.session import ZenohSettings, open_session, use_fleet_zenoh_runtime

SENSOR_BYTES, ESTIMATE_BYTES, CONTROL_BYTES = 60, 100, 70
PERIOD_S = 0.02  # realtime: 50 Hz
LOCKSTEP_TS = 0.01  # the sample period "x real time" refers to
WARMUP_S = 1.0  # realtime steps before this are not counted
LEAD_S = 0.5  # physics starts this long after everyone is ready
PAPER_EDGES = ((1, 2), (1, 3), (2, 4), (3, 4), (4, 5))


def payload(k: int, size: int) -> bytes:
    """``size`` bytes whose first 8 encode step ``k``."""
    return k.to_bytes(8, "little") + b"x" * (size - 8)


def step_of(sample: zenoh.Sample) -> int:
    """The step number a sample carries."""
    return int.from_bytes(sample.payload.to_bytes()[:8], "little")


def neighbours(graph: str, n: int) -> dict[int, list[int]]:
    """Vehicle id (1..n) -> neighbour ids: the paper graph (n=5) or a ring of n."""
    if graph == "paper":
        out: dict[int, set[int]] = {i: set() for i in range(1, 6)}
        for a, b in PAPER_EDGES:
            out[a].add(b)
            out[b].add(a)
    else:
        out = {i: {(i - 2) % n + 1, i % n + 1} - {i} for i in range(1, n + 1)}
    return {i: sorted(v) for i, v in out.items()}


class Child:
    """One child process: its session, declarations, stop flag and readiness handshake."""

    def __init__(self, spec: dict[str, Any]) -> None:
        use_fleet_zenoh_runtime()
        self.spec = spec
        self.prefix: str = spec["prefix"]
        self.stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: self.stop.set())
        settings = ZenohSettings(
            mode=spec["mode"], listen=tuple(spec["listen"]), connect=tuple(spec["connect"])
        )
        self.session: Any = open_session(settings)
        self.handles: list[Any] = []

    def sub(self, key: str, fn: Callable[[zenoh.Sample], None]) -> None:
        """Subscribe ``fn`` (run on the zenoh receive thread) to ``key``."""
        self.handles.append(self.session.declare_subscriber(key, zenoh_callback(fn)))

    def pub(self, key: str) -> Any:
        """A reliable (congestion control BLOCK) publisher on ``key``."""
        pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.handles.append(pub)
        return pub

    def gone(self) -> bool:
        """SIGTERM received, or the parent died (never outlive it)."""
        return self.stop.is_set() or os.getppid() != self.spec["parent"]

    def ready(self, name: str, needed: set[str], timeout_s: float = 300.0) -> None:
        """Declare ``<p>/alive/<name>`` (subscribers are declared), then wait for ``needed``."""
        base = f"{self.prefix}/alive/"
        seen: set[str] = set()
        lock, complete = threading.Lock(), threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                with lock:
                    seen.add(str(sample.key_expr)[len(base) :])
                    if needed <= seen:
                        complete.set()

        self.handles.append(self.session.liveliness().declare_token(base + name))
        watch = self.session.liveliness().declare_subscriber(
            base + "**", zenoh_callback(on_token), history=True
        )
        deadline = time.monotonic() + timeout_s
        try:
            while not complete.wait(0.05):
                if self.gone() or time.monotonic() > deadline:
                    raise SystemExit(f"{name}: not ready, missing {sorted(needed - seen)}")
        finally:
            watch.undeclare()

    def idle(self) -> None:
        """Wait (without spinning) until SIGTERM or the parent's death."""
        while not self.gone():
            self.stop.wait(0.2)

    def close(self) -> None:
        """Undeclare everything, then close the session (an open one hangs exit)."""
        for handle in reversed(self.handles):
            with contextlib.suppress(Exception):  # teardown must reach session.close()
                handle.undeclare()
        self.session.close()


def emit(event: str, **fields: Any) -> None:
    """One JSON line for the parent on stdout."""
    print(json.dumps({"event": event, **fields}), flush=True)


class FloorPlant:
    """The floor's physics work: none (a control's step read, the same bytes to everyone)."""

    def __init__(self, n: int, one: int) -> None:
        self.n, self.one, self.rejects = n, one, 0

    def control_step(self, sample: zenoh.Sample) -> int:
        """The step k of the control a sample carries (``one``: estimate k+1 is control k)."""
        return step_of(sample) - self.one

    def sensors(self, k: int) -> list[bytes]:
        """sensor[k] for every vehicle."""
        return [payload(k, SENSOR_BYTES)] * self.n


def run_physics(spec: dict[str, Any]) -> None:
    """Put sensors (lockstep: when all controls are in; realtime: on deadlines), count."""
    child = Child(spec)
    n, steps, realtime, p = spec["n"], spec["steps"], spec["realtime"], spec["prefix"]
    one = int(spec.get("pattern") == "one")
    if spec.get("work") == "bound":
        from floor_bound import BoundPlant

        plant: Any = BoundPlant(spec, neighbours(spec["graph"], n))
    else:
        plant = FloorPlant(n, one)
    lock, done = threading.Lock(), threading.Event()
    counts: dict[int, int] = {}
    evaluated = [-1]  # realtime: last step whose deadline was checked
    t_end = [0.0]
    try:
        sensors = [child.pub(f"{p}/vehicle/{i}/sensor") for i in range(1, n + 1)]
        emit("listening")

        def put_sensors(k: int) -> None:
            for pub, data in zip(sensors, plant.sensors(k), strict=True):
                pub.put(data)

        def on_control(sample: zenoh.Sample) -> None:
            k = plant.control_step(sample)  # one message: estimate k+1 carries control k
            if k < 0:
                return
            with lock:
                if k <= evaluated[0]:
                    return  # realtime: too late, already counted as missed
                got = counts[k] = counts.get(k, 0) + 1
                if realtime or got < n:
                    return
                del counts[k]
            if k + 1 < steps:
                put_sensors(k + 1)
            else:
                t_end[0] = time.monotonic()
                done.set()

        child.sub(f"{p}/vehicle/*/{'estimate' if one else 'control'}", on_control)
        child.ready("physics", {f"vehicle/{i}" for i in range(1, n + 1)})
        ready = time.monotonic()
        epoch = ready + LEAD_S
        emit("ready", t=ready, epoch=epoch)
        time.sleep(max(0.0, epoch - time.monotonic()))
        if not realtime:
            put_sensors(0)
            while not done.wait(0.2):
                if child.gone():
                    return
            emit("done", run_s=t_end[0] - epoch, rejects=plant.rejects)
        else:
            misses = counted = 0
            late: list[float] = []
            for k in range(steps + 1):
                deadline = epoch + k * PERIOD_S
                time.sleep(max(0.0, deadline - time.monotonic()))
                if k >= 1:
                    with lock:
                        got = counts.pop(k - 1, 0)
                        evaluated[0] = k - 1
                    if (k - 1) * PERIOD_S >= WARMUP_S:
                        misses, counted = misses + n - got, counted + n
                if k < steps:
                    late.append(time.monotonic() - deadline)
                    put_sensors(k)
                if child.gone():
                    return
            late.sort()
            p99_ms = 1e3 * late[int(0.99 * len(late))]
            emit(
                "done",
                misses=misses,
                counted=counted,
                wake_late_p99_ms=p99_ms,
                rejects=plant.rejects,
            )
        child.idle()  # stay alive so the parent can read this process's CPU
    finally:
        child.close()


class Vehicle:
    """A vehicle's inputs per step, and the (empty) step it runs when they are complete."""

    def __init__(self, child: Child, vid: int, nbrs: list[int], steps: int) -> None:
        p = child.prefix
        self.lock = threading.Lock()
        self.inputs: dict[int, int] = {}  # step -> sensor + neighbour estimates received
        self.next_k, self.steps, self.need, self.started = 0, steps, len(nbrs) + 1, False
        self.one = child.spec.get("pattern") == "one"
        self.control = child.pub(f"{p}/vehicle/{vid}/control")
        self.estimate = child.pub(f"{p}/vehicle/{vid}/estimate")
        for key in [f"{p}/vehicle/{vid}/sensor", *(f"{p}/vehicle/{j}/estimate" for j in nbrs)]:
            child.sub(key, self.on_input)

    def on_input(self, sample: zenoh.Sample | None) -> None:
        """sensor[k] or a neighbour's estimate k (``None``: start); run what is complete."""
        ran: list[int] = []
        with self.lock:
            if sample is None:
                self.started = True
            else:
                k = step_of(sample)
                self.inputs[k] = self.inputs.get(k, 0) + 1
            k = self.next_k
            while self.started and k < self.steps and self.inputs.get(k) == self.need:
                del self.inputs[k]
                ran.append(k)
                k += 1
            self.next_k = k
        for k in ran:  # the step itself: nothing to compute, just the two puts
            if not self.one:
                self.control.put(payload(k, CONTROL_BYTES))
            self.estimate.put(payload(k + 1, ESTIMATE_BYTES))

    def first_estimate(self) -> bytes:
        """estimate[0], put once the neighbours are subscribed."""
        return payload(0, ESTIMATE_BYTES)

    def begin(self) -> None:
        """The start: run whatever is complete already."""
        self.on_input(None)


def run_vehicle(spec: dict[str, Any]) -> None:
    """A purely reactive vehicle; idles after its last step until SIGTERM."""
    child = Child(spec)
    try:
        vid, nbrs = spec["id"], spec["neighbours"]
        if spec.get("work") == "bound":
            from floor_bound import BoundVehicle

            vehicle: Any = BoundVehicle(child, vid, nbrs, spec["steps"])
        else:
            vehicle = Vehicle(child, vid, nbrs, spec["steps"])
        child.ready(f"vehicle/{vid}", {"physics", *(f"vehicle/{j}" for j in nbrs)})
        vehicle.estimate.put(vehicle.first_estimate())  # neighbours are subscribed now
        vehicle.begin()
        child.idle()
        if getattr(vehicle, "rejects", 0):  # the bound's checks: an honest fleet has none
            print(f"vehicle-{vid}: {vehicle.rejects} inputs rejected", file=sys.stderr)
    finally:
        child.close()
