"""The physics' final health report: loop timing, late controls, losses, control-loop latency.

Built once at the end of the run from a :class:`~rallypoint.runtime.physics_node.PhysicsNode`'s
state (vehicle 0 on the physics health key).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rallypoint.runtime.clock import LoopStats, finite_or_zero, process_usage
from rallypoint.wire.messages import HealthMsg

if TYPE_CHECKING:
    from rallypoint.runtime.participant import Participant
    from rallypoint.runtime.physics_node import PhysicsNode


def latency_stats(loop_latency_ns: list[int]) -> dict[str, float]:
    """p50/p99/max of sensor-out to control-in, µs (the control-loop latency)."""
    if not loop_latency_ns:
        return {}
    a = np.asarray(loop_latency_ns, dtype=np.float64) / 1e3
    return {
        "loop_latency_p50_us": float(np.percentile(a, 50)),
        "loop_latency_p99_us": float(np.percentile(a, 99)),
        "loop_latency_max_us": float(a.max()),
        "loop_latency_count": int(a.size),
    }


def physics_health(node: PhysicsNode, stats: LoopStats, part: Participant) -> HealthMsg:
    """The final :class:`HealthMsg` of the physics (vehicle 0)."""
    run = node.run
    s = stats.summary()
    return HealthMsg(
        vehicle=0,
        t=run.steps * run.sample_period,
        k=run.steps,
        period_p50=0.0,
        period_p99=0.0,
        period_max=0.0,
        late_steps=stats.deadline_misses,
        missed_inputs=0,
        links=(),
        rejects=part.rejects.total,
        extra={
            "final": 1,
            "late_controls": node.late_controls,
            "vehicles_lost": len(node.lost),
            "controls_from_lost": node.controls_from_lost,
            **{f"lost_since:{i}": k for i, k in node.lost.items()},
            "resent": part.resent,
            "conflicts": sum(link.conflicts for link in node.links.values()),
            "work_p50_ms": finite_or_zero(s["work"]["p50_ms"]),
            "work_p99_ms": finite_or_zero(s["work"]["p99_ms"]),
            "work_max_ms": finite_or_zero(s["work"]["max_ms"]),
            "lateness_p50_ms": finite_or_zero(s["lateness"]["p50_ms"]),
            "lateness_p99_ms": finite_or_zero(s["lateness"]["p99_ms"]),
            **latency_stats(node.loop_latency_ns),
            **{
                f"imp:{i}->0:{key}": val
                for i, imp in node.imp.items()
                for key, val in imp.counters.as_dict().items()
            },
            **process_usage(),
        },
    )
