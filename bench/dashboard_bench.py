"""Dashboard throughput: scalars per second it logs while keeping up, and its CPU share.

    .venv/bin/python bench/dashboard_bench.py [--vehicles 10,50,100] [--duration 20] [--rate 50]
        [--wire fast|general] [--base-src DIR|main]

For each fleet size N the bench spawns the real dashboard process (``agents/dashboard.py``,
sink ``save``) and, from this process over real Zenoh on loopback, publishes what a fleet
of N vehicles publishes at ``--rate`` Hz on the real key space: per step the truth (N
positions, speeds, disturbances), N sensor readings, N estimates and N controls (sensors,
estimates and controls with congestion control BLOCK, as the vehicles do), and every 0.5 s
N health messages with per-link counters. Payloads are encoded before the run, so the
publisher's own CPU is small. At the end the dashboard is stopped by SIGINT (as the
launcher stops it) and its ``dashboard.json`` is read: samples received / logged /
downsampled, the largest backlog and lag, the values (scalars and point coordinates) it
sent to Rerun per second, and its CPU seconds per wall second (all its threads).

``--wire`` is how sensors, estimates and controls are encoded: ``fast`` (default) the
fixed-layout records the fleet's processes send (docs/wire.md, "Fast layout"), ``general``
the msgpack maps of the general codec. ``--base-src`` runs, for every N, the dashboard of
another tree first (its ``src``, or ``main`` for a ``git archive`` of main) and then this
tree's, on the same traffic, and reports this one's CPU share over the base's: a ratio
measured side by side, which on a shared host means more than either number.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from base_tree import base_src
from rallypoint.fleet.launch_options import program_argv
from rallypoint.fleet.procs import ChildProcesses
from rallypoint.runtime.briefs import DashboardBrief, RunInfo, write_brief
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohNode, ZenohSettings
from rallypoint.wire.codec import encode
from rallypoint.wire.fast import encode_fast
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    ControlMsg,
    EstimateMsg,
    HealthMsg,
    LinkHealth,
    SensorMsg,
    StartMsg,
    TruthMsg,
)

TS_HEALTH = 0.5
REPO = Path(__file__).resolve().parent.parent


def per_step_encoder(wire: str) -> Any:
    """The encoder of the per-step messages: fast records, or the general codec."""
    if wire == "general":
        return encode
    return lambda msg: encode_fast(msg) or encode(msg)


def ring(n: int) -> list[tuple[int, int, float]]:
    """A ring graph (1-based edges)."""
    return [(i, i % n + 1, 1.0) for i in range(1, n + 1)] if n > 2 else [(1, 2, 1.0)]


def traffic(
    keys: Keys, n: int, steps: int, ts: float, sensors: bool = True, wire: str = "fast"
) -> list[list[tuple[str, bytes, bool]]]:
    """Pre-encoded payloads per step: (key, payload, reliable)."""
    fast = per_step_encoder(wire)
    rng = np.random.default_rng(1)
    x = rng.normal(0, 20, n)
    out: list[list[tuple[str, bytes, bool]]] = []
    edges = ring(n)
    nbrs: dict[int, list[int]] = {i: [] for i in range(1, n + 1)}
    for i, j, _ in edges:
        nbrs[i].append(j)
        nbrs[j].append(i)
    every = max(1, round(TS_HEALTH / ts))
    for k in range(steps + 1):
        t = k * ts
        xs = x * np.exp(-0.05 * t)
        step: list[tuple[str, bytes, bool]] = [
            (keys.truth, encode(TruthMsg.from_arrays(k, t, xs, -0.05 * xs, np.ones(n))), False)
        ]
        for i in range(1, n + 1):
            xi = float(xs[i - 1])
            if sensors:
                step.append((keys.sensor(i), fast(SensorMsg(k=k, t=t, yr=xi)), True))
            est = EstimateMsg(vehicle=i, k=k, t=t, x=xi + 0.01, v=0.0, z=(1.0,), u=0.1)
            step.append((keys.estimate(i), fast(est), True))
            if k < steps:
                step.append((keys.control(i), fast(ControlMsg(vehicle=i, k=k, t=t, u=0.1)), True))
        if k % every == 0 or k == steps:
            for i in range(1, n + 1):
                links = tuple(
                    LinkHealth(peer=j, received=k, lost=0, late=0, age_p50=ts, age_p99=ts)
                    for j in nbrs[i]
                )
                h = HealthMsg(
                    vehicle=i,
                    t=t,
                    k=k,
                    period_p50=ts,
                    period_p99=ts,
                    period_max=ts,
                    late_steps=0,
                    missed_inputs=0,
                    links=links,
                    rejects=0,
                    extra={"final": int(k == steps), "lateness_p99_ms": 0.3},
                )
                step.append((keys.health(i), encode(h), False))
        out.append(step)
    return out


async def one(
    n: int,
    duration: float,
    rate: float,
    work: Path,
    sensors: bool = True,
    wire: str = "fast",
    src: Path | None = None,
) -> dict[str, Any]:
    """Run the dashboard (of the tree ``src``, default this one) against N synthetic
    vehicles; return its counters and ours."""
    ts = 1.0 / rate
    steps = round(duration / ts)
    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    keys = Keys(fleet)
    port = free_tcp_port()
    run = RunInfo(
        fleet=fleet,
        n=n,
        sample_period=ts,
        steps=steps,
        clock="realtime",
        time_scale=1.0,
        zenoh={
            "mode": "peer",
            "listen": ["tcp/127.0.0.1:0"],
            "connect": [loopback_endpoint(port)],
            "multicast_scouting": False,
        },
        has_leader=False,
        dashboard=True,
    )
    out_dir = work / f"n{n}" / (src.parent.name if src is not None else "this")
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = DashboardBrief(
        run=run,
        run_id=fleet,
        title=f"bench-{n}",
        sink="save",
        url="",
        web_port=9090,
        grpc_port=9876,
        recording=fleet,
        rrd_path=str(out_dir / "recording.rrd"),
        report_path=str(out_dir / "dashboard.json"),
        edges=ring(n),
        absolute=[1],
        controller="leaderless",
        C_d=[1.0],
        predicted_stop=0.0,
        x_range=[-60.0, 60.0],
    )
    brief = write_brief(out_dir / "dashboard.brief.json", spec)
    t0 = time.perf_counter()
    plan = traffic(keys, n, steps, ts, sensors, wire)
    encode_s = time.perf_counter() - t0
    settings = ZenohSettings(listen=(loopback_endpoint(port),), multicast_scouting=False)
    sent = 0
    late_ticks = 0
    with ChildProcesses(grace_s=10.0) as kids:
        async with ZenohNode(settings) as node:
            ready = node.alive_watcher(keys.ready_all)
            node.token(keys.alive("launcher"))
            env = {"PYTHONPATH": f"{src}{os.pathsep}{REPO}"} if src is not None else None
            kids.spawn(program_argv("dashboard", brief), out_dir / "dashboard.log", env)
            if not await ready.wait_for([keys.ready("dashboard")], timeout=60.0):
                raise SystemExit(f"N={n}: dashboard not ready; see {out_dir / 'dashboard.log'}")
            pubs: dict[str, Any] = {}
            for step in plan[:1]:
                for key, _, reliable in step:
                    pubs[key] = node.publisher(key, reliable=reliable)
            for i in range(1, n + 1):  # health keys appear on later steps
                pubs[keys.health(i)] = node.publisher(keys.health(i), reliable=False)
            await asyncio.sleep(1.0)  # gossip meshes the dashboard with us
            start = node.publisher(keys.start)
            epoch = time.time_ns() + 200_000_000
            start.put(encode(StartMsg(epoch, 1.0, ts)))
            t_start = time.monotonic() + 0.2
            for k, step in enumerate(plan):
                due = t_start + k * ts
                delay = due - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                elif delay < -ts:
                    late_ticks += 1
                for key, payload, _ in step:
                    pubs[key].put(payload)
                sent += len(step)
            await asyncio.sleep(1.5)  # let the last ticks drain
            kids.stop_all()
    report: dict[str, Any] = json.loads((out_dir / "dashboard.json").read_text())
    samples = report["samples"]
    data_sent = sent - (n * (steps + 1) if sensors else 0)  # sensors are ignored by design
    return {
        "vehicles": n,
        "src": str(src) if src is not None else "this tree",
        "wire": wire,
        "sensors_published": sensors,
        "rate_hz": rate,
        "duration_s": duration,
        "messages_sent": sent + 1,
        "data_samples_sent": data_sent + 1,
        "received": samples["received"],
        "logged": samples["logged"],
        "downsampled": samples["downsampled"],
        "dropped": samples["dropped"],
        "late": samples["late"],
        "backlog_max": report["backlog_max"],
        "lag_max_ms": report["lag_max_ms"],
        "downsample_max": report["downsample_max"],
        "values_per_s": report["values_per_s"],
        "cpu_share": report["cpu_share"],
        "tick_p99_ms": report["tick"]["p99_ms"],
        "publisher_late_ticks": late_ticks,
        "encode_s": encode_s,
        "rrd_mb": (out_dir / "recording.rrd").stat().st_size / 1e6,
    }


def main() -> int:
    """Parse, run every N, print a table and the JSON."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--vehicles", default="10,50,100")
    p.add_argument("--duration", type=float, default=20.0, help="simulated = wall seconds")
    p.add_argument("--rate", type=float, default=50.0, help="steps per second (1/T_s)")
    p.add_argument("--out", type=Path, help="keep the recordings here (default: a temp dir)")
    p.add_argument("--json", type=Path, help="also write the results here")
    p.add_argument(
        "--no-sensors", action="store_true", help="do not publish sensor readings (the fleet does)"
    )
    p.add_argument("--wire", choices=("fast", "general"), default="fast")
    p.add_argument("--base-src", help="src/ of a tree to compare with first (or: main)")
    args = p.parse_args()
    sizes = [int(a) for a in args.vehicles.split(",")]
    results = []
    ratios = []
    load_start = list(os.getloadavg())
    with tempfile.TemporaryDirectory(prefix="rallypoint-dash-bench-") as tmp:
        work = args.out or Path(tmp)
        trees: list[Path | None] = [None]
        if args.base_src:
            trees = [base_src(args.base_src, Path(tmp)), None]
        for n in sizes:
            pair = []
            for src in trees:
                res = asyncio.run(
                    one(n, args.duration, args.rate, work, not args.no_sensors, args.wire, src)
                )
                results.append(res)
                pair.append(res)
                print(
                    f"N = {n:4d} ({res['src']}): received {res['received']:7d}, "
                    f"logged {res['logged']:7d}, downsampled {res['downsampled']:6d}, "
                    f"backlog max {res['backlog_max']:6d}, lag max {res['lag_max_ms']:7.1f} ms, "
                    f"{res['values_per_s'] / 1e3:8.1f} k values/s, "
                    f"CPU {res['cpu_share'] * 100:5.1f} %",
                    flush=True,
                )
            if len(pair) == 2:
                ratios.append(
                    {
                        "vehicles": n,
                        "cpu_share_this_over_base": pair[1]["cpu_share"] / pair[0]["cpu_share"],
                        "lag_max_ms_base_this": [pair[0]["lag_max_ms"], pair[1]["lag_max_ms"]],
                    }
                )
    machine = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
    }
    doc = {
        "machine": machine,
        "command": " ".join(sys.argv),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "load_avg_start": load_start,
        "load_avg_end": list(os.getloadavg()),
        "results": results,
        "ratios": ratios,
    }
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
