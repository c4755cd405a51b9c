"""Sweep benchmark (network-impairment issue): the issue's 4 × 4 sweep of paper-leaderless.

    .venv/bin/python bench/sweep_bench.py [--jobs N] [--seeds 1] [--duration S] [--clock lockstep]
        [--staleness hold,predict,aligned --name sweep_bench_policies]

Runs ``rallypoint sweep configs/paper-leaderless.toml --loss 0,0.1,0.3,0.5
--delay 0,20ms,50ms,100ms`` (lockstep, the scenario's own 40 s duration unless --duration)
as a subprocess, times it from start to exit, and writes bench/results/sweep_bench.json
(wall time against the 2-minute target, per-run wall times, per-cell outcome, the machine's
core count and load average) plus the sweep's CSV, JSON and heatmaps into
bench/results/sweep_bench/. With ``--staleness`` the policy is a third axis (three heatmaps
per policy); ``--name`` renames the JSON and the folder. Wall-clock numbers depend on the
machine and on what else runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "paper-leaderless.toml"
LOSS = "0,0.1,0.3,0.5"
DELAY = "0,20ms,50ms,100ms"
TARGET_S = 120.0


def _up_has_impairment_flags() -> bool:
    from rallypoint.cli.up_cmd import up_supports

    return all(up_supports(f) for f in ("--loss", "--delay", "--jitter", "--seed"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--duration", type=float, help="simulated s per run (default: scenario's)")
    ap.add_argument("--clock", default="lockstep")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    ap.add_argument("--staleness", help="policies to sweep, e.g. hold,predict,aligned")
    ap.add_argument("--name", default="sweep_bench", help="results file and folder name")
    args = ap.parse_args()
    from rallypoint.sweep.outputs import heatmap_files

    policies = args.staleness.split(",") if args.staleness else [None]

    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="rallypoint-sweep-bench-") as tmp:
        out = Path(tmp) / "sweep"
        cmd = [
            sys.executable,
            "-m",
            "rallypoint.cli.main",
            "sweep",
            str(CONFIG),
            "--loss",
            LOSS,
            "--delay",
            DELAY,
            "--seeds",
            str(args.seeds),
            "--clock",
            args.clock,
            "--jobs",
            str(args.jobs),
            "--out",
            str(out),
        ]
        if args.duration is not None:
            cmd += ["--duration", f"{args.duration:g}"]
        if args.staleness:
            cmd += ["--staleness", args.staleness]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        # Every process of the tree was waited for by its parent, so this is all of them.
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            raise SystemExit(f"sweep_bench: the sweep exited {proc.returncode}")
        doc: dict[str, Any] = json.loads((out / "sweep.json").read_text())
        keep = args.out / args.name
        keep.mkdir(parents=True, exist_ok=True)
        pngs = [n for p in policies for n in heatmap_files(p)]
        for name in ("sweep.csv", "sweep.json", *pngs):
            shutil.copy2(out / name, keep / name)

    run_walls = [r["wall_s"] for r in doc["runs"]]
    result = {
        "benchmark": "4x4 sweep of paper-leaderless"
        + (f" x staleness {args.staleness}" if args.staleness else ""),
        # The 2-minute target is for the single-policy 4x4 grid.
        "command": " ".join(["rallypoint", *cmd[3:]]).replace(str(REPO) + "/", ""),
        "wall_time_s": round(wall, 2),
        "target_s": TARGET_S,
        "within_target": wall <= TARGET_S,
        "cpu_s": round(cpu, 1),
        "cpu_s_per_run": round(cpu / max(1, len(doc["runs"])), 2),
        # On an otherwise idle machine the sweep cannot beat cpu_s / nproc.
        "idle_machine_floor_s": round(cpu / (os.cpu_count() or 1), 1),
        "runs": len(doc["runs"]),
        "cells": len(doc["cells"]),
        "jobs": args.jobs,
        "seeds": args.seeds,
        "clock": args.clock,
        "duration_s": args.duration if args.duration is not None else 40.0,
        "real_impairment_flags": _up_has_impairment_flags(),
        "run_wall_s": {
            "mean": round(statistics.fmean(run_walls), 2),
            "min": round(min(run_walls), 2),
            "max": round(max(run_walls), 2),
        },
        "converged_runs": sum(1 for r in doc["runs"] if r["converged"]),
        "delay_margin_periods": doc["delay_margin_periods"],
        "delay_margin_s": doc["delay_margin_s"],
        "delay_margins": doc.get("delay_margins"),
        "cells_table": [
            {
                "staleness": c.get("staleness"),
                "loss": c["loss"],
                "delay_s": c["delay_s"],
                "converged": f"{c['converged']}/{c['runs']}",
                "settling_time_s": c["settling_time_mean"],
                "final_spread": c["final_spread_mean"],
                "stop_error_abs": c["stop_error_abs_mean"],
                "measured_loss": c["measured_loss_mean"],
                "measured_delay_s": c["mean_delay_s_mean"],
            }
            for c in doc["cells"]
        ],
        "machine": {
            "nproc": os.cpu_count(),
            "loadavg_start": load_start,
            "loadavg_end": os.getloadavg(),
        },
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{args.name}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"{len(policies)}x4x4 sweep: {wall:.1f} s wall ({len(run_walls)} runs, "
        f"{args.jobs} at once, "
        f"mean {result['run_wall_s']['mean']} s per run, {cpu:.0f} CPU-s in all; "
        f"target {TARGET_S:.0f} s: "
        f"{'OK' if result['within_target'] else 'MISSED'}); load {load_start[0]:.1f} -> "
        f"{result['machine']['loadavg_end'][0]:.1f}; wrote {path}"
    )


if __name__ == "__main__":
    main()
