"""FleetReport's timing figures for summary.json (fleet/fleet_report.py)."""

from __future__ import annotations

from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.wire.messages import HealthMsg


def _final(vehicle: int, steps: int, late: int, skipped: int, first: int = 0) -> HealthMsg:
    return HealthMsg(
        vehicle=vehicle,
        t=steps * 0.01,
        k=steps,
        period_p50=0.01,
        period_p99=0.011,
        period_max=0.012,
        late_steps=late,
        missed_inputs=0,
        links=(),
        rejects=0,
        extra={"final": 1, "skipped_steps": skipped, "first_step": first},
    )


def test_the_miss_rate_counts_late_and_skipped_steps_of_the_steps_each_vehicle_ran() -> None:
    report = FleetReport(2)
    report.add_health(_final(1, 800, late=4, skipped=6), physics=False)
    # respawned at step 300: its 300 steps before the join are the outage's, in neither count
    report.add_health(_final(2, 800, late=2, skipped=8, first=300), physics=False)
    stats = report.process_stats()
    assert stats["deadline_misses"] == 4 + 6 + 2 + 8
    assert stats["deadline_miss_rate"] == (4 + 6 + 2 + 8) / (800 + 500)
    assert stats["processes"]["vehicles"]["2"]["steps_skipped"] == 8


def _counted(vehicle: int, extra: dict[str, float | int], rejects: int = 0) -> HealthMsg:
    return HealthMsg(
        vehicle=vehicle,
        t=1.0,
        k=100,
        period_p50=0.01,
        period_p99=0.011,
        period_max=0.012,
        late_steps=0,
        missed_inputs=0,
        links=(),
        rejects=rejects,
        extra={"final": 1, **extra},
    )


def test_every_process_s_conflicts_and_rejects_per_key_reach_the_summary() -> None:
    # Issue 23: the neighbours' conflict counts never reached summary.json.
    report = FleetReport(4)
    v1 = {"conflicts": 7, "conflicts:vehicle/3/estimate": 7, "rejected:vehicle/1/sensor": 2}
    report.add_health(_counted(1, v1, rejects=2), physics=False)
    report.add_health(
        _counted(4, {"conflicts": 5, "conflicts:vehicle/3/estimate": 5}), physics=False
    )
    physics = {"conflicts": 3, "conflicts:vehicle/2/control": 3, "rejected:vehicle/9/control": 4}
    report.add_health(_counted(0, {**physics, "last_step": 100}, rejects=4), physics=True)
    report.truth_conflicts = 1
    report.rejects, report.rejects_by_key = 1, {"physics/truth": 1}
    stats = report.process_stats()
    assert stats["conflicts_by_key"] == {
        "physics/truth": 1,
        "vehicle/2/control": 3,
        "vehicle/3/estimate": 12,
    }
    assert stats["conflicts_total"] == 16
    assert stats["rejects_by_key"] == {
        "physics/truth": 1,
        "vehicle/1/sensor": 2,
        "vehicle/9/control": 4,
    }
    assert stats["rejects_total"] == 2 + 4 + 1
    vehicles, ph = stats["processes"]["vehicles"], stats["processes"]["physics"]
    assert vehicles["1"]["conflicts_by_key"] == {"vehicle/3/estimate": 7}
    assert vehicles["1"]["conflicts"] == 7 and vehicles["1"]["last_step"] == 100
    assert vehicles["1"]["rejected_by_key"] == {"vehicle/1/sensor": 2}
    assert ph["conflicts_by_key"] == {"vehicle/2/control": 3} and ph["conflicts"] == 3
    assert ph["rejected_by_key"] == {"vehicle/9/control": 4} and ph["rejects"] == 4
    assert ph["last_step"] == 100
    assert not any(key.startswith(("conflicts:", "rejected:")) for key in ph)  # no flat copies
