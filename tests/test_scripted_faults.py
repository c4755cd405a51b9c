"""``[[faults]]``: process faults scripted at simulated times, with real processes.

The target process does the fault to itself at an exact step, so a lockstep run with a
scripted fault is reproducible: the same summary twice for the same seed.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config, scenario_with, skip_if_host_overloaded, the_fault, up

DETERMINISTIC = (
    "steps_seen",
    "final_x",
    "final_v",
    "verdict",
    "exit_codes",
    "scripted_faults",
)
#: Which of the launcher's two detectors saw a death first ("(detected by liveliness)" or
#: "(detected by exit code)") is a wall-clock race: the exit-code poll runs every 0.1 s, the
#: token vanishes ~2 ms after the death. The rest of these texts must match.
WITHOUT_DETECTOR = ("verdict_reason", "died")
_DETECTOR = re.compile(r" \(detected by (liveliness|exit code)\)")


def _same_but_the_detector(a: dict[str, Any], b: dict[str, Any]) -> None:
    for key in DETERMINISTIC:
        assert a[key] == b[key], key
    for key in WITHOUT_DETECTOR:
        assert _DETECTOR.sub("", str(a[key])) == _DETECTOR.sub("", str(b[key])), key


def _fault(process: str, action: str, at: float, hold: float | None = None) -> str:
    text = f'[[faults]]\nprocess = "{process}"\naction = "{action}"\nat = {at}\n'
    return text + (f"for = {hold}\n" if hold is not None else "")


@pytest.mark.slow
def test_a_scripted_kill_in_lockstep_gives_the_same_summary_twice(tmp_path: Path) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", _fault("vehicle-3", "kill", 1.0))
    args = ("--clock", "lockstep", "--duration", "3", "--no-dashboard")
    a, b = up(tmp_path / "a", scn, *args), up(tmp_path / "b", scn, *args)
    _same_but_the_detector(a.summary, b.summary)
    assert _DETECTOR.search(a.summary["verdict_reason"]) is not None
    assert a.code == b.code == 1
    assert a.summary["steps_seen"] == 101  # truth 0..100: the kill came at step 100
    (event,) = a.summary["faults"]
    assert (event["process"], event["what"], event["sim_time_s"]) == (
        "vehicle-3",
        "killed by SIGKILL",
        1.0,
    )
    assert a.summary["scripted_faults"][0]["happened"] is True


@pytest.mark.slow
def test_a_scripted_hang_in_lockstep_changes_nothing_but_time(tmp_path: Path) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", _fault("vehicle-2", "hang", 1.0, 2.0))
    run = up(tmp_path, scn, "--clock", "lockstep", "--duration", "4", "--no-dashboard")
    s = run.summary
    assert s["faults"] == [] and s["died"] == []
    assert s["scripted_faults"] == [
        {"process": "vehicle-2", "action": "hang", "at": 1.0, "for": 2.0, "happened": True}
    ]
    assert s["run_phase_s"] > 2.0  # it did stop for 2 s
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": 4.0}))
    ref = simulate_sampled(res.law, res.topology, res.initial, 4.0, record_every=1)
    np.testing.assert_allclose(run.truth()["x"], ref.trajectory.x, rtol=0, atol=1e-9)
    assert set(s["exit_codes"].values()) == {0}


@pytest.mark.slow
def test_a_scripted_restart_in_realtime_rejoins(tmp_path: Path) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", _fault("vehicle-5", "restart", 2.0))
    run = up(tmp_path, scn, "--duration", "8", "--no-dashboard")
    s = run.summary
    event = the_fault(s, "vehicle-5")
    assert event["process"] == "vehicle-5" and event["action"].endswith("(scripted)")
    assert event["rejoined_at_s"] is not None
    assert s["died"] == [] and set(s["exit_codes"].values()) == {0}
    (k_lost, k_back) = s["restart_outages"]["5"]
    assert k_lost == 200 and k_back > k_lost  # scripted at 2 s; back where it joined
    skip_if_host_overloaded(s)
    # Where the fleet is at the end: the reference with that outage says it, the fault-free
    # one does not. Not to the digit: the outage's edges are the host's (the respawn takes
    # ~0.9 s of wall clock, and the steps around it miss deadlines — 4.6 % of all steps in
    # one run here — each a stale estimate that moves the stop a little under hold).
    reached = s["reached_agreement"]
    after, plain = s["predicted_agreement_after_restart"], s["predicted_agreement"]
    print(f"reached {reached}, after restart {after}, fault-free {plain}")
    assert abs(reached - after) < abs(reached - plain) / 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (_fault("vehicle-9", "kill", 1.0), "faults[0].process: expected vehicle-1 .. vehicle-5"),
        (_fault("vehicle-1", "kill", 99.0), "faults[0].at: expected a time before the end"),
        (_fault("vehicle-1", "hang", 1.0), "faults[0].for: expected the seconds"),
        (_fault("physics", "restart", 1.0), "faults[0].action: expected kill, exit or hang"),
        (_fault("vehicle-1", "explode", 1.0), "faults[0].action: expected one of"),
    ],
)
def test_bad_faults_are_one_line_errors_naming_the_key(
    tmp_path: Path, text: str, message: str
) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", text)
    with pytest.raises(ConfigError) as err:
        load_scenario(scn, {"timing.duration": 40.0})
    assert message in str(err.value) and "\n" not in str(err.value)


def test_restart_is_refused_in_lockstep(tmp_path: Path) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", _fault("vehicle-1", "restart", 1.0))
    with pytest.raises(ConfigError, match=r"faults\[0\]\.action: expected kill, exit or hang"):
        load_scenario(scn, {"timing.clock": "lockstep"})


def test_faults_survive_the_run_config_round_trip(tmp_path: Path) -> None:
    from rallypoint.scenario.load import scenario_from_dict, scenario_to_dict

    scn = scenario_with(tmp_path, "paper-leaderless", _fault("vehicle-2", "hang", 1.0, 2.0))
    s = load_scenario(scn)
    assert scenario_from_dict(scenario_to_dict(s), s.source) == s
    assert s.faults[0].hold == 2.0


@pytest.mark.slow
def test_a_scripted_kill_under_continue_goes_on_without_it_as_the_reference_does(
    tmp_path: Path,
) -> None:
    """Lockstep, ``continue``: vehicle 3 is killed at t = 5 s; the survivors drop it and
    converge, equal at every step to the reference with that loss. (That a scripted kill
    gives the same run twice: test_a_scripted_kill_in_lockstep_gives_the_same_summary_twice.)"""
    scn = scenario_with(
        tmp_path,
        "paper-leaderless",
        _fault("vehicle-3", "kill", 5.0) + '[supervision]\nvehicle = "continue"\n',
    )
    a = up(tmp_path / "a", scn, "--clock", "lockstep", "--no-dashboard")
    s = a.summary
    assert s["lost_vehicles"] == {"3": 501}  # killed at the start of step 500
    assert s["survivors"] == [1, 2, 4, 5] and s["died"] == []
    (event,) = s["faults"]
    assert (event["process"], event["what"]) == ("vehicle-3", "killed by SIGKILL")
    assert event["action"] == "go on without it (continue)"
    assert a.code == 0 and s["verdict"] == "converged", s["verdict_reason"]
    res = resolve(load_scenario(config("paper-leaderless"), {}))
    ref = simulate_sampled(
        res.law,
        res.topology,
        res.initial,
        res.scenario.timing.duration,
        record_every=1,
        losses={2: 501},
    )
    np.testing.assert_allclose(a.truth()["x"], ref.trajectory.x, rtol=0, atol=1e-9)
    # where the survivors stop: the reference's, and the Lemma-1 prediction from step 501
    assert s["reached_agreement"] == pytest.approx(s["predicted_agreement"], abs=1e-6)
    assert s["predicted_agreement_after_loss"] == pytest.approx(s["predicted_agreement"], abs=1e-3)
    codes = {k: v for k, v in s["exit_codes"].items() if k != "vehicle-3"}
    assert set(codes.values()) == {0} and s["exit_codes"]["vehicle-3"] == -9


@pytest.mark.slow
def test_continue_stops_the_run_where_the_n_minus_1_table_says_the_rest_is_split(
    tmp_path: Path,
) -> None:
    """paper-leaderless without vehicle 4 leaves vehicle 5 alone: ``continue`` cannot apply."""
    scn = scenario_with(
        tmp_path,
        "paper-leaderless",
        _fault("vehicle-4", "kill", 1.0) + '[supervision]\nvehicle = "continue"\n',
    )
    run = up(tmp_path, scn, "--clock", "lockstep", "--duration", "3", "--no-dashboard")
    s = run.summary
    assert run.code == 1 and s["verdict"] == "failed"
    (event,) = s["faults"]
    assert event["action"].startswith("stop the run (the fleet cannot go on without it: N−1")
    assert "cuts off 5" in event["action"]
    assert s["lost_vehicles"] == {}
    assert "continue: losing vehicle-4 would still stop the run" in run.stderr


@pytest.mark.slow
def test_a_vehicle_killed_in_realtime_under_continue_leaves_a_fleet_that_converges(
    tmp_path: Path,
) -> None:
    scn = scenario_with(
        tmp_path,
        "paper-leaderless",
        _fault("vehicle-3", "kill", 5.0) + '[supervision]\nvehicle = "continue"\n',
    )
    run = up(tmp_path, scn, "--time-scale", "3", "--no-dashboard")
    s = run.summary
    assert list(s["lost_vehicles"]) == ["3"] and s["survivors"] == [1, 2, 4, 5]
    assert s["died"] == [], s["died"]
    skip_if_host_overloaded(s)
    assert run.code == 0 and s["verdict"] == "converged", s["verdict_reason"]
    assert abs(s["reached_agreement"] - s["predicted_agreement_after_loss"]) < 0.5


@pytest.mark.slow
def test_a_hung_vehicle_under_continue_is_killed_by_pid_and_left_behind(tmp_path: Path) -> None:
    """Realtime: vehicle 3 stops itself (SIGSTOP) for 20 s; the launcher sees its token go
    after the lease, kills it by pid and the fleet goes on without it."""
    scn = scenario_with(
        tmp_path,
        "paper-leaderless",
        _fault("vehicle-3", "hang", 4.0, 20.0) + '[supervision]\nvehicle = "continue"\n',
    )
    run = up(tmp_path, scn, "--time-scale", "3", "--no-dashboard")
    s = run.summary
    event = the_fault(s, "vehicle-3")
    assert event["detected_by"] == "liveliness"
    assert event["what"].startswith("hung") and event["action"] == "go on without it (continue)"
    assert s["exit_codes"]["vehicle-3"] == -9  # killed, not resumed
    assert list(s["lost_vehicles"]) == ["3"] and s["died"] == []
    skip_if_host_overloaded(s)
    assert run.code == 0 and s["verdict"] == "converged", s["verdict_reason"]
