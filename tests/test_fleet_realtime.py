"""The fleet as real processes over Zenoh on the realtime clock (wall-clock deadlines).

Reported numbers (stop-point error, deadline-miss rate) are printed for the record; the
assertions are on where the fleet stops, never on wall-clock timings.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.fleet_run import (
    assert_no_children_left,
    interrupt,
    skip_if_host_missed,
    skip_if_host_overloaded,
    up_on_a_host_that_keeps_up,
    wait_for_file,
)
from tests.live_up import start_up

pytestmark = pytest.mark.slow
#: above this miss rate a realtime run is the host's (skipped, naming it), never judged:
#: one step in 16 missed already moved paper-leaderless's stop point by 0.13 (stale
#: neighbour estimates, §6); ring-20 at 50 Hz missed 0.01–0.04 % of its steps on a quiet
#: host of this kind (docs/benchmarks.md)
LIVE_COMMAND_MAX_MISS_RATE = 0.02
RING_20_MAX_MISS_RATE = 0.02


def test_realtime_paper_leaderless_stops_at_the_reference_point(tmp_path: Path) -> None:
    # 5 vehicles at 100 Hz miss no step on a quiet 2-core host; one in 16 missed (a slow or
    # shared host) already moved the stop point by 0.13 (stale neighbour estimates, §6).
    run = up_on_a_host_that_keeps_up(tmp_path, "paper-leaderless", max_miss_rate=0.02)
    s = run.summary
    print(f"stop error {s['stop_error']:.3e}, deadline miss rate {s['deadline_miss_rate']:.4f}")
    assert s["clock"] == "realtime" and s["sample_period"] == 0.01
    assert s["died"] == []
    assert s["stop_error"] < 0.05
    assert max(abs(v) for v in s["final_v"]) < 1e-3
    assert s["converged"] and run.code == 0
    assert_no_children_left(s)


def test_realtime_leader_follower_obeys_a_live_command(tmp_path: Path) -> None:
    fleet = f"cmd-{time.time_ns() % 10**9}"
    live = start_up(
        tmp_path,
        "paper-leader-follower",
        "--fleet",
        fleet,
        # Settling takes ~25 simulated s after the command, which lands 10–25 simulated s
        # in (process start-up on a slow host, at twice the wall clock's speed).
        "--duration",
        "80",
        "--time-scale",
        "2",
    )
    proc, runs = live.proc, live.runs
    try:
        wait_for_file(runs, "*/run.json", 60)
        # Once the leader is up, move the rally point (the command waits for the leader).
        cmd = subprocess.run(
            [
                sys.executable,
                "-m",
                "rallypoint.cli.main",
                "command",
                "--fleet",
                fleet,
                "--rally-point",
                "25",
                "--runs",
                str(runs),
                "--timeout",
                "60",
            ],
            capture_output=True,
            text=True,
            timeout=90,
            cwd=tmp_path,
        )
        assert cmd.returncode == 0, cmd.stderr
        _out, err = live.communicate(timeout=180)
    finally:
        live.close()
    run_dir = next(p.parent for p in runs.glob("*/summary.json"))
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["died"] == [], err
    skip_if_host_overloaded(s)  # the run diverged to ~1e6 on a host at load 30: not ours
    skip_if_host_missed(s, LIVE_COMMAND_MAX_MISS_RATE)
    assert s["predicted_agreement"] == 25.0
    # At rest on the commanded point, by the scenario's own criteria: the command lands
    # 10–25 simulated s in and the fleet needs ~28 s after it (a 35 m jump), so the 80 s
    # run leaves it 55 s or more: converged, exit 0, and nothing else passes.
    np.testing.assert_allclose(s["final_x"], 25.0, atol=0.05)
    assert s["converged"] and proc.returncode == 0, (proc.returncode, s["verdict_reason"])
    assert_no_children_left(s)


def test_ring_20_converges_in_realtime(tmp_path: Path) -> None:
    # The scenario as written: 20 vehicles at 50 Hz on the wall clock (the dashboard has its
    # own ring-20 test; here only the fleet runs).
    # 20 vehicle processes at 50 Hz need ~1.1 of this VM's 2 cores when the host runs at
    # full speed (docs/benchmarks.md); one attempt only, as the run takes two minutes.
    run = up_on_a_host_that_keeps_up(
        tmp_path,
        "ring-20",
        "--no-dashboard",
        "--duration",
        "120",
        max_miss_rate=RING_20_MAX_MISS_RATE,
        attempts=1,
    )
    s = run.summary
    print(
        f"ring-20: stop error {s['stop_error']}, miss rate {s['deadline_miss_rate']}, "
        f"max |v| {s['final_max_speed']}, converged {s['converged']}"
    )
    assert s["vehicles"] == 20 and s["died"] == []
    # At rest at one common point by the scenario's own criteria: the reference settles at
    # ~73 s and is 27× inside the 1e-3 speed tolerance at 120 s, so a run the host kept time
    # for converges (exit 0); one it did not was skipped above, naming its miss rate.
    assert s["final_spread"] < 0.05
    assert s["converged"] and run.code == 0, (run.code, s["verdict_reason"])
    assert_no_children_left(s)


def test_ctrl_c_stops_everything_and_still_writes_a_summary(tmp_path: Path) -> None:
    live = start_up(tmp_path, "paper-leaderless")
    proc, runs = live.proc, live.runs
    try:
        wait_for_file(runs, "*/run.json", 60)
        wait_for_file(runs, "*/logs/vehicle-5.log", 60)
        time.sleep(4.0)
        interrupt(proc)
        _out, err = live.communicate(timeout=60)
    finally:
        live.close()
    assert proc.returncode == 1
    assert "Traceback" not in err
    run_dir = next(p.parent for p in runs.glob("*/run.json"))
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["interrupted"] is True and s["converged"] is False
    assert len(s["pids"]) == 7  # dashboard + physics + 5 vehicles
    assert_no_children_left(s)
