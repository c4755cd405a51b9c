"""Several vehicles in one OS process (fleet/pack.py): one Zenoh session, one event loop.

`up --spawn all,-vehicle` starts the physics and the launcher's side; the test starts one
process holding all five vehicles (each its own node: keys, token, health) from the run's
brief files. Over real Zenoh, in lockstep, the run must equal the sampled reference at every
step, with every vehicle's final health in the summary, as five processes would give.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rallypoint.fleet.pack import read_pack
from rallypoint.runtime.briefs import BriefError
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import assert_no_children_left, config, pid_alive
from tests.live_up import LiveUp, children_gone, kill


def test_five_vehicles_in_one_process_end_the_run_where_five_processes_do(
    tmp_path: Path,
) -> None:
    duration = 3.0
    live = LiveUp(
        tmp_path,
        "paper-leaderless",
        *("--clock", "lockstep", "--duration", str(duration), "--no-dashboard"),
        "--spawn=-vehicle",
    )
    pack: subprocess.Popen[bytes] | None = None
    try:
        live.wait_line(r"started physics \(pid", 90)
        briefs = sorted(live.runs.glob("*/vehicle-*.json"))
        assert len(briefs) == 5
        argv = [sys.executable, "-m", "rallypoint.fleet.pack"]
        for b in briefs:
            argv += ["--brief", str(b)]
        with (tmp_path / "pack.log").open("wb") as log:
            pack = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        run = live.finish(timeout=180)
        code = pack.wait(timeout=30)
    finally:
        live.close()
        if pack is not None:
            if pack.poll() is None:
                kill(pack.pid, signal.SIGKILL)  # by its pid, never by name
            pack.wait(timeout=10)
    log_text = (tmp_path / "pack.log").read_text()
    s = run.summary
    assert s["died"] == [], (s.get("verdict_reason"), log_text)
    assert code == 0, log_text
    assert not any(name.startswith("vehicle") for name in s["pids"])  # none spawned by up
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": duration}))
    ref = reference_run(res).trajectory
    truth = run.truth()
    np.testing.assert_array_equal(truth["k"], np.arange(ref.x.shape[0]))
    np.testing.assert_allclose(truth["x"], ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], ref.v, rtol=0, atol=1e-9)
    vehicles = s["processes"]["vehicles"]
    assert sorted(vehicles) == ["1", "2", "3", "4", "5"]
    assert all(v["final"] and v["rejects"] == 0 for v in vehicles.values())
    assert s["rejects_total"] == 0
    assert_no_children_left(s)
    assert children_gone([pack.pid], 5.0) == [] and not pid_alive(pack.pid)


def test_a_pack_takes_only_the_vehicles_of_one_run(tmp_path: Path) -> None:
    from dataclasses import replace

    from rallypoint.fleet.assemble import build_briefs
    from rallypoint.runtime.briefs import RunInfo, write_brief

    res = resolve(load_scenario(config("paper-leaderless")))
    run = RunInfo("f", 5, 0.01, 10, "lockstep", 1.0, {}, has_leader=False, run_token="a")
    physics, vehicles, _ = build_briefs(res, run)
    paths = [str(write_brief(tmp_path / f"v{b.id}.json", b)) for b in vehicles]
    assert [b.id for b in read_pack(paths)] == [1, 2, 3, 4, 5]
    other = write_brief(
        tmp_path / "other.json", replace(vehicles[0], run=replace(run, run_token="b"))
    )
    with pytest.raises(BriefError, match="same run"):
        read_pack([paths[1], str(other)])
    with pytest.raises(BriefError, match="twice"):
        read_pack([paths[0], paths[0]])
    with pytest.raises(BriefError, match="VehicleBrief"):
        read_pack([str(write_brief(tmp_path / "p.json", physics))])
    proc = subprocess.run(
        [sys.executable, "-m", "rallypoint.fleet.pack", "--brief", str(tmp_path / "p.json")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
