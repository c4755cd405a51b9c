"""`up --pack K`: several vehicles per OS process, started and supervised by `up` itself.

paper-leaderless with ``--pack 2`` runs the physics and three vehicle processes —
``vehicles-1-2``, ``vehicles-3-4`` and ``vehicle-5`` (a lone vehicle is an ordinary vehicle
process) — over real Zenoh. In lockstep it must equal the sampled reference at every step,
with every vehicle's final health in the summary and one pid per process; a scripted kill
of vehicle 3 takes its whole process, vehicles 3 and 4, and under ``fail`` the run fails
naming both, and under ``continue`` the fleet goes on without both exactly; a respawned
pack brings both back (realtime); a secure packed fleet (one certificate per process, the
ACL granting a pack exactly its vehicles' keys) still equals the reference. The rest is in
tests/test_packing.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rallypoint.cli.main import main
from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import (
    FleetRun,
    assert_no_children_left,
    config,
    scenario_with,
    skip_if_host_overloaded,
    the_fault,
    up,
)

DURATION = 3.0
LOCKSTEP = ("--clock", "lockstep", "--duration", str(DURATION), "--no-dashboard")
PROCESSES = ["physics", "vehicle-5", "vehicles-1-2", "vehicles-3-4"]


def _equals_the_reference(run: FleetRun) -> None:
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": DURATION}))
    ref = reference_run(res).trajectory
    truth = run.truth()
    np.testing.assert_array_equal(truth["k"], np.arange(ref.x.shape[0]))
    np.testing.assert_allclose(truth["x"], ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], ref.v, rtol=0, atol=1e-9)


def test_a_packed_lockstep_fleet_equals_the_reference_at_every_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = up(tmp_path, "paper-leaderless", *LOCKSTEP, "--pack", "2")
    s = run.summary
    assert s["died"] == [], (s.get("verdict_reason"), run.stderr)
    _equals_the_reference(run)
    # one pid per process, each its own
    assert sorted(s["pids"]) == PROCESSES and len(set(s["pids"].values())) == 4
    assert set(s["exit_codes"].values()) == {0}
    packs = s["processes"]["packs"]
    assert {name: p["vehicles"] for name, p in packs.items()} == {
        "vehicles-1-2": [1, 2],
        "vehicles-3-4": [3, 4],
    }
    assert all(p["pid"] == s["pids"][name] and p["exit_code"] == 0 for name, p in packs.items())
    # every vehicle's own final health, packed or not
    vehicles = s["processes"]["vehicles"]
    assert sorted(vehicles) == ["1", "2", "3", "4", "5"]
    assert all(v["final"] and v["rejects"] == 0 for v in vehicles.values())
    assert s["rejects_total"] == 0
    assert_no_children_left(s)
    # what ps and logs see of it
    info = json.loads((run.run_dir / "run.json").read_text())
    assert info["packs"] == {"vehicles-1-2": [1, 2], "vehicles-3-4": [3, 4]}
    assert sorted(p.stem for p in (run.run_dir / "logs").glob("*.log")) == PROCESSES
    capsys.readouterr()
    runs = str(run.run_dir.parent)
    assert main(["logs", "--runs", runs, "--process", "vehicle-3"]) == 0
    assert "vehicle-3 runs in process vehicles-3-4" in capsys.readouterr().err


def test_a_scripted_kill_of_a_packed_vehicle_fails_the_run_naming_its_process(
    tmp_path: Path,
) -> None:
    """vehicle-3 kills itself at step 100: its process ``vehicles-3-4`` dies with vehicle 4.
    The scenario packs 4 to a process; ``--pack 2`` beats it (else it would be 1-4)."""
    extra = (
        '[[faults]]\nprocess = "vehicle-3"\naction = "kill"\nat = 1.0\n\n'
        '[supervision]\nvehicle = "fail"\n\n[processes]\nvehicles_per_process = 4\n'
    )
    scn = scenario_with(tmp_path, "paper-leaderless", extra)
    run = up(tmp_path / "run", scn, *LOCKSTEP, "--pack", "2")
    s = run.summary
    assert run.code == 1 and s["verdict"] == "failed", s["verdict_reason"]
    assert "vehicle-3's faults act on its process vehicles-3-4 (vehicle-3, vehicle-4)" in run.stderr
    (died,) = s["died"]
    assert died.startswith("vehicles-3-4 (vehicle-3, vehicle-4) killed by SIGKILL"), died
    (event,) = s["faults"]
    assert (event["process"], event["vehicles"], event["what"]) == (
        "vehicles-3-4",
        [3, 4],
        "killed by SIGKILL",
    )
    assert event["sim_time_s"] == 1.0 and event["action"] == "stop the run"
    assert s["scripted_faults"][0]["happened"] is True
    assert s["exit_codes"]["vehicles-3-4"] == -9
    assert sorted(s["pids"]) == PROCESSES
    assert s["steps_seen"] == 101  # truth 0..100: the kill came at the start of step 100
    assert_no_children_left(s)


def test_a_secure_packed_fleet_gives_each_process_one_certificate_and_equals_the_reference(
    tmp_path: Path,
) -> None:
    run = up(tmp_path, "paper-leaderless", *LOCKSTEP, "--pack", "2", "--secure")
    s = run.summary
    assert s["died"] == [] and s["security"] == "mtls", (s.get("verdict_reason"), run.stderr)
    _equals_the_reference(run)
    assert s["rejects_total"] == 0 and set(s["exit_codes"].values()) == {0}
    assert sorted(s["pids"]) == PROCESSES
    # no private key is left behind in the briefs (the pack's included)
    for brief in run.run_dir.glob("vehicle-*.json"):
        assert "private_key" not in brief.read_text()


def test_continue_goes_on_without_all_of_a_lost_packs_vehicles_exactly(tmp_path: Path) -> None:
    """``--pack 3``: vehicles-1-3 and vehicles-4-5. Vehicle 5 kills itself at step 100 and
    takes vehicle 4 with it. Alone, losing 4 would cut 5 off (the N−1 table refuses it);
    together the survivors 1–2–3 are whole, so ``continue`` goes on without both, the
    physics told of each, and the run equals the reference with both losses at every step."""
    extra = (
        '[[faults]]\nprocess = "vehicle-5"\naction = "kill"\nat = 1.0\n\n'
        '[supervision]\nvehicle = "continue"\n'
    )
    scn = scenario_with(tmp_path, "paper-leaderless", extra)
    run = up(tmp_path / "run", scn, *LOCKSTEP, "--pack", "3")
    s = run.summary
    assert s["died"] == [], (s["verdict_reason"], run.stderr)
    (event,) = s["faults"]
    assert (event["process"], event["vehicles"]) == ("vehicles-4-5", [4, 5])
    assert event["action"] == "go on without it (continue)"
    assert s["lost_vehicles"] == {"4": 101, "5": 101} and s["survivors"] == [1, 2, 3]
    res = resolve(load_scenario(config("paper-leaderless"), {"timing.duration": DURATION}))
    ref = simulate_sampled(
        res.law, res.topology, res.initial, DURATION, record_every=1, losses={3: 101, 4: 101}
    )
    np.testing.assert_allclose(run.truth()["x"], ref.trajectory.x, rtol=0, atol=1e-9)
    assert s["exit_codes"]["vehicles-4-5"] == -9 and s["exit_codes"]["vehicles-1-3"] == 0


@pytest.mark.slow
def test_a_packed_vehicles_scripted_restart_respawns_its_process_and_both_rejoin(
    tmp_path: Path,
) -> None:
    """Realtime: vehicle 3 restarts itself at 2 s; its process vehicles-3-4 is respawned and
    both vehicles rejoin; the summary predicts the stop from both outages."""
    extra = '[[faults]]\nprocess = "vehicle-3"\naction = "restart"\nat = 2.0\n'
    scn = scenario_with(tmp_path, "paper-leaderless", extra)
    run = up(tmp_path / "run", scn, "--duration", "5", "--no-dashboard", "--pack", "2")
    s = run.summary
    event = the_fault(s, "vehicles-3-4")
    assert event["vehicles"] == [3, 4] and event["action"].endswith("(scripted)")
    assert event["rejoined_at_s"] is not None and s["died"] == []
    outages = s["restart_outages"]
    assert sorted(outages) == ["3", "4"] and outages["3"][0] == outages["4"][0] == 200
    assert all(back > 200 for _, back in outages.values())
    assert set(s["exit_codes"].values()) == {0}
    skip_if_host_overloaded(s)
    reached, after = s["reached_agreement"], s["predicted_agreement_after_restart"]
    assert abs(reached - after) < abs(reached - s["predicted_agreement"]) / 3
