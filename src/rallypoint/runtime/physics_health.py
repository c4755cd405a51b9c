"""The physics' final health report: loop timing, late controls, losses, control-loop latency,
rejects and conflicts per key, and the last step it reached.

Built once at the end of the run from a :class:`~rallypoint.runtime.physics_node.PhysicsNode`'s
state (vehicle 0 on the physics health key).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rallypoint.runtime.clock import LoopStats, finite_or_zero, percentile, process_usage
from rallypoint.wire.messages import MAX_EXTRA_KEY, HealthMsg

if TYPE_CHECKING:
    from rallypoint.runtime.participant import Participant
    from rallypoint.runtime.physics_node import PhysicsNode

__all__ = ["conflicts_by_key", "latency_stats", "physics_health"]

LEADER = -1  # the physics' source id of the leader's reference (physics_node.LEADER)


def conflicts_by_key(node: PhysicsNode) -> dict[str, int]:
    """Two different payloads for one stamp of one key (a second sender), per input key
    (relative to the fleet): vehicle i's control, the leader's reference. Lockstep counts
    them in the input's link; realtime in the control switches and the reference mailbox."""
    out: dict[str, int] = {}
    for src, link in node.links.items():
        key = "leader/reference" if src == LEADER else f"vehicle/{src}/control"
        realtime = node.box.counters(src).conflicts + node.control_conflicts.get(src, 0)
        out[key] = link.conflicts + realtime
    return out


def latency_stats(loop_latency_ns: list[int]) -> dict[str, float]:
    """p50/p99/max of sensor-out to control-in, µs (the control-loop latency)."""
    if not loop_latency_ns:
        return {}
    us = sorted(ns / 1e3 for ns in loop_latency_ns)
    return {
        "loop_latency_p50_us": percentile(us, 0.50),
        "loop_latency_p99_us": percentile(us, 0.99),
        "loop_latency_max_us": us[-1],
        "loop_latency_count": len(us),
    }


def physics_health(node: PhysicsNode, stats: LoopStats, part: Participant) -> HealthMsg:
    """The final :class:`HealthMsg` of the physics (vehicle 0)."""
    run = node.run
    s = stats.summary()
    conflicts = conflicts_by_key(node)
    per_key: dict[str, int] = {}
    for key, n in part.rejects_by_key().items():
        name = f"rejected:{key}"[:MAX_EXTRA_KEY]
        per_key[name] = per_key.get(name, 0) + n
    for key, n in conflicts.items():
        if n:
            per_key[f"conflicts:{key}"[:MAX_EXTRA_KEY]] = n
    # The last step reached: lockstep, the last whose sensors went out (a stalled fleet
    # waits for that step's controls); realtime, the last period opened.
    last_step = node._step_now()
    return HealthMsg(
        vehicle=0,
        t=run.steps * run.sample_period,
        k=run.steps,
        period_p50=finite_or_zero(s["period"]["p50_ms"]) / 1e3,
        period_p99=finite_or_zero(s["period"]["p99_ms"]) / 1e3,
        period_max=finite_or_zero(s["period"]["max_ms"]) / 1e3,
        late_steps=stats.deadline_misses,
        missed_inputs=node.missed_inputs,
        links=(),
        rejects=part.rejects.total,
        extra={
            "final": 1,
            "late_controls": node.late_controls,
            "vehicles_lost": len(node.lost),
            "controls_from_lost": node.controls_from_lost,
            **{f"lost_since:{i}": k for i, k in node.lost.items()},
            "resent": part.resent,
            "handler_errors": part.handler_errors,
            "conflicts": sum(conflicts.values()),
            "last_step": max(last_step, 0),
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
            **per_key,
        },
    )
