"""Stop-distribution benchmark (issue 24): what the stop point's distribution costs, and the
issue's table recomputed.

    .venv/bin/python bench/stop_distribution_bench.py [--quick] [--samples N] [--out PATH]

1. cost of the default prediction — :func:`rallypoint.model.stop_distribution.stop_distribution`
   with its default 200 samples, the scenario's own duration, loss 0.3 on the estimate links
   (``up --loss 0.3``): paper-leaderless for every staleness policy (target ≤ 5 s each),
   grid-100 for its own policy, hold (target ≤ 30 s);
2. the issue's table: paper-leaderless at 80 s, loss 0.1 and 0.3 × hold / aligned / predict,
   mean stop error (stop − the undelayed discrete Lemma 1 point), std and 5–95 % interval
   over run seeds 0 … N − 1, beside the issue's 12-seed simulation; and the issue's four real
   lockstep Zenoh fleets (``up --loss 0.3 --seed 1..4``, 80 s) against the samples of the same
   seeds.

Single process, numpy only (no fleet is started). ``--quick`` shrinks everything (20
samples, 10 s) for a smoke run; its targets do not apply. Prints a table and writes JSON
(default bench/results/stop_distribution.json, stop_distribution_quick.json with --quick).
Times are wall and CPU seconds on a shared machine: compare CPU seconds; the JSON records
the machine and the load average.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from model_bench import loadavg, machine
from rallypoint.model.stop_distribution import (
    StopDistribution,
    impairment_of,
    stop_distribution,
    stop_samples,
)
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
TARGETS = {"paper-leaderless": 5.0, "grid-100": 30.0}
#: the issue's independent simulation (12 seeds, 80 s): (mean stop error, std)
ISSUE_SIMULATION = {
    ("aligned", 0.1): (0.007, 0.035),
    ("aligned", 0.3): (-0.037, 0.114),
    ("hold", 0.1): (-0.089, 0.022),
    ("hold", 0.3): (-0.358, 0.064),
}
#: the issue's real lockstep fleets over Zenoh, loss 0.3, 80 s: stop error per seed 1..4
ISSUE_FLEETS = {
    "aligned": [-0.080, 0.129, 0.023, 0.047],
    "hold": [-0.405, -0.271, -0.302, -0.334],
}


def _resolved(name: str, values: dict[str, object]) -> Resolved:
    path = REPO / "configs" / f"{name}.toml"
    return resolve(load_scenario(path, {"timing.clock": "lockstep", **values}))


def _timed_distribution(
    res: Resolved, duration: float, policy: str, samples: int
) -> tuple[StopDistribution, float, float]:
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    c0, t0 = time.process_time(), time.perf_counter()
    dist = stop_distribution(
        res.law, res.topology, res.initial, imp, duration, policy=policy, samples=samples
    )
    return dist, time.perf_counter() - t0, time.process_time() - c0


def bench_cost(quick: bool, samples: int) -> list[dict[str, Any]]:
    """The default prediction's cost per scenario and policy."""
    rows = []
    cases = [("paper-leaderless", ("hold", "aligned", "predict")), ("grid-100", ("hold",))]
    for name, policies in cases:
        values: dict[str, object] = {"network.loss": 0.3}
        if quick:
            values["timing.duration"] = 10.0
        res = _resolved(name, values)
        duration = res.scenario.timing.duration
        for policy in policies:
            dist, wall, cpu = _timed_distribution(res, duration, policy, samples)
            row = {
                "scenario": name,
                "vehicles": res.topology.n,
                "links": len(impairment_of(res.scenario.network, res.topology, 1.0).links),
                "duration_s": duration,
                "steps": round(duration / res.law.sample_period),
                "policy": policy,
                "wall_s": wall,
                "cpu_s": cpu,
                "target_s": None if quick else TARGETS[name],
                "distribution": dist.as_dict(),
            }
            rows.append(row)
            print(
                f"  {name:17s} {policy:8s} {samples:4d} samples × {row['steps']} steps: "
                f"wall {wall:6.2f} s, cpu {cpu:6.2f} s (target ≤ {TARGETS[name]:g} s)  "
                f"stop {dist.mean:.4f} ± {dist.std:.4f}",
                flush=True,
            )
    return rows


def bench_table(quick: bool, samples: int) -> dict[str, Any]:
    """The issue's table, recomputed; and its four Zenoh fleets, seed by seed."""
    duration = 10.0 if quick else 80.0
    cells = []
    print(f"  paper-leaderless, {duration:g} s, {samples} seeds: mean stop error / std / 5–95 %")
    for loss in (0.1, 0.3):
        res = _resolved("paper-leaderless", {"network.loss": loss, "timing.duration": duration})
        for policy in ("hold", "aligned", "predict"):
            dist, wall, cpu = _timed_distribution(res, duration, policy, samples)
            issue = ISSUE_SIMULATION.get((policy, loss))
            cells.append(
                {
                    "loss": loss,
                    "policy": policy,
                    "mean_error": dist.mean_error,
                    "std": dist.std,
                    "p05_error": dist.p05 - dist.predicted,
                    "p95_error": dist.p95 - dist.predicted,
                    "issue_mean_error": issue[0] if issue else None,
                    "issue_std": issue[1] if issue else None,
                    "wall_s": wall,
                    "cpu_s": cpu,
                    "distribution": dist.as_dict(),
                }
            )
            theirs = f"   issue: {issue[0]:+.3f} / {issue[1]:.3f}" if issue else ""
            print(
                f"    loss {loss:.1f} {policy:8s} {dist.mean_error:+.3f} / {dist.std:.3f} / "
                f"[{dist.p05 - dist.predicted:+.3f}, {dist.p95 - dist.predicted:+.3f}]{theirs}",
                flush=True,
            )
    res = _resolved("paper-leaderless", {"network.loss": 0.3, "timing.duration": duration})
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    exact = res.predicted_stop
    assert exact is not None
    fleets = {}
    for policy, reported in ISSUE_FLEETS.items():
        got = stop_samples(
            res.law, res.topology, res.initial, imp, duration, policy=policy, seeds=[1, 2, 3, 4]
        )
        errors = [float(x - exact) for x in got]
        fleets[policy] = {"seeds": [1, 2, 3, 4], "model": errors, "zenoh_fleets": reported}
        print(
            f"    seeds 1..4, loss 0.3, {policy:8s} model "
            + " ".join(f"{e:+.3f}" for e in errors)
            + "   Zenoh fleets "
            + " ".join(f"{e:+.3f}" for e in reported),
            flush=True,
        )
    return {"duration_s": duration, "samples": samples, "cells": cells, "fleets_loss_0.3": fleets}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--samples", type=int, default=None, help="seeds per distribution")
    ap.add_argument("--out", type=Path, default=None, help="JSON output path")
    args = ap.parse_args(argv)
    samples = args.samples or (20 if args.quick else 200)
    out = args.out or RESULTS / (
        "stop_distribution_quick.json" if args.quick else "stop_distribution.json"
    )
    print("cost of the default prediction (loss 0.3 on the estimate links):")
    load_before = loadavg()
    cost = bench_cost(args.quick, samples)
    print("the issue's table:")
    table = bench_table(args.quick, samples)
    doc = {
        "quick": args.quick,
        "method": cost[0]["distribution"]["method"],
        "machine": machine(),
        "loadavg_before": load_before,
        "loadavg_after": loadavg(),
        "cost": cost,
        "table": table,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
