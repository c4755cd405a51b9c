"""The vehicle's hot path (issue 14): step work, decode cost per message, RSS after imports.

One command, before and after in the same run (ratios on a shared host mean something,
absolute numbers less):

    .venv/bin/python bench/hotpath_bench.py [--base-src DIR] [--steps 3000] [--quick]

``--base-src`` is the ``src`` of the code to compare against (default: a ``git archive`` of
``main`` unpacked into a temporary directory). Each measurement runs in a fresh child
interpreter with that tree first on ``sys.path``:

- **step work**: one real :class:`VehicleNode` (vehicle 1 of paper-leaderless, lockstep) on
  the in-memory bus; the bench plays its physics and neighbours with payloads encoded
  before timing (fast records when the tree has them). ``work_p50_us`` is the node's own
  measure (LoopStats: the step, its two encodes and puts); ``cpu_per_step_us`` is the
  child's CPU time per step over the whole loop (decodes, mailbox, bus and bench included).
- **decode**: µs per message for the general codec, the fast record's decoder
  (``wire/fast.py``, struct) and msgspec (msgpack array → typed Struct, validated in C).
- **in-process fleet**: paper-leaderless, lockstep, 20 simulated s, every node in one
  process on the in-memory bus (``run_in_process``, what the lockstep tests run): CPU s.
- **memory**: RSS and PSS of a fresh interpreter after importing what a vehicle process
  imports (``rallypoint.fleet.programs`` and ``rallypoint.runtime.vehicle_node``).

Writes bench/results/hotpath_bench.json (``_quick`` with --quick) with nproc and load.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from base_tree import base_src, run_child

REPO = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- children


def _child_step(steps: int) -> dict[str, Any]:
    import asyncio

    from rallypoint.fleet.assemble import build_briefs
    from rallypoint.runtime.briefs import RunInfo
    from rallypoint.runtime.memory_bus import MemoryBus
    from rallypoint.runtime.vehicle_node import VehicleNode
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve
    from rallypoint.wire.codec import decode, encode
    from rallypoint.wire.keys import Keys
    from rallypoint.wire.messages import EstimateMsg, HealthMsg, SensorMsg, StartMsg, StopMsg

    try:
        from rallypoint.runtime.participant import fast_encode as enc  # type: ignore[attr-defined]
    except ImportError:
        enc = encode
    ts = 0.01
    res = resolve(load_scenario(REPO / "configs" / "paper-leaderless.toml", {}))
    run = RunInfo("hotpath", res.topology.n, ts, steps, "lockstep", 1.0, {}, has_leader=False)
    brief = build_briefs(res, run)[1][0]
    nz = len(brief.observer0) - 2
    keys = Keys("hotpath")
    sensors = [enc(SensorMsg(k, k * ts, 0.01 * (k % 97) - 0.4)) for k in range(steps)]
    ests = {
        j: [
            enc(EstimateMsg(j, k, k * ts, 0.1 * j, -0.05 * j, (0.01,) * nz, 0.02))
            for k in range(steps)
        ]
        for j, _ in brief.neighbours
    }

    async def main() -> dict[str, Any]:
        bus = MemoryBus()
        node = VehicleNode(brief, lambda _r: None, bus.transport("vehicle-1"))
        peers = bus.transport("bench")
        got: list[int] = []
        health: list[HealthMsg] = []
        progress = asyncio.Event()

        def on_est(_key: str, raw: bytes) -> None:
            got.append(decode(raw, EstimateMsg).k)
            progress.set()

        peers.subscribe(keys.estimate(1), on_est)
        peers.subscribe(keys.health(1), lambda _k, raw: health.append(decode(raw, HealthMsg)))
        ready = peers.alive_watcher(keys.ready("vehicle", 1))
        peers.token(keys.alive("physics"))
        for j, _ in brief.neighbours:
            peers.token(keys.alive("vehicle", j))
        put_sensor = peers.publisher(keys.sensor(1))
        put_est = {j: peers.publisher(keys.estimate(j)) for j, _ in brief.neighbours}
        task = asyncio.ensure_future(node.run_async())
        assert await ready.wait_for([keys.ready("vehicle", 1)], 30.0)
        peers.publisher(keys.start).put(encode(StartMsg(time.time_ns(), 1.0, ts)))
        while not got:
            await asyncio.sleep(0.001)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for k in range(steps):
            progress.clear()
            put_sensor.put(sensors[k])
            for j, pub in put_est.items():
                pub.put(ests[j][k])
            while got[-1] < k + 1:
                await progress.wait()
                progress.clear()
        cpu1, wall1 = time.process_time(), time.perf_counter()
        while not any(h.extra.get("final") == 1 for h in health):
            await asyncio.sleep(0.005)
        peers.publisher(keys.stop).put(encode(StopMsg("bench over")))
        await asyncio.wait_for(task, 10.0)
        final = next(h for h in health if h.extra.get("final") == 1)
        return {
            "steps": steps,
            "work_p50_us": float(final.extra["work_p50_ms"]) * 1e3,
            "work_p99_us": float(final.extra["work_p99_ms"]) * 1e3,
            "cpu_per_step_us": (cpu1 - cpu0) / steps * 1e6,
            "wall_per_step_us": (wall1 - wall0) / steps * 1e6,
        }

    return asyncio.run(main())


def _per_call_us(fn: Any, arg: Any, n: int) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(arg)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def _child_decode(n: int) -> dict[str, Any]:
    from rallypoint.wire.codec import decode, encode
    from rallypoint.wire.messages import ControlMsg, EstimateMsg, SensorMsg

    est = EstimateMsg(3, 1234, 12.34, 1.5, -0.25, (0.125, -0.5), 0.75)
    sen = SensorMsg(1234, 12.34, 0.5)
    ctl = ControlMsg(3, 1234, 12.34, 0.75)
    out: dict[str, Any] = {
        "general_codec": {
            "sensor": _per_call_us(lambda p: decode(p, SensorMsg), encode(sen), n),
            "estimate": _per_call_us(lambda p: decode(p, EstimateMsg), encode(est), n),
            "control": _per_call_us(lambda p: decode(p, ControlMsg), encode(ctl), n),
        }
    }
    try:
        from rallypoint.wire import fast  # type: ignore[attr-defined]
    except ImportError:
        return out
    out["fast_struct"] = {
        "sensor": _per_call_us(fast.sensor_fields, fast.encode_fast(sen), n),
        "estimate": _per_call_us(lambda p: fast.estimate_fields(p, 3), fast.encode_fast(est), n),
        "control": _per_call_us(fast.control_fields, fast.encode_fast(ctl), n),
        "sizes_bytes": {
            "sensor": len(fast.encode_fast(sen)),
            "estimate": len(fast.encode_fast(est)),
            "general_estimate": len(encode(est)),
        },
    }
    out["fast_struct"]["general_codec_of_fast_record"] = _per_call_us(
        lambda p: decode(p, EstimateMsg), fast.encode_fast(est), n
    )
    try:
        import msgspec
    except ImportError:
        out["msgspec"] = None
        return out
    out["msgspec"] = _msgspec_costs(msgspec, n)
    return out


def _msgspec_costs(msgspec: Any, n: int) -> dict[str, float]:
    """msgspec as strict as the fast record: array-like typed Structs, floats finite (a check
    msgspec does not make: done after, as the fast decoder does), ints in range (Meta)."""
    from typing import Annotated

    k_t = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
    id_t = Annotated[int, msgspec.Meta(ge=1, le=2**32 - 1)]

    opts = {"array_like": True, "frozen": True}
    Sensor = msgspec.defstruct("Sensor", [("k", k_t), ("t", float), ("yr", float)], **opts)
    z_t = Annotated[tuple[float, ...], msgspec.Meta(max_length=255)]
    fields = [("vehicle", id_t), ("k", k_t), ("t", float), ("x", float), ("v", float)]
    Estimate = msgspec.defstruct("Estimate", [*fields, ("u", float), ("z", z_t)], **opts)

    dec_s = msgspec.msgpack.Decoder(Sensor)
    dec_e = msgspec.msgpack.Decoder(Estimate)
    enc = msgspec.msgpack.Encoder()

    def sensor(p: bytes) -> tuple[int, float, float]:
        m = dec_s.decode(p)
        if (m.t - m.t) + (m.yr - m.yr) != 0.0:
            raise ValueError("not finite")
        return m.k, m.t, m.yr

    def estimate(p: bytes) -> Any:
        m = dec_e.decode(p)
        acc = (m.t - m.t) + (m.x - m.x) + (m.v - m.v) + (m.u - m.u)
        for a in m.z:
            acc += a - a
        if acc != 0.0 or m.vehicle != 3:
            raise ValueError("bad")
        return m

    return {
        "sensor": _per_call_us(sensor, enc.encode(Sensor(1234, 12.34, 0.5)), n),
        "estimate": _per_call_us(
            estimate, enc.encode(Estimate(3, 1234, 12.34, 1.5, -0.25, 0.75, (0.125, -0.5))), n
        ),
    }


def _child_fleet(seconds: int) -> dict[str, Any]:
    """paper-leaderless, lockstep, in process (``run_in_process``: every node on the memory
    bus in one loop): wall and CPU per simulated second, the whole fleet's Python."""
    from rallypoint.fleet.in_process import run_in_process
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve

    over = {"timing.duration": float(seconds), "timing.clock": "lockstep"}
    res = resolve(load_scenario(REPO / "configs" / "paper-leaderless.toml", over))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    run = asyncio.run(run_in_process(res, timeout_s=600))
    cpu1, wall1 = time.process_time(), time.perf_counter()
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    return {
        "simulated_s": seconds,
        "wall_s": wall1 - wall0,
        "cpu_s": cpu1 - cpu0,
        "x_real_time": seconds / (wall1 - wall0),
    }


def _child_memory() -> dict[str, Any]:
    import rallypoint.fleet.programs
    import rallypoint.runtime.vehicle_node  # noqa: F401

    def field(path: str, name: str) -> float:
        for line in Path(path).read_text().splitlines():
            if line.startswith(name + ":"):
                return int(line.split()[1]) / 1024.0
        return float("nan")

    return {
        "rss_mb": field("/proc/self/status", "VmRSS"),
        "pss_mb": field("/proc/self/smaps_rollup", "Pss"),
        "numpy_loaded": "numpy" in sys.modules,
        "scipy_loaded": "scipy" in sys.modules,
    }


# ----------------------------------------------------------------------------- parent


def _run_child(src: Path, what: str, arg: int) -> dict[str, Any]:
    return run_child(__file__, src, what, arg)


def bench(args: argparse.Namespace) -> dict[str, Any]:
    steps = 300 if args.quick else args.steps
    n_dec = 2000 if args.quick else 20000
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"before": base_src(args.base_src, Path(tmp)), "after": REPO / "src"}
        doc: dict[str, Any] = {
            "quick": bool(args.quick),
            "nproc": os.cpu_count(),
            "load_avg_start": list(os.getloadavg()),
            "python": sys.version.split()[0],
            "base_src": str(args.base_src or "git archive main"),
        }
        for name, src in trees.items():
            # interleaved: before, after, before, after — the host's load hits both alike
            doc[name] = {"step_runs": [], "memory": _run_child(src, "memory", 0)}
        for _ in range(1 if args.quick else 2):
            for name, src in trees.items():
                doc[name]["step_runs"].append(_run_child(src, "step", steps))
        for name, src in trees.items():
            runs = doc[name]["step_runs"]
            doc[name]["step"] = min(runs, key=lambda r: r["work_p50_us"])
            doc[name]["decode_us"] = _run_child(src, "decode", n_dec)
        for name, src in trees.items():
            doc[name]["in_process_fleet"] = _run_child(src, "fleet", 5 if args.quick else 20)
        b, a = doc["before"], doc["after"]
        doc["ratios"] = {
            "work_p50_after_over_before": a["step"]["work_p50_us"] / b["step"]["work_p50_us"],
            "cpu_per_step_after_over_before": a["step"]["cpu_per_step_us"]
            / b["step"]["cpu_per_step_us"],
            "rss_after_over_before": a["memory"]["rss_mb"] / b["memory"]["rss_mb"],
            "in_process_fleet_cpu_after_over_before": a["in_process_fleet"]["cpu_s"]
            / b["in_process_fleet"]["cpu_s"],
        }
        doc["load_avg_end"] = list(os.getloadavg())
    return doc


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="300 steps, fewer decodes")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--base-src", help="src/ of the code to compare with (default: main)")
    p.add_argument("--out", type=Path, help="JSON path (default bench/results/hotpath_bench*.json)")
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        what, arg = args.child[0], int(args.child[1])
        fn = {"step": _child_step, "decode": _child_decode, "fleet": _child_fleet}.get(what)
        print(json.dumps(_child_memory() if what == "memory" else fn(arg)))  # type: ignore[misc]
        return
    doc = bench(args)
    out = args.out or REPO / "bench" / "results" / (
        "hotpath_bench_quick.json" if args.quick else "hotpath_bench.json"
    )
    out.write_text(json.dumps(doc, indent=1))
    b, a = doc["before"], doc["after"]
    print(f"load {doc['load_avg_start']} -> {doc['load_avg_end']} on {doc['nproc']} cores")
    for name, d in (("before", b), ("after", a)):
        s, m = d["step"], d["memory"]
        print(
            f"{name:>6}: work p50 {s['work_p50_us']:.1f} µs, "
            f"cpu/step {s['cpu_per_step_us']:.1f} µs,"
            f" RSS {m['rss_mb']:.1f} MB PSS {m['pss_mb']:.1f} MB, numpy {m['numpy_loaded']}"
        )
    print(json.dumps(a["decode_us"], indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
