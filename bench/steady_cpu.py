"""Steady-state CPU per process of a running fleet, rallypoint against the floor, one command.

    .venv/bin/python bench/steady_cpu.py [--vehicles 20] [--warm 8] [--window 6] [--repeats 1]
        [--base-src DIR] [--out PATH]

bench/hotpath_fleet.py's "CPU per vehicle" divides a process's whole CPU (imports and
session set-up included, ~0.3 s) by the run phase, which for a 15 s run adds ~2 % of a
core to rallypoint's vehicles and nothing to the floor's (the floor reads /proc at its
run's start and end). This reads every thread's CPU (/proc/<pid>/task/*/stat) of every
process of a running ring of N at 50 Hz, twice, ``--window`` s apart, ``--warm`` s after the
start: the same window for rallypoint (``rallypoint up configs/ring-20.toml --vehicles N``)
and for the floor (bench/floor_bench.py's ring), interleaved when ``--repeats`` > 1; with
``--base-src`` also an older rallypoint tree (``PYTHONPATH``), with ``--bound`` the floor
with the wire checks and the maths (bench/floor_bound.py). Per role (vehicle, physics,
the launcher or the floor's parent, which routes above MESH_MAX) it reports % of a core per
process and per zenoh thread name (rx-0 runs the vehicles' callbacks and their steps).

Per role it also gives the median RSS and PSS per process (smaps_rollup) at the window's end.

Writes bench/results/steady_cpu.json with the load average before each run.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[tuple[int, str]]:
    out = subprocess.run(
        ["ps", "-e", "-o", "pid=,ppid=,args="], capture_output=True, text=True, check=True
    ).stdout
    children: dict[int, list[tuple[int, str]]] = collections.defaultdict(list)
    for line in out.strip().splitlines():
        parts = line.split(None, 2)
        children[int(parts[1])].append((int(parts[0]), parts[2] if len(parts) > 2 else ""))
    found, todo = [], [pid]
    while todo:
        for child in children[todo.pop()]:
            found.append(child)
            todo.append(child[0])
    return found


def _threads(pid: int) -> dict[str, tuple[str, int]]:
    """tid -> (thread name, utime + stime in ticks)."""
    res: dict[str, tuple[str, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return res
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        res[tid] = (name, int(fields[11]) + int(fields[12]))
    return res


def _memory_mb(pid: int) -> tuple[float, float] | None:
    """(RSS, PSS) of ``pid`` in MB, from /proc/<pid>/smaps_rollup; None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    kb = {
        line.split(":")[0]: int(line.split()[1])
        for line in text.splitlines()[1:]
        if line.split(":")[0] in ("Rss", "Pss")
    }
    return kb["Rss"] / 1024, kb["Pss"] / 1024


def _role(args: str) -> str:
    for role in ("physics", "vehicle", "dashboard", "leader"):
        if role in args:
            return role
    return "parent"


def measure(cmd: list[str], env: dict[str, str], warm: float, window: float) -> dict[str, Any]:
    """Run ``cmd``; per role, % of a core per process over the window, by thread name."""
    load = [round(x, 2) for x in os.getloadavg()]
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        time.sleep(warm)
        procs = [(proc.pid, "parent"), *_descendants(proc.pid)]
        before = {pid: _threads(pid) for pid, _ in procs}
        time.sleep(window)
        after = {pid: _threads(pid) for pid, _ in procs}
        memory = {pid: _memory_mb(pid) for pid, _ in procs}
        proc.wait(timeout=600)
    by_role: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    count: collections.Counter[str] = collections.Counter()
    mem: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    for pid, args in procs:
        role = "parent" if pid == proc.pid else _role(args)
        count[role] += 1
        if (m := memory[pid]) is not None:
            mem[role].append(m)
        for tid, (name, ticks) in after[pid].items():
            if tid in before[pid]:
                by_role[role][name] += ticks - before[pid][tid][1]
    out: dict[str, Any] = {"load_before": load, "exit": proc.returncode}
    for role, threads in by_role.items():
        scale = 100.0 / TICK / window / count[role]
        out[role] = {
            "processes": count[role],
            "pct_core_each": round(sum(threads.values()) * scale, 3),
            "by_thread": {k: round(v * scale, 3) for k, v in threads.most_common(6)},
        }
        if mem[role]:  # median per process, at the window's end
            out[role]["rss_mb"] = round(statistics.median(r for r, _ in mem[role]), 1)
            out[role]["pss_mb"] = round(statistics.median(p for _, p in mem[role]), 1)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--warm", type=float, default=8.0, help="s after the start")
    p.add_argument("--window", type=float, default=6.0, help="s between the two readings")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--base-src", type=Path, help="an older rallypoint src to compare with")
    p.add_argument(
        "--bound",
        action="store_true",
        help="also the floor with the wire checks and the maths (floor_bench.py --work bound)",
    )
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "steady_cpu.json")
    args = p.parse_args()
    n, duration = args.vehicles, args.warm + args.window + 4.0
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        ring = str(REPO / "configs" / "ring-20.toml")
        up = [py, "-m", "rallypoint.cli.main", "up", ring, "--vehicles", str(n)]
        up += ["--duration", f"{duration:g}", "--no-dashboard", "--quiet", "--runs", tmp]
        floor = [py, str(REPO / "bench" / "floor_bench.py"), "--sizes", str(n)]
        floor += ["--duration", f"{duration:g}", "--lockstep-steps", "10"]
        floor += ["--out", str(Path(tmp) / "floor.json")]
        sides: list[tuple[str, list[str], dict[str, str]]] = [
            ("rallypoint", up, dict(os.environ)),
            ("floor", floor, dict(os.environ)),
        ]
        if args.bound:
            bound = [*floor[:-1], str(Path(tmp) / "bound.json"), "--work", "bound"]
            sides.append(("bound", bound, dict(os.environ)))
        if args.base_src is not None:
            base_env = {**os.environ, "PYTHONPATH": str(args.base_src.resolve())}
            sides.append(("base", up, base_env))
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _, _ in sides}
        for _ in range(args.repeats):
            for name, cmd, env in sides:
                row = measure(cmd, env, args.warm, args.window)
                if "--out" in cmd:  # a floor side: its own JSON has the ring's miss rate
                    done = json.loads(Path(cmd[cmd.index("--out") + 1]).read_text())
                    row["miss_rate"] = done["realtime"][0]["miss_rate"]
                runs[name].append(row)
                each = row.get("vehicle", {}).get("pct_core_each")
                print(f"{name}: vehicle {each} % of a core each; load {row['load_before']}")
    vehicle = {
        k: statistics.median(r["vehicle"]["pct_core_each"] for r in v) for k, v in runs.items()
    }
    rss = {
        k: statistics.median(r["vehicle"].get("rss_mb", 0.0) for r in v) for k, v in runs.items()
    }
    doc = {
        "command": " ".join(["bench/steady_cpu.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "nproc": os.cpu_count(),
        "vehicles": n,
        "runs": runs,
        "vehicle_pct_core_median": vehicle,
        "vehicle_ratio_to_floor": vehicle["rallypoint"] / vehicle["floor"],
        "vehicle_ratios_to_floor": {k: v / vehicle["floor"] for k, v in vehicle.items()},
        "vehicle_rss_mb_median": rss,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    ratio = doc["vehicle_ratio_to_floor"]
    print(json.dumps({"vehicle_pct_core_median": vehicle, "ratio": ratio, "rss_mb": rss}))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
