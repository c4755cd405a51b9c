"""Delay-margin benchmark (issue 13): ``design``'s margin per policy against bisection on the
delayed reference.

    python bench/aligned_margin_bench.py [--policies aligned,hold] [--horizon 200]

For each policy, ``delay_margin_periods`` (the spectral radius of the delay system, what
``rallypoint design`` reports) is set against a measured boundary: bisection over the delay
in whole periods on :func:`rallypoint.model.delayed.simulate_delayed` (the delayed reference,
which a lockstep fleet equals to 1e-9, tests/test_fleet_impairment.py), a delay counting as
stable when the spread decays from the middle to the last third of a ``--horizon`` s run (or
has reached round-off). Model level only: no processes. Writes
``bench/results/aligned_margin_bench.json``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np

from rallypoint.cli.common import load_resolved
from rallypoint.model.delayed import simulate_delayed, spread_growth
from rallypoint.model.margins import delay_margin_periods

REPO = Path(__file__).resolve().parents[1]
T_S = 0.01
ROUND_OFF = 1e-8  # a spread this small has settled: its growth is noise, not a mode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="aligned,hold")
    ap.add_argument("--horizon", type=float, default=200.0, help="simulated s per probe")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()

    res = load_resolved(str(REPO / "configs" / "paper-leaderless.toml"), {})
    topo, des, ini, law = res.topology, res.design, res.initial, res.law
    assert law.sample_period == T_S
    out: dict[str, object] = {"scenario": "paper-leaderless", "horizon_s": args.horizon}
    for policy in args.policies.split(","):
        c0 = time.process_time()
        predicted = delay_margin_periods(des, topo, T_S, policy=policy)
        design_cpu = time.process_time() - c0
        assert predicted is not None and predicted > 1
        probes: dict[int, dict[str, float | bool]] = {}

        def stable(
            d: int, policy: str = policy, probes: dict[int, dict[str, float | bool]] = probes
        ) -> bool:
            _, x, _ = simulate_delayed(
                law, topo, ini, args.horizon, d, record_every=10, policy=policy
            )
            spread = x.max(axis=1) - x.min(axis=1)
            tail = float(spread[2 * len(spread) // 3 :].max())
            growth = spread_growth(x)
            ok = bool(growth < 0 or tail < ROUND_OFF)
            probes[d] = {"growth": growth, "last_third_peak_spread": tail, "stable": ok}
            print(f"{policy} d={d}: growth {growth:+.4f}, tail peak {tail:.3e} -> {ok}", flush=True)
            return ok

        c1 = time.process_time()
        lo, hi = predicted // 2, (3 * predicted) // 2
        assert stable(lo) and not stable(hi)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if stable(mid) else (lo, mid)
        out[policy] = {
            "design_margin_periods": predicted,
            "measured_last_stable": lo,
            "measured_first_unstable": hi,
            "difference_periods": lo - predicted,
            "within_one_period": abs(lo - predicted) <= 1,
            "design_cpu_s": round(design_cpu, 2),
            "bisection_cpu_s": round(time.process_time() - c1, 1),
            "probes": {str(k): probes[k] for k in sorted(probes)},
        }
        print(f"{policy}: design {predicted} periods, measured boundary {lo}|{hi}", flush=True)
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out["cpu_s"] = round(ru.ru_utime + ru.ru_stime, 1)
    out["numpy"] = np.__version__
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "aligned_margin_bench.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
