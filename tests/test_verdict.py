"""The verdict on a run: which criterion failed by how much, and when it was the host."""

from __future__ import annotations

from typing import Any

from rallypoint.model.metrics import Tolerances
from rallypoint.report.verdict import cause_of, judge

TOL = Tolerances()


def _summary(**kw: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "clock": "realtime",
        "interrupted": False,
        "died": [],
        "converged": False,
        "final_spread": 0.2,
        "final_max_speed": 6.5e-3,
        "deadline_miss_rate": 0.001,
        "vehicle_period_p99_ms": {"max": 12.0},
    }
    base.update(kw)
    return base


def test_not_converged_names_each_failed_criterion_with_its_numbers() -> None:
    v = judge(_summary(), TOL, max_stable_period=0.0769)
    assert v.status == "not converged" and v.exit_code == 1
    assert v.reason == "spread 0.2 m > 0.05 m; max|v| 0.0065 m/s > 0.001 m/s"


def test_a_realtime_run_whose_periods_outgrew_the_stable_one_is_the_hosts() -> None:
    v = judge(_summary(vehicle_period_p99_ms={"max": 1190.0}), TOL, max_stable_period=0.0769)
    assert v.status == "host overloaded" and v.exit_code == 3
    assert v.reason.startswith("period p99 1190.0 ms > largest stable 76.9 ms")
    assert "(not converged: spread 0.2 m > 0.05 m" in v.reason


def test_many_deadline_misses_are_the_hosts_and_time_scale_counts() -> None:
    v = judge(_summary(deadline_miss_rate=0.84), TOL, max_stable_period=0.0769)
    assert v.status == "host overloaded" and "84.0 % deadline misses > 5 %" in v.reason
    # at twice the wall clock's speed a 50 ms wall period is 100 ms of the plant's time
    v2 = judge(
        _summary(vehicle_period_p99_ms={"max": 50.0}), TOL, max_stable_period=0.0769, time_scale=2
    )
    assert v2.status == "host overloaded" and "period p99 100.0 ms" in v2.reason


def test_lockstep_is_never_the_hosts() -> None:
    v = judge(_summary(clock="lockstep", deadline_miss_rate=0.9), TOL, max_stable_period=0.0769)
    assert v.status == "not converged"


def test_converged_failed_interrupted_and_a_starved_launcher() -> None:
    ok = judge(
        _summary(converged=True, final_spread=0.01, final_max_speed=1e-4),
        TOL,
        max_stable_period=0.0769,
    )
    assert ok.status == "converged" and ok.exit_code == 0
    died = judge(_summary(died=["vehicle-3 killed by SIGKILL"]), TOL, max_stable_period=None)
    assert died.status == "failed" and died.reason == "vehicle-3 killed by SIGKILL"
    host = judge(
        _summary(died=["physics hung — host overloaded"], failure_is_host=True),
        TOL,
        max_stable_period=None,
    )
    assert host.status == "host overloaded" and host.exit_code == 3
    assert judge(_summary(interrupted=True), TOL, max_stable_period=None).status == "interrupted"


def test_a_contradicted_truth_is_never_converged() -> None:
    v = judge(
        _summary(converged=True, final_spread=0.0, final_max_speed=0.0, truth_conflicts=1),
        TOL,
        max_stable_period=None,
    )
    assert v.status == "failed" and v.exit_code == 1
    assert "second publisher on the truth key" in v.reason


# ---------------------------------------------------------------- conflicts (issue 23, item 3)


def _contradicted(**kw: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "security": "none",
        "conflicts_by_key": {"vehicle/3/estimate": 406, "vehicle/2/control": 1},
        "conflicts_total": 407,
    }
    return _summary(**(base | kw))


def test_a_conflict_fails_the_run_naming_key_count_and_remedy_ahead_of_convergence() -> None:
    # the fleet even "converged" — somewhere a second sender chose (the 873 m)
    s = _contradicted(converged=True, final_spread=0.001, final_max_speed=1e-5)
    v = judge(s, TOL, max_stable_period=0.0769)
    assert v.status == "failed" and v.exit_code == 1
    assert v.reason == (
        "406 conflicting estimates on vehicle/3/estimate, 1 conflicting control on "
        "vehicle/2/control (a second sender on an open fleet: run with --secure)"
    )
    # ahead of the convergence criteria and of the host's trouble too
    unsettled = judge(_contradicted(deadline_miss_rate=0.5), TOL, max_stable_period=0.0769)
    assert unsettled.status == "failed" and "spread" not in unsettled.reason
    assert unsettled.reason.startswith("406 conflicting estimates on vehicle/3/estimate")


def test_on_a_secure_fleet_a_conflict_names_no_secure_flag() -> None:
    v = judge(_contradicted(security="mtls"), TOL, max_stable_period=None)
    assert v.status == "failed" and "--secure" not in v.reason
    assert "a second sender on a key the fleet's access control gives to one process" in v.reason


def test_many_conflicting_keys_are_counted_beyond_the_first_three() -> None:
    keys = {f"vehicle/{i}/estimate": 10 + i for i in range(1, 6)}
    v = judge(_summary(conflicts_by_key=keys, conflicts_total=65), TOL, max_stable_period=None)
    assert v.reason.startswith("15 conflicting estimates on vehicle/5/estimate, 14 ")
    assert "and 2 more keys (" in v.reason


def _stall(**kw: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "clock": "lockstep",
        "died": ["physics exited with code 1 (detected by exit code)"],
        "processes": {
            "physics": {"last_step": 110, "handler_errors": 0},
            "vehicles": {"3": {"last_step": 109}},
        },
    }
    return _summary(**(base | kw))


def test_a_lockstep_stall_says_where_and_what_explains_it() -> None:
    s = _stall(
        conflicts_by_key={"vehicle/3/control": 129},
        conflicts_total=129,
        rejects_by_key={"vehicle/3/sensor": 22},
    )
    v = judge(s, TOL, max_stable_period=None)
    assert v.status == "failed" and v.exit_code == 1
    assert v.reason == (
        "physics stalled at step 110 (exited with code 1): 129 conflicting controls on "
        "vehicle/3/control (a second sender on an open fleet: run with --secure); "
        "22 rejected sensor readings on vehicle/3/sensor"
    )
    assert cause_of(s) == v.reason
    # rejects alone (no second sender) still explain a stall
    rejected = judge(_stall(rejects_by_key={"vehicle/3/sensor": 22}), TOL, max_stable_period=None)
    assert rejected.reason == (
        "physics stalled at step 110 (exited with code 1): 22 rejected sensor readings on "
        "vehicle/3/sensor"
    )


def test_an_exit_1_of_a_raised_handler_or_a_failed_law_is_no_stall() -> None:
    raised = _stall(processes={"physics": {"last_step": 110, "handler_errors": 1}})
    assert cause_of(raised) == "physics exited with code 1 (detected by exit code)"
    law = _stall(
        died=["vehicle-3 exited with code 1 (detected by exit code)"],
        processes={"vehicles": {"3": {"last_step": 40, "law_failed_step": 40}}},
    )
    assert cause_of(law) == "vehicle-3 exited with code 1 (detected by exit code)"
    # realtime has no stall: the process's exit is the cause, conflicts beside it
    rt = _summary(
        died=["vehicle-3 killed by SIGKILL (detected by liveliness)"],
        conflicts_by_key={"vehicle/3/estimate": 2},
    )
    assert cause_of(rt) == (
        "vehicle-3 killed by SIGKILL (detected by liveliness); 2 conflicting estimates on "
        "vehicle/3/estimate (a second sender on an open fleet: run with --secure)"
    )
    assert cause_of(_summary()) is None


def test_a_stalled_pack_names_its_lowest_step() -> None:
    s = _stall(
        died=["vehicles-3-4 (vehicle-3, vehicle-4) exited with code 1 (detected by exit code)"],
        processes={"vehicles": {"3": {"last_step": 57}, "4": {"last_step": 56}}},
    )
    assert cause_of(s) == "vehicles-3-4 stalled at step 56 (exited with code 1)"
