"""The declared I/O is the documented contract (issue 20, item 7).

`tests/third_party_vehicle.py` is a vehicle written from docs/wire.md ("A vehicle of your
own") and docs/runtime.md ("A vehicle's brief") alone: Zenoh, msgpack and struct, no
rallypoint import. `up --spawn all,-vehicle-3` starts everything else, the test starts that
script as vehicle 3 from the run's brief file, and the run must equal the sampled reference
at every step, as a run of rallypoint's own vehicles does.
"""

from __future__ import annotations

import ast
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rallypoint.cli.common import spawn_set
from rallypoint.fleet.launch_options import Spawn, SpawnError
from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import assert_no_children_left, config, pid_alive
from tests.live_up import LiveUp, children_gone, kill

VEHICLE = Path(__file__).with_name("third_party_vehicle.py")
#: what the third-party vehicle may import: the standard library's few, Zenoh and msgpack
ALLOWED = {"__future__", "collections", "itertools", "json", "pathlib", "struct", "sys"}
ALLOWED |= {"threading", "time", "typing", "msgpack", "zenoh"}
PROCESSES = ("physics", "leader", "dashboard", *(f"vehicle-{i}" for i in range(1, 6)))


def test_the_third_party_vehicle_is_short_and_imports_nothing_of_rallypoint() -> None:
    text = VEHICLE.read_text()
    imported: set[str] = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert imported <= ALLOWED, imported - ALLOWED
    assert len(text.splitlines()) < 200


@pytest.mark.parametrize(
    ("text", "started"),
    [
        ("all", PROCESSES),
        ("all,-vehicle-3", tuple(p for p in PROCESSES if p != "vehicle-3")),
        ("-vehicle-3", tuple(p for p in PROCESSES if p != "vehicle-3")),
        ("physics,vehicle-1,vehicle-2", ("physics", "vehicle-1", "vehicle-2")),
        ("physics,leader,vehicle", ("physics", "leader", *PROCESSES[3:])),
        ("all,-vehicle,vehicle-2", ("physics", "leader", "dashboard", "vehicle-2")),
        ("none", ()),
        ("none,vehicle-4", ("vehicle-4",)),
    ],
)
def test_spawn_names_roles_and_single_vehicles(text: str, started: tuple[str, ...]) -> None:
    spawn = Spawn.parse(text)
    assert tuple(p for p in PROCESSES if p in spawn) == started
    assert bool(spawn) == bool(started)
    assert spawn.count("vehicle", 5) == sum(p.startswith("vehicle") for p in started)


@pytest.mark.parametrize("text", ["vehcle", "vehicle-0", "vehicle-03", "vehicle3", ",", "-none"])
def test_a_bad_spawn_list_is_one_line_naming_the_option_and_exit_2(
    text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SpawnError):
        Spawn.parse(text)
    with pytest.raises(SystemExit) as stop:
        spawn_set(text)
    assert stop.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("rallypoint up: error: --spawn: expected ")


def test_a_spawn_list_naming_a_vehicle_the_fleet_lacks_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert spawn_set("all,-vehicle-5", 5).count("vehicle", 5) == 4
    with pytest.raises(SystemExit) as stop:
        spawn_set("all,-vehicle-6", 5)
    assert stop.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (
        "rallypoint up: error: --spawn: expected vehicle-1 to vehicle-5 (the fleet has 5 "
        "vehicles), got vehicle-6"
    )


@pytest.mark.slow
def test_a_vehicle_written_from_the_docs_ends_the_run_where_rallypoints_own_does(
    tmp_path: Path,
) -> None:
    duration = 3.0
    live = LiveUp(
        tmp_path,
        "paper-leaderless",
        *("--clock", "lockstep", "--duration", str(duration), "--no-dashboard"),
        *("--spawn", "all,-vehicle-3"),
    )
    vehicle: subprocess.Popen[bytes] | None = None
    try:
        live.wait_line(r"started vehicle-5 \(pid", 90)  # every brief is written by then
        (brief,) = live.runs.glob("*/vehicle-3.json")
        with (tmp_path / "vehicle-3.log").open("wb") as log:  # the child keeps its copy
            # -I: no script directory, no PYTHONPATH: the script stands alone
            argv = [sys.executable, "-I", str(VEHICLE), str(brief)]
            vehicle = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        run = live.finish(timeout=180)
        vehicle_code = vehicle.wait(timeout=30)
    finally:
        live.close()
        if vehicle is not None:
            if vehicle.poll() is None:
                kill(vehicle.pid, signal.SIGKILL)  # by its pid, never by name
            vehicle.wait(timeout=10)
    log_text = (tmp_path / "vehicle-3.log").read_text()
    s = run.summary
    assert s["died"] == [], (s.get("verdict_reason"), log_text)
    assert vehicle_code == 0, log_text  # it obeyed the launcher's stop
    assert "vehicle-3" not in s["pids"]  # the launcher never started it
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": duration}))
    ref = simulate_sampled(res.law, res.topology, res.initial, duration, record_every=1)
    truth = run.truth()
    np.testing.assert_array_equal(truth["k"], np.arange(ref.trajectory.x.shape[0]))
    np.testing.assert_allclose(truth["x"], ref.trajectory.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], ref.trajectory.v, rtol=0, atol=1e-9)
    mine = s["processes"]["vehicles"]["3"]
    assert mine["final"] is True and mine["rejects"] == 0  # its final health arrived
    steps = s["steps_expected"]
    assert s["links"]["1->3"]["received"] == s["links"]["4->3"]["received"] == steps
    assert s["links"]["3->1"]["received"] == steps  # its estimates, as its neighbours used them
    assert_no_children_left(s)
    assert children_gone([vehicle.pid], 5.0) == [] and not pid_alive(vehicle.pid)
