"""Stop-point benchmark (issue 13): where a lockstep fleet stops under a fixed delay, per policy.

    python bench/stop_point_bench.py --config configs/paper-leaderless.toml \
        --delays 10ms,20ms,50ms,100ms --policies hold,aligned --duration 150 --jobs 2 \
        --name stop_point_paper

Every (policy, delay) is one real lockstep fleet, ``rallypoint up CONFIG --clock lockstep
--delay D --staleness P --duration S --no-dashboard`` (no loss, no jitter), up to ``--jobs``
at once. Each reached stop point is set against two predictions: the undelayed sampled one
(``predicted_agreement`` of the run, which ``aligned`` should reach exactly) and the
delay-aware one of ``rallypoint design`` for that delay and policy
(``predicted_agreement_delayed``, which ``hold`` should reach exactly). Writes
``bench/results/<name>.json`` with per-run wall and CPU seconds (the machine is shared:
CPU seconds are the number to compare).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _predictions(config: str, delay_s: float, policies: list[str], margins: bool) -> dict[str, Any]:
    """The undelayed and delay-aware stop points (and, optionally, the delay margins)."""
    from rallypoint.cli.common import load_resolved
    from rallypoint.report.design_report import delayed_stop_points, design_report, fixed_delay

    res = load_resolved(config, {"network.delay": delay_s, "timing.clock": "lockstep"})
    ts = res.law.sample_period
    d, _ = fixed_delay(res.scenario.network, ts)
    out: dict[str, Any] = {"delay_periods": d, "predicted_undelayed": res.predicted_stop}
    if margins:
        rep = design_report(res)
        out["delay_margins"] = rep["delay_margins"]
        out["predicted_delayed"] = rep["predicted_agreement_delayed"]
    else:
        out["predicted_delayed"] = delayed_stop_points(res, d, tuple(policies))
    return out


def _cmd(args: argparse.Namespace, policy: str, delay: str, runs: Path) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "rallypoint.cli.main",
        "up",
        args.config,
        "--clock",
        "lockstep",
        "--delay",
        delay,
        "--staleness",
        policy,
        "--runs",
        str(runs),
        "--fleet",
        f"spb-{os.getpid()}-{policy}-{delay}",
        "--quiet",
        "--no-dashboard",
    ]
    if args.duration is not None:
        cmd += ["--duration", f"{args.duration:g}"]
    return cmd + args.up_arg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "configs" / "paper-leaderless.toml"))
    ap.add_argument("--delays", default="10ms,20ms,50ms,100ms")
    ap.add_argument("--policies", default="hold,aligned")
    ap.add_argument("--duration", type=float)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=3600.0, help="wall s per run")
    ap.add_argument("--margins", action="store_true", help="also report design's delay margins")
    ap.add_argument("--name", default="stop_point_bench")
    ap.add_argument("--up-arg", action="append", default=[], help="passed on to up")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()

    from rallypoint.sweep.grid import parse_delay

    delays = [d.strip() for d in args.delays.split(",")]
    policies = [p.strip() for p in args.policies.split(",")]
    env = {**os.environ, **CHILD_ENV}
    todo = [(p, d) for d in delays for p in policies]
    results: list[dict[str, Any]] = []
    load_start = os.getloadavg()
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rallypoint-stop-bench-") as tmp:
        running: dict[int, tuple[str, str, subprocess.Popen[bytes], float, Path]] = {}
        stopped: set[int] = set()  # runs past --timeout, sent SIGINT
        while todo or running:
            while todo and len(running) < args.jobs:
                policy, delay = todo.pop(0)
                runs = Path(tmp) / f"{policy}-{delay}"
                log = (Path(tmp) / f"{policy}-{delay}.log").open("wb")
                proc = subprocess.Popen(
                    _cmd(args, policy, delay, runs),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
                running[proc.pid] = (policy, delay, proc, time.perf_counter(), runs)
            # wait4 gives each run's own CPU time (the run and every process it reaped).
            pid, status, ru = os.wait4(-1, os.WNOHANG)
            if pid == 0:
                for rpid, (_, _, _, t_start, _) in running.items():
                    if time.perf_counter() - t_start > args.timeout and rpid not in stopped:
                        # os.kill, not Popen.send_signal: that polls, and could reap the
                        # child before wait4 reads its CPU time. `up` stops its own fleet.
                        os.kill(rpid, signal.SIGINT)
                        stopped.add(rpid)
                time.sleep(0.5)
                continue
            if pid not in running:
                continue
            policy, delay, proc, t0, runs = running.pop(pid)
            proc.returncode = os.waitstatus_to_exitcode(status)
            wall = time.perf_counter() - t0
            summaries = sorted(runs.glob("*/summary.json"))
            s = json.loads(summaries[-1].read_text()) if summaries else {}
            rec = {
                "policy": policy,
                "delay": delay,
                "exit_code": proc.returncode,
                "timed_out": pid in stopped,
                "wall_s": round(wall, 1),
                "cpu_s": round(ru.ru_utime + ru.ru_stime, 1),
                "reached": s.get("reached_agreement"),
                "predicted_undelayed": s.get("predicted_agreement"),
                "stop_error_vs_undelayed": s.get("stop_error"),
                "settling_time": s.get("settling_time"),
                "converged": s.get("converged"),
                "final_spread": s.get("final_spread"),
            }
            results.append(rec)
            print(json.dumps(rec), flush=True)
    wall_all = time.perf_counter() - t_all

    preds = {d: _predictions(args.config, parse_delay(d), policies, args.margins) for d in delays}
    for rec in results:
        p = preds[rec["delay"]]
        rec["delay_periods"] = p["delay_periods"]
        delayed = (p["predicted_delayed"] or {}).get(rec["policy"])
        rec["predicted_delayed"] = delayed
        if rec["reached"] is not None and delayed is not None:
            rec["error_vs_delayed"] = rec["reached"] - delayed
    doc = {
        "benchmark": "stop point under a fixed delay, per staleness policy (lockstep)",
        "config": os.path.relpath(args.config, REPO),
        "duration_s": args.duration,
        "commands": [
            " ".join(["rallypoint", *_cmd(args, p, d, Path("RUNS"))[3:]])
            for d in delays
            for p in policies
        ],
        "jobs": args.jobs,
        "wall_time_s": round(wall_all, 1),
        "predictions": preds,
        "runs": sorted(results, key=lambda r: (delays.index(r["delay"]), r["policy"])),
        "machine": {"nproc": os.cpu_count(), "loadavg_start": load_start, "end": os.getloadavg()},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{args.name}.json"
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path} ({wall_all:.0f} s wall)")


if __name__ == "__main__":
    main()
