"""The verdict on a run: which criterion failed by how much, and when it was the host."""

from __future__ import annotations

from typing import Any

from rallypoint.model.metrics import Tolerances
from rallypoint.report.verdict import judge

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
