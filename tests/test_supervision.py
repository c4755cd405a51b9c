"""Supervision with real processes over Zenoh: kill, hang and lose processes of a running fleet.

Each test acts on a running `up` (tests/live_up.py reads its status lines for the pids and
the start) and asserts what the launcher did: who it named, what it decided, the exit codes,
and that no process was left behind. Timings here are causal, not wall-clock bounds (a hang
is noticed while the process is still stopped); the latencies are measured in
bench/supervision_bench.py.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config, scenario_with, skip_if_host_overloaded, the_fault
from tests.live_up import LiveUp, children_gone, kill

pytestmark = pytest.mark.slow


def test_a_killed_vehicle_fails_the_run_naming_it_and_leaves_nothing(tmp_path: Path) -> None:
    live = LiveUp(tmp_path, "paper-leaderless", "--duration", "60", "--no-dashboard")
    try:
        live.started()
        time.sleep(1.0)
        kill(live.pid("vehicle-3"))
        t_kill = time.monotonic()
        run = live.finish(timeout=60)
    finally:
        live.close()
    s = run.summary
    assert run.code == 1
    assert s["verdict"] == "failed" and "vehicle-3 killed by SIGKILL" in s["verdict_reason"]
    (event,) = s["faults"]
    assert event["process"] == "vehicle-3" and event["action"] == "stop the run"
    assert event["detected_monotonic"] >= t_kill - 0.05
    assert s["exit_codes"]["vehicle-3"] == -signal.SIGKILL
    assert {v for k, v in s["exit_codes"].items() if k != "vehicle-3"} == {0}
    assert s["steps_seen"] < s["steps_expected"]  # ended at once, not at the duration
    assert children_gone([int(p) for p in s["pids"].values()], 2.0) == []


def test_a_killed_vehicle_is_restarted_rejoins_and_the_fleet_converges(tmp_path: Path) -> None:
    # A 3 s lease: the kill is seen when its links close, at once; the longer lease keeps a
    # loaded host's stalls of the other processes from being read as more faults.
    scn = scenario_with(tmp_path, "paper-leaderless", "[zenoh]\nlease = 3.0")
    live = LiveUp(
        tmp_path,
        scn,
        *("--duration", "45", "--time-scale", "1.5", "--no-dashboard", "--supervise", "restart"),
    )
    try:
        live.started()
        time.sleep(2.0)
        first = live.pid("vehicle-3")
        kill(first)
        try:
            live.wait_line(r"vehicle-3 rejoined at", 30)
        except AssertionError:
            # A launcher starved past the lease ends the run as the host's fault: skip then.
            skip_if_host_overloaded(live.finish(timeout=90).summary)
            raise
        assert live.pid("vehicle-3") != first
        run = live.finish(timeout=90)
    finally:
        live.close()
    s = run.summary
    event = the_fault(s, "vehicle-3")
    assert event["what"] == "killed by SIGKILL" and event["action"].startswith("restart")
    assert event["rejoined_at_s"] > event["detected_at_s"]
    assert set(s["exit_codes"].values()) == {0}  # the respawned vehicle finished too
    assert s["died"] == []
    skip_if_host_overloaded(s)
    assert s["converged"] and run.code == 0, s["verdict_reason"]


def test_a_killed_physics_ends_the_run_at_once_with_the_cause(tmp_path: Path) -> None:
    live = LiveUp(tmp_path, "paper-leaderless", "--duration", "60", "--no-dashboard")
    try:
        live.started()
        time.sleep(1.0)
        kill(live.pid("physics"))
        run = live.finish(timeout=60)
    finally:
        live.close()
    s = run.summary
    assert run.code == 1 and s["verdict"] == "failed"
    assert s["died"] == ["physics killed by SIGKILL (detected by liveliness)"] or s["died"] == [
        "physics killed by SIGKILL (detected by exit code)"
    ]
    assert s["cause"] == s["died"][0]
    assert s["steps_seen"] < s["steps_expected"] / 2
    assert children_gone([int(p) for p in s["pids"].values()], 2.0) == []


def test_a_hung_vehicle_is_noticed_while_still_stopped(tmp_path: Path) -> None:
    live = LiveUp(tmp_path, "paper-leaderless", "--duration", "60", "--no-dashboard")
    try:
        live.started()
        time.sleep(1.0)
        victim = live.pid("vehicle-2")
        kill(victim, signal.SIGSTOP)
        t_stop = time.monotonic()
        live.wait_line(r"vehicle-2 hung", 20)
        t_seen = time.monotonic()
        kill(victim, signal.SIGCONT)
        run = live.finish(timeout=60)
    finally:
        live.close()
    s = run.summary
    (event,) = s["faults"]
    assert event["what"].startswith("hung") and event["detected_by"] == "liveliness"
    # noticed after the lease ran out, and before the process was let go again
    assert t_stop + 0.5 <= event["detected_monotonic"] <= t_seen
    assert run.code == 1 and "vehicle-2 hung" in s["verdict_reason"]
    assert children_gone([int(p) for p in s["pids"].values()], 2.0) == []


def test_killing_the_launcher_during_start_up_takes_every_child_with_it(tmp_path: Path) -> None:
    live = LiveUp(tmp_path, "paper-leaderless", "--duration", "60", "--no-dashboard")
    try:
        live.wait_line(r"started vehicle-5 \(pid", 60)
        pids = [live.pid(n) for n in ("physics", *(f"vehicle-{i}" for i in range(1, 6)))]
        kill(live.proc.pid)  # SIGKILL: no clean-up code of the launcher runs
        live.proc.wait(timeout=10)
        left = children_gone(pids, 5.0)
    finally:
        live.close()
    assert left == []


def test_a_hand_started_vehicle_is_supervised_by_liveliness(tmp_path: Path) -> None:
    port = free_tcp_port()
    fleet = f"hand-{port}"
    live = LiveUp(
        tmp_path,
        "paper-leaderless",
        *("--duration", "60", "--no-dashboard", "--spawn", "physics"),
        *("--fleet", fleet, "--listen", loopback_endpoint(port)),
    )
    hands: list[subprocess.Popen[bytes]] = []
    try:
        live.wait_line(r"started physics", 60)
        for i in range(1, 6):
            cmd = [sys.executable, "-m", "rallypoint.fleet.programs", "vehicle"]
            cmd += ["--config", config("paper-leaderless"), "--fleet", fleet, "--id", str(i)]
            cmd += ["--connect", loopback_endpoint(port), "--duration", "60"]
            with (tmp_path / f"hand-{i}.log").open("wb") as log:  # the child keeps its copy
                hands.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))
        live.started()
        time.sleep(1.0)
        hands[3].kill()  # vehicle 4, which the launcher never spawned
        run = live.finish(timeout=60)
    finally:
        live.close()
        for h in hands:
            if h.poll() is None:
                h.send_signal(signal.SIGINT)
            h.wait(timeout=15)
    s = run.summary
    (event,) = s["faults"]
    assert event["process"] == "vehicle-4" and event["detected_by"] == "liveliness"
    assert run.code == 1 and s["died"] == ["vehicle-4 liveliness lost (detected by liveliness)"]
    assert [h.returncode for i, h in enumerate(hands) if i != 3] == [0, 0, 0, 0]  # told to stop


def test_lockstep_survives_a_process_stopped_longer_than_the_realtime_lease(
    tmp_path: Path,
) -> None:
    live = LiveUp(
        tmp_path, "paper-leaderless", "--clock", "lockstep", "--duration", "20", "--no-dashboard"
    )
    try:
        live.started()
        time.sleep(0.5)
        victim = live.pid("vehicle-4")
        kill(victim, signal.SIGSTOP)
        time.sleep(3.0)
        kill(victim, signal.SIGCONT)
        run = live.finish(timeout=180)
    finally:
        live.close()
    s = run.summary
    assert s["faults"] == [] and s["died"] == [], s.get("verdict_reason")
    assert set(s["exit_codes"].values()) == {0}
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": 20.0}))
    ref = simulate_sampled(res.law, res.topology, res.initial, 20.0, record_every=1)
    truth = run.truth()
    np.testing.assert_allclose(truth["x"], ref.trajectory.x, rtol=0, atol=1e-9)


def test_a_connect_endpoint_nobody_listens_on_fails_fast_naming_it(tmp_path: Path) -> None:
    port = free_tcp_port()  # nothing listens there
    scenario = tmp_path / "dead.toml"
    scenario.write_text(
        Path(config("paper-leaderless")).read_text()
        + f'\n[zenoh]\nconnect = ["{loopback_endpoint(port)}"]\n'
    )
    out = subprocess.run(
        [
            *(sys.executable, "-m", "rallypoint.cli.main", "up", str(scenario)),
            *("--no-dashboard", "--clock", "lockstep", "--runs", str(tmp_path / "runs")),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1
    (line,) = [ln for ln in out.stderr.splitlines() if "error" in ln]
    assert loopback_endpoint(port) in line and "Unable to connect" in line
    assert ".rs:" not in line  # no Rust source locations for the user


def test_an_unwritable_runs_folder_is_one_line_and_exit_2(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = subprocess.run(
        [
            *(sys.executable, "-m", "rallypoint.cli.main", "up", config("paper-leaderless")),
            *("--runs", str(blocker / "runs")),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    # the pre-flight check (fleet/preflight.py) refuses it first, naming the folder
    assert f"FAIL  run directory: {blocker / 'runs'}: {blocker} is not a directory" in lines[-2]
    assert lines[-1].startswith("rallypoint up: error: pre-flight failed (run directory)")
    assert "Traceback" not in out.stderr and not (blocker / "runs").exists()
