"""The benchmarks' --quick modes run end to end and write sane JSON (no timing asserts)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]


def _numbers(node: Any) -> list[float]:
    if isinstance(node, bool):
        return []
    if isinstance(node, int | float):
        return [float(node)]
    if isinstance(node, dict):
        return [x for v in node.values() for x in _numbers(v)]
    if isinstance(node, list):
        return [x for v in node for x in _numbers(v)]
    return []


@pytest.mark.slow
def test_model_bench_quick(tmp_path: Path) -> None:
    out = tmp_path / "model_bench.json"
    subprocess.run(
        [sys.executable, str(REPO / "bench" / "model_bench.py"), "--quick", "--out", str(out)],
        check=True,
        cwd=REPO,
        timeout=600,
    )
    doc = json.loads(out.read_text())
    assert doc["quick"] is True
    for key in ("reference", "continuous", "design"):
        nums = _numbers(doc[key])
        assert nums, key
        assert all(math.isfinite(x) for x in nums), key
    assert doc["reference"]["wall_s"] > 0
    con = doc["continuous"]
    assert con["exact"]["wall_s"] > 0 and con["ivp"]["wall_s"] > 0
    assert con["max_abs_diff"] < 1e-6
    des = doc["design"]
    assert des["grid"]["wall_s"] > 0 and des["grid"]["predicted_agreement"]["wall_s"] > 0
    # The sparse extremes agree with dense eigvalsh (they fix the gains).
    assert des["max_rel_err_vs_dense"] < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize(("pattern", "work"), [("two", "none"), ("one", "none"), ("two", "bound")])
def test_floor_bench_quick_counts_every_step(tmp_path: Path, pattern: str, work: str) -> None:
    out = tmp_path / "floor.json"
    subprocess.run(
        # --mesh-max 8: the 10-vehicle ring goes through a router, the 5-vehicle paper
        # graph is meshed, so both of the launcher's topologies are exercised. "one": the
        # physics takes estimate[k+1] as control[k] (issue 14 part 3's pattern), so every
        # step must still be counted exactly once; "bound" decodes, checks and computes.
        [
            sys.executable,
            str(REPO / "bench" / "floor_bench.py"),
            "--quick",
            "--mesh-max",
            "8",
            "--pattern",
            pattern,
            "--work",
            work,
            "--out",
            str(out),
        ],
        check=True,
        cwd=REPO,
        timeout=300,
    )
    doc = json.loads(out.read_text())
    assert (doc["pattern"], doc["work"]) == (pattern, work)
    lock = doc["lockstep"]
    # bound: real records that every control passed the physics' checks (none rejected)
    assert lock["physics_rejects"] == 0
    assert lock["topology"] == "mesh" and lock["vehicles"] == 5 and lock["steps"] == 500
    assert lock["steps_per_s"] > 0 and lock["cpu_ms_per_step_total"] > 0
    (ring,) = doc["realtime"]
    assert ring["topology"] == "router" and ring["vehicles"] == 10
    # 3 s at 50 Hz, the first second not counted: 100 steps for each of 10 vehicles.
    assert ring["counted"] == 10 * 100
    assert 0 <= ring["misses"] <= ring["counted"] and ring["physics_rejects"] == 0
    assert ring["cpu_router_pct"] is not None and ring["cpu_router_pct"] > 0


@pytest.mark.slow
def test_supervision_bench_quick_measures_a_detection(tmp_path: Path) -> None:
    out = tmp_path / "supervision.json"
    subprocess.run(
        [
            sys.executable,
            str(REPO / "bench" / "supervision_bench.py"),
            "--quick",
            "--out",
            str(out),
        ],
        check=True,
        cwd=REPO,
        timeout=300,
    )
    doc = json.loads(out.read_text())
    assert doc["quick"] is True
    det = doc["detection"]["paper-leaderless"]
    assert det["n"] == 1 and det["latency_s"]["n"] == 1
    (run,) = det["runs"]
    if run.get("verdict") == "host overloaded":  # three tries, none of them started
        pytest.skip(str(run.get("verdict_reason")))
    # the launcher's detection comes after the kill (the bench's clock read just before
    # os.kill; the one just after can trail a detection of a few ms on a starved host)
    assert run["detection_latency_from_before_kill_s"] > 0
    assert math.isfinite(run["detection_latency_s"]) and run["detection_latency_s"] < 30
    assert run["exit_code"] == 1 and run["died"][0].startswith("vehicle-3 ")
    assert run["none_left_after_2s"] is True
    assert len(doc["load_start"]) == 3 and len(run["load_after"]) == 3


@pytest.mark.slow
def test_vehicle_cold_bench_quick_runs_every_side_to_the_last_step(tmp_path: Path) -> None:
    # Each child asserts its vehicle ran every step (rallypoint: none stale, no reject): a
    # side that stopped early, or a node whose path changed shape, fails the bench here.
    out = tmp_path / "cold.json"
    bench = str(REPO / "bench" / "vehicle_cold_bench.py")
    subprocess.run(
        [sys.executable, bench, "--quick", "--out", str(out)],
        check=True,
        cwd=REPO,
        timeout=600,
    )
    doc = json.loads(out.read_text())
    sides = {"rallypoint_lockstep", "rallypoint_realtime", "floor", "bound"}
    assert set(doc["runs"]) == sides and doc["steps"] == 1200
    for runs in doc["runs"].values():
        (run,) = runs
        assert 0 < run["cold_p25_us"] <= run["cold_p50_us"] and run["warm_us"] > 0
