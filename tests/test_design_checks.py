"""`check`'s and `design`'s maths checks on scenarios with a moving reference (issue 23,
item 5): the run must leave the settling estimate *after the rally point's last move*, not
from t = 0; and the delay checks list only the policies the controller can run.

Scenario dicts (the shipped leader-follower fleet with another [leader] and [timing]),
resolved in this process: no fleet, no subprocess.
"""

from __future__ import annotations

from typing import Any

import pytest

from rallypoint.report.design_checks import (
    delay_checks,
    design_checks,
    duration_check,
    last_move_s,
    settling_estimate,
)
from rallypoint.scenario.load import load_scenario, scenario_from_dict, scenario_to_dict
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config

#: the settling estimate of the paper's fleet (amplitude 50 m: its initial spread)
PAPER_SETTLING_S = 35.3


def _leader_follower(leader: dict[str, Any], duration: float) -> Resolved:
    data = scenario_to_dict(load_scenario(config("paper-leader-follower")))
    data["leader"] = leader
    data["timing"] = {**data["timing"], "duration": duration}
    return resolve(scenario_from_dict(data))


def _square(half_period: float, duration: float, start: float = 0.0) -> Resolved:
    leader = {"profile": "square", "low": -10.0, "high": 10.0}
    return _leader_follower({**leader, "half_period": half_period, "start": start}, duration)


def test_a_square_wave_is_judged_from_its_last_edge_not_from_the_start() -> None:
    # The run: edges at 30 and 60 s, the run ends at 88 s: 28 s after the last edge,
    # against a settling estimate of ~35 s. Measured from t = 0 it looked ample (88 s).
    res = _square(30.0, 88.0)
    assert last_move_s(res) == 60.0  # the edge at 90 s is after the end
    check = duration_check(res)
    est = settling_estimate(res)
    assert est is not None and est["settling_s"] == pytest.approx(PAPER_SETTLING_S, abs=0.1)
    assert check.status == "warn", check.message
    assert check.data["last_move_s"] == 60.0
    assert check.data["time_after_last_move_s"] == pytest.approx(28.0)
    assert "last moves at 60 s (28 s before the end)" in check.message
    assert check.message.endswith("too short to settle after the rally point's last move")
    # design prints the same warning (report/design_checks.design_checks)
    assert "warn" in {c.status for c in design_checks(res, quick=True) if c.name == "duration"}


def test_a_square_wave_whose_last_edge_leaves_the_settling_time_is_ok() -> None:
    res = _square(45.0, 88.0)  # one edge, at 45 s: 43 s left > ~35 s
    check = duration_check(res)
    assert last_move_s(res) == 45.0
    assert check.status == "ok", check.message
    assert check.data["time_after_last_move_s"] == pytest.approx(43.0)
    # an edge exactly at the end leaves nothing: warned
    at_end = duration_check(_square(44.0, 88.0))
    assert at_end.data["last_move_s"] == 88.0 and at_end.status == "warn"


def test_a_step_profile_is_judged_from_its_last_change_and_by_the_jump() -> None:
    steps = [[0.0, 0.0], [10.0, 100.0], [40.0, 100.0]]  # the step at 40 s moves nothing
    res = _leader_follower({"profile": "steps", "steps": steps}, 60.0)
    assert last_move_s(res) == 10.0
    est = settling_estimate(res)
    # a 100 m jump is farther than the fleet's 50 m initial spread: it sets the estimate
    assert est is not None and est["amplitude"] == 100.0
    assert est["settling_s"] > PAPER_SETTLING_S + 3.0
    ok = duration_check(res)
    assert ok.status == "ok" and ok.data["time_after_last_move_s"] == pytest.approx(50.0)
    late = _leader_follower({"profile": "steps", "steps": [[0.0, 0.0], [40.0, 100.0]]}, 60.0)
    check = duration_check(late)
    assert check.status == "warn" and check.data["time_after_last_move_s"] == pytest.approx(20.0)
    # a steps profile that never changes the rally point is judged over the whole run
    still = _leader_follower({"profile": "steps", "steps": [[0.0, 5.0], [20.0, 5.0]]}, 60.0)
    assert last_move_s(still) == 0.0 and duration_check(still).status == "ok"


def test_without_a_leader_the_whole_duration_counts() -> None:
    res = resolve(load_scenario(config("paper-leaderless")))
    check = duration_check(res)
    assert last_move_s(res) == 0.0 and check.status == "ok"
    assert "last moves" not in check.message
    short = duration_check(
        resolve(load_scenario(config("paper-leaderless"), {"timing.duration": 5.0}))
    )
    assert short.status == "warn" and short.message.endswith("too short to settle")


@pytest.mark.slow
def test_the_shipped_leader_follower_scenario_leaves_the_margin_its_check_asks_for() -> None:
    res = resolve(load_scenario(config("paper-leader-follower")))
    check = duration_check(res)
    assert check.status == "ok", check.message
    assert check.data["time_after_last_move_s"] >= check.data["settling_s"] * 1.5
    assert all(c.status == "ok" for c in design_checks(res)), [c.line() for c in design_checks(res)]


@pytest.mark.slow
def test_a_small_leader_follower_fleet_lists_no_uncomputed_margin() -> None:
    # `check` printed "aligned ... margin not computed (N > 200)" for a fleet of 5: aligned
    # is a policy leader-follower cannot run (refused at load), so it is not listed.
    res = resolve(load_scenario(config("paper-leader-follower")))
    checks = delay_checks(res)
    assert [c.data["policy"] for c in checks] == ["hold", "predict"]
    assert all("not computed" not in c.message for c in checks), [c.line() for c in checks]
    assert all(isinstance(c.data["margin_periods"], int) for c in checks)
    leaderless = delay_checks(resolve(load_scenario(config("paper-leaderless"))))
    assert [c.data["policy"] for c in leaderless] == ["hold", "predict", "aligned"]
    assert all(isinstance(c.data["margin_periods"], int) for c in leaderless)


def test_an_uncomputed_margin_says_why() -> None:
    res = resolve(load_scenario(config("paper-leader-follower")))
    check = delay_checks(res, policies=("aligned",), margins={"aligned": None})[0]
    assert check.message.endswith("margin not computed (not defined for leader_follower)")
