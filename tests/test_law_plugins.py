"""A user's law, written from docs/laws.md in a file outside the repository, end to end.

The law below shares its reading and pulls toward its neighbours' shared readings, so its
shares really cross the network: a lockstep fleet equals the one-process reference
(:func:`rallypoint.model.law_reference.simulate_law`) only if every share arrived, in order,
exactly. In-process runs (the real nodes on the in-memory bus) check every example law;
real OS processes over Zenoh check the user law in lockstep and realtime, and a law that
fails at run time (one line, exit 1, nothing lost).
"""

from __future__ import annotations

import asyncio
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rallypoint.dashboard import layout
from rallypoint.dashboard.readback import Recording
from rallypoint.fleet.in_process import run_in_process, run_virtual_realtime
from rallypoint.model.law_reference import simulate_law
from rallypoint.model.reference import SimResult
from rallypoint.model.stationary_law import vehicles_of
from rallypoint.report.verdict import HOST_MISS_LIMIT
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import (
    REPO,
    FleetRun,
    assert_no_children_left,
    up,
    up_on_a_host_that_keeps_up,
)

FLOCK = '''
"""PD on the reading plus a pull toward the neighbours' shared readings."""


class Flock:
    shares = ("zeta",)

    def __init__(self, params):
        unknown = set(params) - {"kp", "kd", "c", "fail_at", "fail_vehicle", "fail_with"}
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)}")
        self.kp = float(params.get("kp", 4.0))
        self.kd = float(params.get("kd", 6.0))
        self.c = float(params.get("c", 0.5))
        self.fail_at = int(params.get("fail_at", -1))
        self.fail_vehicle = int(params.get("fail_vehicle", 3))
        self.fail_with = str(params.get("fail_with", "raise"))

    def initial(self, vehicle):
        return (0.0,), None

    def step(self, vehicle, state, inputs):
        if inputs.k == self.fail_at and vehicle.id == self.fail_vehicle:
            if self.fail_with == "raise":
                raise ZeroDivisionError("the law divided by zero")
            return float("nan"), (0.0,), state
        z = inputs.reading
        if z is None:
            return 0.0, (0.0,), state
        rate = 0.0 if state is None else (z - state) / vehicle.sample_period
        pull = sum(h.a * (h.share[0] - z) for h in inputs.heard)
        return -self.kp * z - self.kd * rate + self.c * pull, (z,), z
'''

SCENARIO = """
name = "flock"
controller = "laws/flock.py:Flock"
seed = 0

[law]
{law}

[vehicle]
g1 = 1.0
g2 = 0.0

[graph]
edges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5]]
absolute = [1, 2]

[disturbance]
shape = "constant"
values = [2.0, 5.0, 3.0, 9.0, 4.0]

[initial]
x = [-10.0, 15.0, 10.0, -30.0, 20.0]
v = [20.0, -15.0, 15.0, 20.0, -30.0]

[timing]
sample_period = 0.01
duration = {duration}
clock = "{clock}"
"""


#: summary.json fields a lockstep run gives whichever host ran it (timings aside)
SAME_SUMMARY = (
    "converged",
    "verdict",
    "verdict_reason",
    "reached_agreement",
    "final_spread",
    "final_max_speed",
    "final_x",
    "final_v",
    "settling_time",
    "predicted_agreement",
    "stop_error",
    "steps_expected",
    "steps_seen",
    "rejects_total",
    "truth_conflicts",
    "launcher_rejects",
    "deadline_misses",
    "controller",
    "law",
    "vehicles",
    "reference_final_x",
)
SAME_PER_VEHICLE = (
    "final",
    "steps_with_stale_inputs",
    "steps_with_missing_inputs",
    "steps_skipped",
    "rejects",
    "sensor_missing",
)


def flock_scenario(
    tmp: Path, *, duration: float = 3.0, clock: str = "lockstep", **law: object
) -> Path:
    """The user law and its scenario, written into ``tmp`` (outside the repository)."""
    (tmp / "laws").mkdir(parents=True, exist_ok=True)
    (tmp / "laws" / "flock.py").write_text(FLOCK)
    table = "\n".join(
        f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in law.items()
    )
    path = tmp / "flock.toml"
    path.write_text(SCENARIO.format(law=table, duration=duration, clock=clock))
    return path


def reference(res: Resolved) -> SimResult:
    """The one-process reference of any law (every vehicle's law over the sampled physics)."""
    assert res.user_law is not None
    vehicles = vehicles_of(res.topology, res.law, res.initial, leader=res.profile is not None)
    return simulate_law(
        res.user_law,
        vehicles,
        res.law,
        res.topology,
        res.initial,
        res.scenario.timing.duration,
        profile=res.profile,
    )


def _resolved(path: Path, duration: float) -> Resolved:
    return resolve(
        load_scenario(str(path), {"timing.duration": duration, "timing.clock": "lockstep"})
    )


@pytest.mark.parametrize(
    "which", ["user", "examples/laws/pd-consensus.toml", "examples/laws/integral-consensus.toml"]
)
def test_in_process_lockstep_equals_the_reference_for_every_law(tmp_path: Path, which: str) -> None:
    path = flock_scenario(tmp_path) if which == "user" else REPO / which
    assert which != "user" or REPO not in path.resolve().parents  # a file outside the repo
    res = _resolved(path, 3.0)
    run = asyncio.run(run_in_process(res))
    sim = reference(res)
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    np.testing.assert_array_equal(run.k, np.arange(sim.trajectory.x.shape[0]))
    np.testing.assert_allclose(run.x, sim.trajectory.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, sim.trajectory.v, rtol=0, atol=1e-9)
    assert np.abs(run.x[-1] - run.x[0]).max() > 1.0  # the fleet moved: a real comparison


def test_the_user_law_over_zenoh_in_lockstep_equals_the_reference(tmp_path: Path) -> None:
    path = flock_scenario(tmp_path, duration=3.0)
    run = up(tmp_path, str(path), "--clock", "lockstep")
    s = run.summary
    assert s["died"] == [], run.stderr
    truth = run.truth()
    sim = reference(_resolved(path, 3.0))
    np.testing.assert_array_equal(truth["k"], np.arange(sim.trajectory.x.shape[0]))
    np.testing.assert_allclose(truth["x"], sim.trajectory.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], sim.trajectory.v, rtol=0, atol=1e-9)
    assert s["rejects_total"] == 0
    assert s["predicted_agreement"] is None  # the law has no predict: no made-up number
    assert s["controller"] == "laws/flock.py:Flock" and s["law"] == "Flock"
    # The one-process host writes the same summary from the same report code.
    alone = asyncio.run(run_in_process(_resolved(path, 3.0))).summary
    assert alone["host"] == "in-process" and s["host"] == "processes"
    for key in SAME_SUMMARY:
        assert alone[key] == s[key], key
    for i, v in s["processes"]["vehicles"].items():
        for key in SAME_PER_VEHICLE:
            assert alone["processes"]["vehicles"][i][key] == v[key], (i, key)
    assert set(s["exit_codes"].values()) == {0}
    assert_no_children_left(s)
    # The dashboard took every share as the law's (none rejected) and recorded the run.
    samples = s["dashboard"]["samples"]
    assert samples["logged"] == samples["received"] > 0 and samples["rejected"] == 0
    rec = Recording(run.run_dir / "recording.rrd")
    steps, x = rec.scalars(layout.POS_TRUE)
    np.testing.assert_array_equal(steps, truth["k"])
    np.testing.assert_array_equal(x, truth["x"])
    steps, x_hat = rec.scalars(layout.POS_EST)
    assert steps.size == s["steps_expected"] + 1 and np.isnan(x_hat).all()  # shares no "x"
    design = rec.static(layout.DESIGN, "TextDocument:text")
    design = design[0] if isinstance(design, list) else str(design)
    assert "Flock" in design and "no prediction" in design


def test_a_sweep_runs_the_user_law_and_its_shares_feel_the_loss(tmp_path: Path) -> None:
    path = flock_scenario(tmp_path, duration=2.0)
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "rallypoint.cli.main", "sweep", str(path), "--loss", "0,0.3"]
    cmd += ["--delay", "0", "--clock", "lockstep", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr  # a finished sweep, converged or not
    with (out / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["loss"]) for r in rows] == [0.0, 0.3]
    assert all(r["converged"] in ("0", "False", "false") for r in rows)
    spread = [float(r["final_spread"]) for r in rows]
    ref = reference(_resolved(path, 2.0)).trajectory
    final = ref.x[-1]
    assert spread[0] == pytest.approx(float(final.max() - final.min()), abs=1e-9)
    assert abs(spread[1] - spread[0]) > 1e-6  # lost shares changed the fleet's motion


@pytest.mark.parametrize(
    "example", ["examples/laws/pd-consensus.toml", "examples/laws/integral-consensus.toml"]
)
def test_each_example_law_over_zenoh_in_lockstep_equals_the_reference(
    tmp_path: Path, example: str
) -> None:
    run = up(tmp_path, str(REPO / example), "--clock", "lockstep", "--duration", "2")
    s = run.summary
    assert s["died"] == [], run.stderr
    sim = reference(_resolved(REPO / example, 2.0)).trajectory
    truth = run.truth()
    np.testing.assert_array_equal(truth["k"], np.arange(sim.x.shape[0]))
    np.testing.assert_allclose(truth["x"], sim.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], sim.v, rtol=0, atol=1e-9)
    assert s["rejects_total"] == 0 and set(s["exit_codes"].values()) == {0}
    assert_no_children_left(s)


def test_the_user_law_runs_in_realtime_over_zenoh(tmp_path: Path) -> None:
    path = flock_scenario(tmp_path, duration=2.0, clock="realtime")
    run = up_on_a_host_that_keeps_up(tmp_path, str(path), max_miss_rate=HOST_MISS_LIMIT)
    s = run.summary
    assert s["died"] == [], run.stderr
    assert s["steps_seen"] == s["steps_expected"] + 1
    # 2 s is far from rest (the law settles in ~10 s): the verdict says so, and only that
    assert s["converged"] is False and run.code == 1
    assert s["rejects_total"] == 0
    assert_no_children_left(s)
    # The one-process host under a virtual clock writes the same summary fields; its run
    # is the reference's (nothing is ever late). The process fleet's is not: its controls
    # reach the physics a millisecond or so into their period (an actuation delay).
    res = resolve(load_scenario(str(path)))
    alone = run_virtual_realtime(res).summary
    assert set(alone) == set(s) - {"dashboard"}
    assert alone["verdict"] == s["verdict"] and alone["steps_seen"] == s["steps_seen"]
    ref = reference(res).trajectory
    np.testing.assert_allclose(alone["final_x"], ref.x[-1], rtol=0, atol=1e-9)


def _failed_run(tmp: Path, fail_with: str) -> FleetRun:
    path = flock_scenario(tmp, duration=3.0, fail_at=40, fail_vehicle=3, fail_with=fail_with)
    return up(tmp, str(path), "--clock", "lockstep")


@pytest.mark.parametrize(
    ("fail_with", "what"),
    [
        ("raise", "step raised ZeroDivisionError: the law divided by zero"),
        ("nan", "returned u = nan, expected a finite float"),
    ],
)
def test_a_law_that_fails_at_run_time_fails_the_run_in_one_line(
    tmp_path: Path, fail_with: str, what: str
) -> None:
    run = _failed_run(tmp_path, fail_with)
    s = run.summary
    line = f"vehicle 3: law Flock failed at step 40: {what}"
    assert run.code == 1
    assert len(s["died"]) == 1 and line in s["died"][0], s["died"]
    log = (run.run_dir / "logs" / "vehicle-3.log").read_text()
    assert log.count(line) == 1 and "Traceback" not in log
    assert "Traceback" not in run.stderr
    # what was written stays: the truth up to the failure
    assert run.truth()["k"].max() >= 40
    assert_no_children_left(s)
