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
