"""Fleet benchmarks (runtime issue), side by side in one run:

    .venv/bin/python bench/fleet_bench.py [--quick] [--sizes 10,25,50,100] [--duration 20]

1. control-loop latency — physics publishes sensor[k] → vehicle computes → control[k] back at
   the physics (p50/p99, measured inside the physics of a realtime paper-leaderless fleet) —
   against a raw zenoh-python ping-pong between two processes (plain zenoh callbacks, no
   asyncio) and the same ping-pong through rallypoint's asyncio bridge;
2. realtime scale: ring fleets of N vehicles at 50 Hz (configs/ring-20.toml resized): deadline
   miss rate, CPU and peak RSS per vehicle, time until every process is ready;
3. lockstep speed: paper-leaderless, simulated seconds per wall second.

Writes bench/results/fleet_bench.json. Wall-clock numbers: they depend on the machine and on
what else runs; the JSON records nproc and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

CLI = [sys.executable, "-m", "rallypoint.cli.main"]


def _callback(fn: Any, keep: bool) -> Any:
    """A plain Python callback, or rallypoint's (which keeps the zenoh thread's Python
    thread state between samples, runtime/bridge.py)."""
    if not keep:
        return fn
    from rallypoint.runtime.bridge import zenoh_callback

    return zenoh_callback(fn)


def raw_pingpong(count: int, interval_s: float = 0.0, keep: bool = False) -> dict[str, float]:
    """RTT with plain zenoh callbacks on both sides (the floor for any zenoh-python loop).

    ``interval_s`` spaces the pings: 0 is back to back (hot caches, threads never park);
    the fleet's own period (10 ms) is what a control loop sees — every round trip starts
    from sleeping threads and cold caches. ``keep``: both sides' callbacks keep their
    thread state, as rallypoint's do (the stricter baseline)."""
    import zenoh

    from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint

    port = free_tcp_port()
    prefix = f"rallypoint/bench-raw-{uuid.uuid4().hex[:8]}"
    child = subprocess.Popen(
        [sys.executable, __file__, "--raw-pong", loopback_endpoint(port), prefix, str(int(keep))]
    )
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([loopback_endpoint(port)]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    got = threading.Event()
    rtts: list[float] = []
    try:
        sub = session.declare_subscriber(f"{prefix}/pong", _callback(lambda _s: got.set(), keep))
        pub = session.declare_publisher(f"{prefix}/ping")
        for i in range(count + 300):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(b"x" * 32)
            if not got.wait(1.0):
                continue
            if i >= 300:
                rtts.append((time.perf_counter_ns() - t0) / 1e3)
            if interval_s:
                time.sleep(interval_s)
        sub.undeclare()
    finally:
        session.close()
        child.terminate()
        child.wait(10)
    rtts.sort()
    return {
        "p50_us": statistics.median(rtts),
        "p99_us": rtts[int(0.99 * len(rtts))],
        "n": len(rtts),
    }


def _raw_pong(connect: str, prefix: str, keep: str) -> None:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    pub = session.declare_publisher(f"{prefix}/pong")
    echo = _callback(lambda s: pub.put(s.payload.to_bytes()), keep == "1")
    session.declare_subscriber(f"{prefix}/ping", echo)
    try:
        threading.Event().wait()
    finally:
        session.close()


def up(config: str, *args: str, src: str | None = None) -> dict[str, Any]:
    """One `rallypoint up` run; its summary (``src``: another tree's src/ first on the path)."""
    env = {**os.environ, "PYTHONPATH": src} if src else None
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(
            # The dashboard has its own benchmark (bench/dashboard_bench.py): measure the fleet.
            [
                *CLI,
                "up",
                str(REPO / "configs" / config),  # an absolute path replaces the folder
                "--runs",
                tmp,
                "--quiet",
                "--no-dashboard",
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=900,
            env=env,
        )
        run_dir = next(Path(tmp).iterdir())
        summary: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
        summary["_exit"] = proc.returncode
        return summary


def scale_row(n: int, duration: float) -> dict[str, Any]:
    """Realtime ring of n vehicles at 50 Hz."""
    s = up("ring-20.toml", "--vehicles", str(n), "--duration", str(duration))
    vehicles = s["processes"]["vehicles"].values()
    wall = s["run_phase_s"] or duration
    cpu = [v["cpu_s"] for v in vehicles if v.get("cpu_s") is not None]
    rss = [v["rss_mb"] for v in vehicles if v.get("rss_mb") is not None]
    return {
        "vehicles": n,
        "sample_period_s": s["sample_period"],
        "deadline_miss_rate": s["deadline_miss_rate"],
        "steps_with_stale_inputs": sum(v["steps_with_stale_inputs"] or 0 for v in vehicles),
        "steps_skipped": sum(v.get("steps_skipped") or 0 for v in vehicles),
        "steps_late": sum(v["deadline_misses"] or 0 for v in vehicles),
        "cpu_per_vehicle_pct_of_core": 100 * statistics.mean(cpu) / wall if cpu else None,
        "rss_per_vehicle_mb_median": statistics.median(rss) if rss else None,
        "rss_per_vehicle_mb_max": max(rss) if rss else None,
        "ready_after_s": s["ready_after_s"],
        "zenoh_topology": s.get("zenoh_topology"),
        "pss_per_vehicle_mb_median": statistics.median(
            [v["pss_mb"] for v in vehicles if v.get("pss_mb") is not None] or [0.0]
        ),
        "converged": s["converged"],
        "died": s["died"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes and short runs")
    p.add_argument("--sizes", default="10,25,50,100")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--raw-pong", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.raw_pong:
        _raw_pong(*args.raw_pong)
        return
    import asyncio

    from zenoh_pingpong import ping

    sizes = [10] if args.quick else [int(a) for a in args.sizes.split(",")]
    duration = 5.0 if args.quick else args.duration
    count = 500 if args.quick else 3000
    out: dict[str, Any] = {
        "machine": {"nproc": os.cpu_count(), "loadavg_start": os.getloadavg()},
        "command": " ".join(["bench/fleet_bench.py", *sys.argv[1:]]),
    }
    out["raw_pingpong"] = raw_pingpong(count)
    out["raw_pingpong_paced_10ms"] = raw_pingpong(count // 3 if args.quick else 1500, 0.01)
    out["raw_pingpong_kept_state"] = raw_pingpong(count, keep=True)
    out["raw_pingpong_kept_state_paced_10ms"] = raw_pingpong(
        count // 3 if args.quick else 1500, 0.01, keep=True
    )
    out["bridge_pingpong"] = asyncio.run(ping(count, 32, False))
    # The target's reference is the faster of the two raw variants (the stricter ratio).
    rtt = min(out["raw_pingpong"]["p50_us"], out["raw_pingpong_kept_state"]["p50_us"])
    paced = min(
        out["raw_pingpong_paced_10ms"]["p50_us"],
        out["raw_pingpong_kept_state_paced_10ms"]["p50_us"],
    )
    for name, cfg in (
        ("control_loop", "paper-leaderless.toml"),
        ("control_loop_pair", str(REPO / "bench" / "configs" / "pair-leaderless.toml")),
    ):
        s = up(cfg, "--duration", str(duration * 2))
        ph = s["processes"]["physics"] or {}
        out[name] = {
            "config": Path(cfg).name,
            "vehicles": len(s["processes"]["vehicles"]),
            "p50_us": ph.get("loop_latency_p50_us"),
            "p99_us": ph.get("loop_latency_p99_us"),
            "n": ph.get("loop_latency_count"),
            "p50_over_raw_rtt": (ph.get("loop_latency_p50_us") or 0) / rtt,
            "p50_over_paced_rtt": (ph.get("loop_latency_p50_us") or 0) / paced,
            "deadline_miss_rate": s["deadline_miss_rate"],
            "vehicle_work_p50_us": statistics.median(
                1e3 * (v.get("work_p50_ms") or 0.0) for v in s["processes"]["vehicles"].values()
            ),
        }
        print(json.dumps(out[name]), flush=True)
    out["realtime_scale"] = []
    for n in sizes:
        row = scale_row(n, duration)
        out["realtime_scale"].append(row)
        print(json.dumps(row), flush=True)
    lock = up("paper-leaderless.toml", "--clock", "lockstep", "--duration", str(duration * 2))
    out["lockstep"] = {
        "sim_seconds_per_wall_second": lock["sim_speed"],
        "steps_per_second": lock["steps_expected"] / lock["run_phase_s"],
        "run_phase_s": lock["run_phase_s"],
    }
    out["machine"]["loadavg_end"] = os.getloadavg()
    res = REPO / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / ("fleet_bench_quick.json" if args.quick else "fleet_bench.json")).write_text(
        json.dumps(out, indent=2) + "\n"
    )
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
