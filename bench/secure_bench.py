"""What a secure fleet costs: lockstep speed of paper-leaderless, mTLS against open.

    .venv/bin/python bench/secure_bench.py [--runs 3] [--duration 20] [--quick]

Three variants, interleaved run by run so a change in the machine's load hits all of them
alike: ``open`` (the default for 5 vehicles on loopback: peer-to-peer mesh, no
authentication), ``open-router`` (the launcher routes, no TLS: the same topology as the
secure fleet, so the difference to ``secure`` is TLS and the ACL alone) and ``secure``
(``--secure``: TLS router with the ACL, every process a client). Speed is simulated seconds
per wall second of the run phase (``sim_speed`` in summary.json). Writes
bench/results/secure_bench.json with the medians and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rallypoint.cli.main"]
VARIANTS: dict[str, list[str]] = {
    "open": ["--insecure"],
    "open-router": ["--insecure", "--topology", "router"],
    "secure": ["--secure"],
}


def one_run(flags: list[str], duration: float) -> float:
    """One lockstep run; its simulated seconds per wall second."""
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        argv = [
            *CLI,
            "up",
            str(REPO / "configs" / "paper-leaderless.toml"),
            "--clock",
            "lockstep",
            "--duration",
            str(duration),
            "--no-dashboard",
            "--quiet",
            "--json",
            "--runs",
            str(runs),
            *flags,
        ]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=600, cwd=tmp)
        summary: dict[str, Any] = json.loads(done.stdout)
        if summary["died"] or summary["steps_seen"] != summary["steps_expected"] + 1:
            raise SystemExit(f"secure_bench: run {flags} failed: {summary['died']}")
        return float(summary["sim_speed"])


def main() -> int:
    """Run the variants interleaved and write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--quick", action="store_true", help="1 run of 3 s each (smoke test)")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "secure_bench.json")
    args = p.parse_args()
    runs, duration = (1, 3.0) if args.quick else (args.runs, args.duration)
    speeds: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for i in range(runs):
        for name, flags in VARIANTS.items():
            speeds[name].append(one_run(flags, duration))
            print(f"run {i + 1}/{runs} {name:12s} {speeds[name][-1]:6.2f} sim s / wall s")
    median = {name: statistics.median(v) for name, v in speeds.items()}
    doc = {
        "scenario": "paper-leaderless",
        "clock": "lockstep",
        "duration": duration,
        "runs": runs,
        "quick": args.quick,
        "nproc": os.cpu_count(),
        "loadavg": os.getloadavg(),
        "sim_speed": speeds,
        "median": median,
        "ratio_secure_to_open": median["secure"] / median["open"],
        "ratio_secure_to_open_router": median["secure"] / median["open-router"],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(
        f"secure / open = {doc['ratio_secure_to_open']:.3f}, "
        f"secure / open-router = {doc['ratio_secure_to_open_router']:.3f} -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
