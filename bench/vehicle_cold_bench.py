"""A vehicle step's own Python, cold: rallypoint against the floor and a lower bound, one command.

    .venv/bin/python bench/vehicle_cold_bench.py [--base-src DIR] [--steps 3000] [--quick]

Inside a running fleet, 20+ processes share 2 cores: every vehicle callback runs with its
code and data evicted from the caches by the others, and costs ~3× what the same code
costs in a tight loop (docs/benchmarks.md, "Issue 14, fourth pass"). A tight-loop timing
therefore under-states the fleet's cost, and a fleet's per-process CPU moves with the
host's load by more than a 10 % change. This bench models the cold case in one process:
before each step it overwrites a 24 MB buffer and runs 300 freshly compiled functions
(evicting the data and code caches, as the other processes do), then times the step's
four callbacks (three neighbour estimates, then the sensor that completes the step) with
``perf_counter_ns``. ``p25``/``p50`` over the steps; ``warm`` is µs per step in a tight
loop. Each side runs in a fresh child interpreter:

- **rallypoint** (``lockstep``, ``realtime``): vehicle 4 of paper-leaderless (three
  neighbours), a real :class:`VehicleNode`, each input through
  ``DirectSubscriber._on_zenoh_thread`` and the participant's reject counting, exactly
  the fleet's path from a Zenoh sample to the two published payloads (the puts and the
  participant are stand-ins: no network).
- **floor**: the floor benchmark's vehicle (bench/floor_roles.py): the same inputs, no maths,
  no checks.
- **bound**: the least a Python vehicle with the same wire checks does: four fast-record
  decodes with the stamp, finite and bound checks, a dict of the step's inputs, the
  kernel (:class:`VehicleKernel`) and the two fast-record packs. No mailbox, link
  counters, age of information, loop timing or hold-last.
- with ``--base-src``: rallypoint from an older ``src`` (default: a ``git archive`` of
  main), interleaved with the current tree.

Writes bench/results/vehicle_cold_bench.json (``_quick`` with --quick) with the load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from base_tree import base_src, run_child

REPO = Path(__file__).resolve().parents[1]
TS = 0.01


class _Payload:
    __slots__ = ("b",)

    def __init__(self, b: bytes) -> None:
        self.b = b

    def to_bytes(self) -> bytes:
        return self.b


class _Sample:
    """What a Zenoh sample gives a callback: its key and its payload's bytes."""

    __slots__ = ("key_expr", "payload")

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(payload)


def _time(feed: Callable[[int, int], None], steps: int, warm_from: int) -> dict[str, float]:
    """Cold µs per step (each step after an eviction) and warm µs per step."""
    junk, fill = bytearray(24 << 20), bytes(24 << 20)
    code = [compile(f"def f{i}(a):\n    return a * {i} + {i}\n", "j", "exec") for i in range(300)]
    per = []
    half = warm_from + (steps - warm_from) // 2
    for k in range(warm_from, half):
        junk[:] = fill  # the data caches: what the other processes' work leaves behind
        for c in code:  # the code caches: fresh code objects and their bytecode
            exec(c, {})
        t0 = time.perf_counter_ns()
        feed(k, k + 1)
        per.append(time.perf_counter_ns() - t0)
    t0 = time.perf_counter_ns()
    feed(half, steps)
    warm = (time.perf_counter_ns() - t0) / (steps - half) / 1e3
    per.sort()
    n = len(per)
    return {"cold_p25_us": per[n // 4] / 1e3, "cold_p50_us": per[n // 2] / 1e3, "warm_us": warm}


def _inputs(
    steps: int, clock: str = "lockstep"
) -> tuple[Any, list[int], list[bytes], dict[int, list[bytes]]]:
    from rallypoint.fleet.assemble import build_briefs
    from rallypoint.runtime.briefs import RunInfo
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve
    from rallypoint.wire.fast import encode_fast
    from rallypoint.wire.messages import EstimateMsg, SensorMsg

    res = resolve(load_scenario(REPO / "configs" / "paper-leaderless.toml", {}))
    run = RunInfo("cold", res.topology.n, TS, steps + 5, clock, 1.0, {}, has_leader=False)
    brief = build_briefs(res, run)[1][3]  # vehicle 4: neighbours 2, 3 and 5
    nz = len(brief.observer0) - 2
    order = [j for j, _ in brief.neighbours]
    sensors = [encode_fast(SensorMsg(k, k * TS, 0.01 * (k % 97) - 0.4)) for k in range(steps)]
    ests = {
        j: [
            encode_fast(EstimateMsg(j, k, k * TS, 0.1 * j, -0.05 * j, (0.01,) * nz, 0.02))
            for k in range(steps)
        ]
        for j in order
    }
    return brief, order, sensors, ests


def _child_rallypoint(clock: str, steps: int) -> dict[str, Any]:
    import threading
    from functools import partial

    from rallypoint.runtime import bridge
    from rallypoint.runtime.clock import LoopStats, RealtimeClock
    from rallypoint.runtime.vehicle_node import VehicleNode
    from rallypoint.wire.messages import DecodeError

    brief, order, sensors, ests = _inputs(steps, clock)
    node = VehicleNode(brief, lambda _r: None, None)

    class Part:  # the participant's part of the path: its lock, its reject count
        lock = threading.Lock()
        rejects = 0

    node._part = Part()  # type: ignore[assignment]
    node._put_control = node._put_estimate = lambda _b: None
    node._put_health = None  # lockstep's every-0.5-s report: not per step
    node.clock = RealtimeClock(time.time_ns(), TS, 1.0)
    node.stats = LoopStats(node.clock if clock == "realtime" else None)
    node.next_k = 0

    def direct(key: str, handler: Callable[[bytes, str, int], None]) -> Any:
        def deliver(k: str, payload: bytes, now: int) -> None:
            try:
                handler(payload, k, now)
            except DecodeError:
                Part.rejects += 1

        class NoSession:
            def declare_subscriber(self, _key: str, _handler: Any) -> None:
                return None

        return bridge.DirectSubscriber(NoSession(), key, deliver)._on_zenoh_thread  # type: ignore[arg-type]

    on_sensor = direct("c/vehicle/4/sensor", node._on_sensor)
    on_est = [direct(f"c/vehicle/{j}/estimate", partial(node._on_estimate, j)) for j in order]
    samples = [
        (
            [_Sample(f"c/vehicle/{j}/estimate", ests[j][k]) for j in order],
            _Sample("c/vehicle/4/sensor", sensors[k]),
        )
        for k in range(steps)
    ]
    period = node.clock.period_ns

    def feed(lo: int, hi: int) -> None:
        for k in range(lo, hi):
            es, s = samples[k]
            if clock == "realtime":  # the inputs of step k come 0.1 period after its deadline
                node.clock.epoch_mono_ns = time.monotonic_ns() - int((k + 0.1) * period)
            for cb, e in zip(on_est, es, strict=True):
                cb(e)
            on_sensor(s)

    feed(0, 500)
    out = _time(feed, steps, 500)
    assert node.next_k == steps and node.stale_steps == 0 and Part.rejects == 0, node.next_k
    return out


def _child_floor(steps: int) -> dict[str, Any]:
    sys.path.insert(0, str(REPO / "bench"))
    import floor_roles

    class Child:
        prefix = "c"

        def __init__(self) -> None:
            self.spec = {"pattern": "two"}
            self.subs: dict[str, Callable[[Any], None]] = {}

        def sub(self, key: str, fn: Callable[[Any], None]) -> None:
            self.subs[key] = fn

        def pub(self, _key: str) -> Any:
            class Pub:
                def put(self, _b: bytes) -> None:
                    pass

            return Pub()

    child = Child()
    order = [2, 3, 5]
    vehicle = floor_roles.Vehicle(child, 4, order, steps + 5)  # type: ignore[arg-type]
    vehicle.on_input(None)
    sensor_key, *est_keys = list(child.subs)
    samples = [
        [_Sample(key, floor_roles.payload(k, 64)) for key in est_keys]
        + [_Sample(sensor_key, floor_roles.payload(k, 32))]
        for k in range(steps)
    ]
    subs = child.subs

    def feed(lo: int, hi: int) -> None:
        for k in range(lo, hi):
            for s in samples[k]:
                subs[s.key_expr](s)

    feed(0, 500)
    out = _time(feed, steps, 500)
    assert vehicle.next_k == steps
    return out


def _child_bound(steps: int) -> dict[str, Any]:
    from rallypoint.wire.fast import estimate_fields, pack_control, pack_estimate, sensor_fields

    brief, order, sensors, ests = _inputs(steps)
    kern = brief.gains.kernel(TS)
    weights, b, bound = dict(brief.neighbours), brief.b, 1e6
    state: dict[str, Any] = {"k": 0, "est": tuple(float(a) for a in brief.observer0)}
    inputs: dict[int, dict[int, Any]] = {}

    def arrive(k: int, source: int, value: Any) -> None:
        got = inputs.setdefault(k, {})
        got[source] = value
        if k != state["k"] or len(got) != len(weights) + 1:
            return
        del inputs[k]
        est = state["est"]
        nbrs = [(weights[j], m.x, m.v) for j, m in got.items() if j]
        sx, sv, sy = kern.relative_terms(est[0], est[1], nbrs, b, 0.0)
        u = kern.control(est[1], est[2:], sx, sv)
        est = state["est"] = kern.observer_step(est, u, sy - got[0])
        pack_control(4, k, k * TS, u)
        pack_estimate(4, k + 1, (k + 1) * TS, est[0], est[1], est[2:], u)
        state["k"] = k + 1

    def on_sensor(payload: bytes) -> None:
        k, _t, yr = sensor_fields(payload)
        if k > state["k"] + 2 or not -bound <= yr <= bound:
            raise ValueError("stamp or bound")
        arrive(k, 0, yr)

    def on_estimate(j: int, payload: bytes) -> None:
        m = estimate_fields(payload, j)
        if m.k > state["k"] + 2:
            raise ValueError("stamp")
        for x in (m.x, m.v, m.u, *m.z):
            if not -bound <= x <= bound:
                raise ValueError("bound")
        arrive(m.k, j, m)

    def feed(lo: int, hi: int) -> None:
        for k in range(lo, hi):
            for j in order:
                on_estimate(j, ests[j][k])
            on_sensor(sensors[k])

    feed(0, 500)
    out = _time(feed, steps, 500)
    assert state["k"] == steps
    return out


def _run_child(src: Path, what: str, arg: int) -> dict[str, Any]:
    return run_child(__file__, src, what, arg)


def bench(args: argparse.Namespace) -> dict[str, Any]:
    steps = 1200 if args.quick else args.steps
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"rallypoint": REPO / "src"}
        if args.base_src is not None or not args.quick:
            trees["base"] = base_src(args.base_src, Path(tmp))
        doc: dict[str, Any] = {
            "command": " ".join(["bench/vehicle_cold_bench.py", *sys.argv[1:]]),
            "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
            "nproc": os.cpu_count(),
            "python": sys.version.split()[0],
            "steps": steps,
            "load_avg_start": list(os.getloadavg()),
            "runs": {},
        }
        runs: dict[str, list[dict[str, Any]]] = doc["runs"]
        for _ in range(1 if args.quick else args.repeats):  # interleaved: load hits all alike
            for name, src in trees.items():
                for clock in ("lockstep", "realtime"):
                    runs.setdefault(f"{name}_{clock}", []).append(
                        _run_child(src, f"rallypoint_{clock}", steps)
                    )
            runs.setdefault("floor", []).append(_run_child(REPO / "src", "floor", steps))
            runs.setdefault("bound", []).append(_run_child(REPO / "src", "bound", steps))
        doc["median_cold_p50_us"] = {
            name: statistics.median(r["cold_p50_us"] for r in rs) for name, rs in runs.items()
        }
        doc["load_avg_end"] = list(os.getloadavg())
    return doc


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="1200 steps, one round, no base")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--base-src", help="src/ of the code to compare with (default: main)")
    p.add_argument("--out", type=Path, help="JSON path (default bench/results/...)")
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        what, steps = args.child[0], int(args.child[1])
        if what.startswith("rallypoint_"):
            result = _child_rallypoint(what.removeprefix("rallypoint_"), steps)
        else:
            result = {"floor": _child_floor, "bound": _child_bound}[what](steps)
        print(json.dumps(result))
        return
    doc = bench(args)
    out = args.out or REPO / "bench" / "results" / (
        "vehicle_cold_bench_quick.json" if args.quick else "vehicle_cold_bench.json"
    )
    out.write_text(json.dumps(doc, indent=1))
    print(f"load {doc['load_avg_start']} -> {doc['load_avg_end']} on {doc['nproc']} cores")
    for name, us in doc["median_cold_p50_us"].items():
        print(f"{name:>20}: cold p50 {us:6.1f} µs per step")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
