"""Floor benchmark: bare zenoh-python processes, rallypoint's message pattern, zero maths.

    .venv/bin/python bench/floor_bench.py [--quick] [--lockstep-steps 3000]
        [--sizes 10,25,50,100] [--duration 20] [--mesh-max N] [--pattern two|one]
        [--work none|bound] [--out PATH]

rallypoint's numbers (bench/fleet_bench.py) add up Zenoh plus the Python callbacks that move
the messages, rallypoint's runtime, and the control maths. This keeps only the first: one
physics and N vehicle processes (their code: bench/floor_roles.py), one Zenoh session
each, configured as rallypoint does it (peer mesh seeded by one process, or above the
launcher's MESH_MAX a router in the parent with the children as clients; one rx worker;
``zenoh_callback``; state under a lock), send the fleet's messages at realistic sizes. A
vehicle "runs" step k, computing nothing, once it holds sensor[k] and every neighbour's
estimate k, then puts control[k], estimate[k+1].

1. lockstep, paper graph (N=5): sensor[k+1] goes out once all controls[k] are in. Steps/s,
   x real time at T_s = 10 ms, CPU of all processes per step.
2. realtime, ring of N at 50 Hz: sensor[k] at t0 + k*T; vehicle i misses step k if control[k]
   is not in by t0 + (k+1)*T. Miss rate after the first second, CPU of each vehicle, the
   physics and the router (% of one core), time until every process is ready.

The gap to fleet_bench's numbers is what rallypoint itself costs. ``--work bound`` runs the
same fleet with real records, the receivers' checks and the maths (bench/floor_bound.py): the
least a Python fleet with rallypoint's wire checks does, between the floor and rallypoint.
CPU: /proc/<pid>/stat (all threads) at the run's start and end; the router's is the parent's
own (it also polls a file).
Writes bench/results/floor_bench.json (_quick with --quick) with nproc and load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from floor_roles import (
    LOCKSTEP_TS,
    PERIOD_S,
    WARMUP_S,
    neighbours,
    run_physics,
    run_vehicle,
)
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohSettings, open_session

REPO = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")

# --- parent side --------------------------------------------------------------------------


def proc_cpu_s(pid: int) -> float:
    """user+sys CPU seconds of ``pid`` (all its threads) from /proc/<pid>/stat."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def self_cpu_s() -> float:
    """user+sys CPU seconds of this process (the router, when there is one)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def report(tmp: Path, procs: dict[str, subprocess.Popen[bytes]], limit: int = 5) -> str:
    """Stderr tails of the children that failed (else of any that wrote to stderr)."""
    failed = [k for k, p in procs.items() if p.poll() not in (None, 0, -signal.SIGTERM)]
    names = failed or [k for k in procs if (tmp / f"{k}.err").stat().st_size]
    tails = [
        f"--- {k} (exit {procs[k].poll()}):\n{(tmp / f'{k}.err').read_text()[-2000:]}"
        for k in names[:limit]
    ]
    return "\n".join(tails) or "(no child wrote to stderr)"


def wait_event(
    tmp: Path, procs: dict[str, subprocess.Popen[bytes]], event: str, timeout_s: float
) -> dict[str, Any]:
    """Poll the physics' stdout for ``event``; fail (with stderr) if a child dies first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in (tmp / "physics.out").read_text().splitlines():
            msg: dict[str, Any] = json.loads(line)
            if msg["event"] == event:
                return msg
        if any(p.poll() is not None for p in procs.values()):
            raise RuntimeError(f"a child exited before '{event}':\n{report(tmp, procs)}")
        time.sleep(0.02)
    raise RuntimeError(f"no '{event}' within {timeout_s:.0f} s:\n{report(tmp, procs)}")


def run_fleet(
    graph: str,
    n: int,
    steps: int,
    realtime: bool,
    mesh_max: int,
    pattern: str = "two",
    work: str = "none",
) -> dict[str, Any]:
    """Spawn physics + n vehicles (and a router above ``mesh_max``), run, measure, stop.

    ``pattern`` "two": a vehicle puts control[k] and estimate[k+1] (rallypoint's pattern);
    "one": only estimate[k+1], which the physics takes as control[k] (issue 14 part 3).
    ``work`` "none": the floor; "bound": real records, checks and maths (floor_bound.py)."""
    from rallypoint.fleet.launcher import CHILD_ENV

    nbrs = neighbours(graph, n)
    prefix = f"rallypoint/floor-{uuid.uuid4().hex[:8]}"
    common = dict(prefix=prefix, n=n, steps=steps, realtime=realtime, parent=os.getpid())
    common |= {"pattern": pattern, "work": work, "graph": graph}
    if work == "bound":
        if pattern != "two":
            raise ValueError("--work bound models rallypoint's two messages per step")
        from floor_bound import kernel_spec

        common["kernel"] = kernel_spec()
    seed = loopback_endpoint(free_tcp_port())
    routed = n > mesh_max
    env = {**os.environ, **CHILD_ENV}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    router: Any = None
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)

        def spawn(name: str, role: str, spec: dict[str, Any]) -> None:
            argv = [sys.executable, __file__, "--child", role, json.dumps({**common, **spec})]
            with open(tmp / f"{name}.out", "wb") as out, open(tmp / f"{name}.err", "wb") as err:
                procs[name] = subprocess.Popen(argv, stdout=out, stderr=err, env=env)

        try:
            t0 = time.monotonic()
            if routed:  # like the launcher: it routes, the children are clients
                router = open_session(ZenohSettings(mode="router", listen=(seed,)))
                phys = kid = {"mode": "client", "listen": [], "connect": [seed]}
            else:  # the physics seeds the mesh, gossip meshes the vehicles
                phys = {"mode": "peer", "listen": [seed], "connect": []}
                kid = {"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [seed]}
            spawn("physics", "physics", phys)
            wait_event(tmp, procs, "listening", 120)  # no connect retries for the vehicles
            for i in range(1, n + 1):
                spawn(f"vehicle-{i}", "vehicle", {**kid, "id": i, "neighbours": nbrs[i]})
            ready = wait_event(tmp, procs, "ready", 300)
            time.sleep(max(0.0, ready["epoch"] - time.monotonic()))
            cpu0 = {k: proc_cpu_s(p.pid) for k, p in procs.items()}
            own0, w0 = self_cpu_s(), time.monotonic()
            budget = 60 + (steps * PERIOD_S if realtime else steps * 0.05)
            done = wait_event(tmp, procs, "done", budget)
            cpu = {k: proc_cpu_s(p.pid) - cpu0[k] for k, p in procs.items()}
            own, wall = self_cpu_s() - own0, time.monotonic() - w0
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.terminate()
            for p in procs.values():
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(10)
            if router is not None:
                router.close()
        bad = {k: p.returncode for k, p in procs.items() if p.returncode != 0}
        if bad:
            print(
                f"warning: children exited non-zero {bad}:\n{report(tmp, procs)}", file=sys.stderr
            )
    veh = [cpu[f"vehicle-{i}"] for i in range(1, n + 1)]
    row: dict[str, Any] = {"graph": graph, "vehicles": n, "steps": steps, "wall_s": wall}
    row |= {"topology": "router" if routed else "mesh", "ready_after_s": ready["t"] - t0}
    if not realtime:
        sps = steps / done["run_s"]
        return row | {
            "run_s": done["run_s"],
            "physics_rejects": done.get("rejects", 0),
            "steps_per_s": sps,
            "x_real_time_at_10ms": sps * LOCKSTEP_TS,
            "cpu_ms_per_step_total": 1e3 * (cpu["physics"] + sum(veh)) / steps,
            "cpu_ms_per_step_physics": 1e3 * cpu["physics"] / steps,
            "cpu_ms_per_step_per_vehicle": 1e3 * sum(veh) / n / steps,
        }
    return row | {
        "duration_s": steps * PERIOD_S,
        "miss_rate": done["misses"] / done["counted"] if done["counted"] else None,
        "misses": done["misses"],
        "counted": done["counted"],
        "cpu_per_vehicle_pct_of_core": 100 * sum(veh) / n / wall,
        "cpu_per_vehicle_pct_max": 100 * max(veh) / wall,
        "cpu_physics_pct": 100 * cpu["physics"] / wall,
        "cpu_router_pct": 100 * own / wall if routed else None,
        "physics_wake_late_p99_ms": done["wake_late_p99_ms"],
        "physics_rejects": done.get("rejects", 0),
    }


def main() -> None:
    """CLI: run the benchmarks (or, with the hidden --child, one child role)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="500 lockstep steps, N=10 for 3 s")
    p.add_argument("--lockstep-steps", type=int, default=3000)
    p.add_argument("--sizes", default="10,25,50,100")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--mesh-max", type=int, help="largest meshed fleet (launcher's MESH_MAX)")
    p.add_argument(
        "--pattern",
        choices=("two", "one"),
        default="two",
        help="messages a vehicle puts per step: control + estimate (two), estimate only (one)",
    )
    p.add_argument(
        "--work",
        choices=("none", "bound"),
        default="none",
        help="none: the floor; bound: real records, wire checks and the maths (floor_bound.py)",
    )
    p.add_argument("--out", type=Path, help="JSON path (default bench/results/floor_bench*.json)")
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        role, spec = args.child
        (run_physics if role == "physics" else run_vehicle)(json.loads(spec))
        return
    if not args.quick and args.duration <= WARMUP_S:
        p.error(f"--duration must exceed the {WARMUP_S:g} s warm-up")
    try:
        bench(args)
    except RuntimeError as exc:  # a child failed: its stderr is in the message
        sys.exit(f"floor_bench: {exc}")


def bench(args: argparse.Namespace) -> None:
    """Run both benchmarks, print the table, write the JSON."""
    from rallypoint.fleet.zenoh_plan import MESH_MAX

    mesh_max = MESH_MAX if args.mesh_max is None else args.mesh_max
    steps = 500 if args.quick else args.lockstep_steps
    sizes = [10] if args.quick else [int(a) for a in args.sizes.split(",")]
    duration = 3.0 if args.quick else args.duration
    out: dict[str, Any] = {
        "machine": {"nproc": os.cpu_count(), "loadavg_start": os.getloadavg()},
        "command": " ".join(["bench/floor_bench.py", *sys.argv[1:]]),
        "mesh_max": mesh_max,
    }
    out["pattern"], out["work"] = args.pattern, args.work
    out["lockstep"] = lock = run_fleet("paper", 5, steps, False, mesh_max, args.pattern, args.work)
    print(
        f"lockstep paper N=5, {steps} steps: {lock['steps_per_s']:.0f} steps/s = "
        f"{lock['x_real_time_at_10ms']:.1f}x real time at 10 ms, "
        f"{lock['cpu_ms_per_step_total']:.3f} ms CPU/step (all processes)",
        flush=True,
    )
    out["realtime"] = []
    print(f"realtime ring at 50 Hz, {duration:g} s:")
    print("    N  topology  miss rate  CPU/vehicle  physics  router  ready s", flush=True)
    for n in sizes:
        row = run_fleet(
            "ring", n, round(duration / PERIOD_S), True, mesh_max, args.pattern, args.work
        )
        out["realtime"].append(row)
        router = "-" if row["cpu_router_pct"] is None else f"{row['cpu_router_pct']:.1f}%"
        print(
            f"{n:5d}  {row['topology']:8s}  {row['miss_rate']:9.4f}  "
            f"{row['cpu_per_vehicle_pct_of_core']:10.2f}%  {row['cpu_physics_pct']:6.1f}%  "
            f"{router:>6s}  {row['ready_after_s']:7.2f}",
            flush=True,
        )
    out["machine"]["loadavg_end"] = os.getloadavg()
    res = REPO / "bench" / "results"
    path = args.out or res / ("floor_bench_quick.json" if args.quick else "floor_bench.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
