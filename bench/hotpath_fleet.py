"""Issue 14's fleet-level figures, side by side in one run, with their ratios in one JSON.

    .venv/bin/python bench/hotpath_fleet.py [--sizes 25,50,75,100] [--duration 15]
        [--lockstep-steps 3000] [--repeats 2] [--no-sweep] [--parts lockstep,...] [--out PATH]

In sequence, on the same machine state (each figure against its baseline measured in the
same command, the load average recorded before and after every part):

(a) lockstep paper-leaderless: rallypoint (``rallypoint up --clock lockstep``) against the
    floor (bench/floor_bench.py: the same processes and messages, zero maths) and the
    bound (the floor with the wire checks and the maths, ``--work bound``), ``--repeats``
    times interleaved; the ratios of the medians of "x real time" (target ≥ 0.8);
(b) realtime ring at 50 Hz: for every N of ``--sizes``, rallypoint's deadline-miss rate and
    the floor's, interleaved per N; the largest N with ≤ 1 % misses for each, and their ratio
    (target ≥ 0.8);
(c) loop latency (physics sensor → control back at the physics, realtime) of the pair and of
    paper-5: p50 over the paced raw ping-pong RTT (bench/fleet_bench.py's ``raw_pingpong``
    at the fleet's 10 ms period, the faster of its two variants, measured just before), p99;
(d) the 4 × 4 sweep (bench/sweep_bench.py) wall time, unless ``--no-sweep``.

Writes bench/results/hotpath_fleet.json. Wall-clock figures on a shared 2-core host move
with what else runs: read the ratios, and the load averages beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import fleet_bench  # noqa: E402
import floor_bench  # noqa: E402

MISS_OK = 0.01


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def lockstep(
    steps: int, repeats: int, mesh_max: int, base_src: str | None = None
) -> dict[str, Any]:
    """(a) rallypoint's and the floor's lockstep speed, interleaved (and another tree's
    rallypoint, ``base_src``, in the same triples)."""
    base: list[float] = []
    rp: list[float] = []
    floor: list[float] = []
    bound: list[float] = []
    cpu: dict[str, list[dict[str, float]]] = {"floor": [], "bound": []}
    for _ in range(repeats):
        for side, work, speeds in (("floor", "none", floor), ("bound", "bound", bound)):
            row = floor_bench.run_fleet("paper", 5, steps, False, mesh_max, work=work)
            speeds.append(row["x_real_time_at_10ms"])
            cpu[side].append({k: v for k, v in row.items() if k.startswith("cpu_ms_per_step")})
        s = fleet_bench.up(
            "paper-leaderless.toml",
            "--clock",
            "lockstep",
            "--duration",
            str(steps * floor_bench.LOCKSTEP_TS),
        )
        rp.append(s["sim_speed"])
        if base_src:
            b = fleet_bench.up(
                "paper-leaderless.toml",
                "--clock",
                "lockstep",
                "--duration",
                str(steps * floor_bench.LOCKSTEP_TS),
                src=base_src,
            )
            base.append(b["sim_speed"])
            print(f"lockstep: base tree {base[-1]:.2f}x real time", flush=True)
        print(
            f"lockstep: floor {floor[-1]:.2f}x, bound {bound[-1]:.2f}x, rallypoint {rp[-1]:.2f}x "
            "real time",
            flush=True,
        )
    return {
        "steps": steps,
        "floor_x_real_time": floor,
        "bound_x_real_time": bound,
        "rallypoint_x_real_time": rp,
        "ratio_of_medians": statistics.median(rp) / statistics.median(floor),
        "bound_ratio_of_medians": statistics.median(bound) / statistics.median(floor),
        # Each triple's run against that triple's floor run (started a minute or less before
        # it): robust to the host's drift between triples, which moves the sides' medians apart.
        "median_of_run_ratios": statistics.median(r / f for r, f in zip(rp, floor, strict=True)),
        "bound_median_of_run_ratios": statistics.median(
            b / f for b, f in zip(bound, floor, strict=True)
        ),
        "cpu_ms_per_step": cpu,
        "base_src": base_src,
        "base_x_real_time": base,
        "rallypoint_over_base_of_medians": (
            statistics.median(rp) / statistics.median(base) if base else None
        ),
        "target": 0.8,
        "note": "bound: the floor with real records, the wire checks and the maths "
        "(bench/floor_bound.py), the least a Python fleet with these checks does",
    }


def _largest_ok(rows: list[dict[str, Any]], key: str) -> int:
    """The largest N with a miss rate ≤ 1 %, every smaller N measured also ≤ 1 %."""
    best = 0
    for row in sorted(rows, key=lambda r: r["vehicles"]):
        rate = row[key]
        if rate is None or rate > MISS_OK:
            break
        best = row["vehicles"]
    return best


def realtime(sizes: list[int], duration: float, mesh_max: int) -> dict[str, Any]:
    """(b) ring fleets at 50 Hz: rallypoint and the floor, interleaved per N."""
    rp_rows: list[dict[str, Any]] = []
    floor_rows: list[dict[str, Any]] = []
    for n in sizes:
        load = _load()
        f = floor_bench.run_fleet("ring", n, round(duration / floor_bench.PERIOD_S), True, mesh_max)
        f["load_before"] = load
        floor_rows.append(f)
        load = _load()
        r = fleet_bench.scale_row(n, duration)
        r["load_before"] = load
        rp_rows.append(r)
        print(
            f"ring N={n}: floor miss {f['miss_rate']:.4f} ({f['cpu_per_vehicle_pct_of_core']:.1f} "
            f"% CPU/vehicle), rallypoint miss {r['deadline_miss_rate']:.4f} "
            f"({r['cpu_per_vehicle_pct_of_core'] or 0:.1f} %), load {load}",
            flush=True,
        )
    n_rp = _largest_ok(rp_rows, "deadline_miss_rate")
    n_floor = _largest_ok(floor_rows, "miss_rate")
    return {
        "duration_s": duration,
        "sizes": sizes,
        "floor": floor_rows,
        "rallypoint": rp_rows,
        "largest_n_ok_floor": n_floor,
        "largest_n_ok_rallypoint": n_rp,
        "ratio": n_rp / n_floor if n_floor else None,
        "target": 0.8,
        "note": "largest N measured with <= 1 % misses (every smaller N measured too); "
        "the sizes bound what can be said (a floor OK at the largest size tried is a lower bound)",
    }


def latency(duration: float) -> dict[str, Any]:
    """(c) loop latency of the pair and of paper-5 against the paced raw RTT."""
    plain = fleet_bench.raw_pingpong(1500, 0.01)
    kept = fleet_bench.raw_pingpong(1500, 0.01, keep=True)
    paced = min(plain["p50_us"], kept["p50_us"])
    out: dict[str, Any] = {
        "raw_pingpong_paced_10ms": plain,
        "raw_pingpong_kept_state_paced_10ms": kept,
        "paced_rtt_p50_us": paced,
    }
    for name, cfg in (
        ("pair", str(REPO / "bench" / "configs" / "pair-leaderless.toml")),
        ("paper_5", "paper-leaderless.toml"),
    ):
        s = fleet_bench.up(cfg, "--duration", str(duration))
        ph = s["processes"].get("physics") or {}
        p50 = ph.get("loop_latency_p50_us")
        works = [1e3 * (v.get("work_p50_ms") or 0.0) for v in s["processes"]["vehicles"].values()]
        out[name] = {
            "p50_us": p50,
            "p99_us": ph.get("loop_latency_p99_us"),
            "n": ph.get("loop_latency_count"),
            "p50_over_paced_rtt": (p50 or 0.0) / paced,
            "target": 1.3,
            "deadline_miss_rate": s.get("deadline_miss_rate"),
            "verdict": s.get("verdict"),
            "exit": s.get("_exit"),
            "vehicle_work_p50_us": statistics.median(works) if works else None,
        }
        print(f"loop latency {name}: {json.dumps(out[name])}", flush=True)
    return out


def sweep() -> dict[str, Any]:
    """(d) the 4 × 4 sweep benchmark, as a subprocess; its JSON's headline."""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(REPO / "bench" / "sweep_bench.py")],
        capture_output=True,
        text=True,
        timeout=3600,
        check=False,
    )
    if proc.returncode != 0:
        return {"error": proc.stderr[-2000:], "wall_s": time.monotonic() - t0}
    doc: dict[str, Any] = json.loads((REPO / "bench" / "results" / "sweep_bench.json").read_text())
    keys = ("wall_time_s", "target_s", "within_target", "cpu_s", "cpu_s_per_run")
    return {k: doc.get(k) for k in (*keys, "idle_machine_floor_s", "converged_runs")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="25,50,75,100")
    p.add_argument("--duration", type=float, default=15.0, help="realtime runs, s")
    p.add_argument("--lockstep-steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=2, help="lockstep pairs")
    p.add_argument("--base-src", help="lockstep: also this tree's src/ (e.g. an older main)")
    p.add_argument("--no-sweep", action="store_true")
    p.add_argument(
        "--parts",
        default="lockstep,latency,realtime,sweep",
        help="comma list of the parts to run: lockstep (a), realtime (b), latency (c), sweep (d)",
    )
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "hotpath_fleet.json")
    args = p.parse_args()
    from rallypoint.fleet.zenoh_plan import MESH_MAX

    doc: dict[str, Any] = {
        "command": " ".join(["bench/hotpath_fleet.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "nproc": os.cpu_count(),
        "load": {"start": _load()},
    }
    parts = set(args.parts.split(","))
    unknown = parts - {"lockstep", "latency", "realtime", "sweep"}
    if unknown:
        p.error(f"--parts: unknown {sorted(unknown)}")
    ratios: dict[str, Any] = {}
    if "lockstep" in parts:
        doc["lockstep"] = lockstep(args.lockstep_steps, args.repeats, MESH_MAX, args.base_src)
        doc["load"]["after_lockstep"] = _load()
        ratios["lockstep_rallypoint_over_floor"] = doc["lockstep"]["ratio_of_medians"]
        ratios["lockstep_bound_over_floor"] = doc["lockstep"]["bound_ratio_of_medians"]
    if "latency" in parts:
        doc["loop_latency"] = lat = latency(2 * args.duration)
        doc["load"]["after_latency"] = _load()
        ratios["loop_latency_pair_p50_over_paced_rtt"] = lat["pair"]["p50_over_paced_rtt"]
        ratios["loop_latency_paper5_p50_over_paced_rtt"] = lat["paper_5"]["p50_over_paced_rtt"]
    if "realtime" in parts:
        sizes = [int(a) for a in args.sizes.split(",")]
        doc["realtime_ring_50hz"] = rt = realtime(sizes, args.duration, MESH_MAX)
        doc["load"]["after_realtime"] = _load()
        ratios["realtime_largest_n_rallypoint_over_floor"] = rt["ratio"]
    if "sweep" in parts and not args.no_sweep:
        doc["sweep_4x4"] = sweep()
        doc["load"]["after_sweep"] = _load()
    doc["ratios"] = ratios
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc["ratios"], indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
