"""The fleet as real processes over Zenoh on the realtime clock (wall-clock deadlines).

(Ring-20 as written, 120 s at 50 Hz, converges under virtual time:
test_fleet_virtual_realtime.py; 20 real processes at 50 Hz with the dashboard beside them:
test_dashboard_fleet.py.)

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
#: each missed deadline is a stale neighbour estimate, and under ``hold`` every one moves the
#: stop point a little, for good (docs/algorithm.md §6): one step in 60 missed moved
#: paper-leaderless's by 0.51 on a CI host. 5 vehicles at 100 Hz miss none on a quiet
#: 2-core host of this kind, so the bound is well clear of a host that keeps time.
STOP_POINT_MAX_MISS_RATE = 0.002
LIVE_COMMAND_MAX_MISS_RATE = 0.02


def test_realtime_paper_leaderless_stops_at_the_reference_point(tmp_path: Path) -> None:
    # The exact stop point under realtime code (deadline timers, hold-last) is tested under
    # virtual time (test_fleet_virtual_realtime.py); this is the wall clock's, in processes.
    run = up_on_a_host_that_keeps_up(
        tmp_path, "paper-leaderless", max_miss_rate=STOP_POINT_MAX_MISS_RATE
    )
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
