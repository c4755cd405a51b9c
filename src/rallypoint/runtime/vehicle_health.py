"""A vehicle's health report: loop timing, per-link counters, rejects and conflicts per key,
memory.

Built from a :class:`~rallypoint.runtime.vehicle_node.VehicleNode`'s state with its lock
held, periodically (the recent past) and once at the end (the whole run).
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Iterable
from typing import TYPE_CHECKING

from rallypoint.runtime.clock import (
    LoopStats,
    finite_or_zero,
    percentile,
    process_usage,
    sorted_tail,
)
from rallypoint.wire.messages import MAX_EXTRA_KEY, HealthMsg, LinkHealth

if TYPE_CHECKING:
    from rallypoint.runtime.vehicle_node import VehicleNode

__all__ = ["HEALTH_WINDOW", "SENSOR", "source_key", "vehicle_health"]

SENSOR = 0  # the mailbox's source id of the sensor (vehicle_node.SENSOR)
LEADER = -1  # the mailbox's source id of the leader's reference (vehicle_node.LEADER)
HEALTH_WINDOW = 250  # steps the periodic health percentiles cover


def source_key(vehicle: int, source: int) -> str:
    """The key (relative to the fleet, as ``rejected:<key>`` names it) that input ``source``
    of ``vehicle`` arrives on: its sensor, neighbour j's estimate, the leader's reference."""
    if source == SENSOR:
        return f"vehicle/{vehicle}/sensor"
    if source == LEADER:
        return "leader/reference"
    return f"vehicle/{source}/estimate"


def _pct(values: deque[float], q: float, recent: int | None = None) -> float:
    """Percentile q (0–100) of the last ``recent`` values (all if None); 0 if none."""
    return percentile(sorted_tail(values, recent), q / 100.0) if values else 0.0


def _window(ages: Iterable[deque[float]], recent: int | None) -> int:
    """How many entries the age percentiles cover: the longest deque's, up to ``recent``."""
    covered = max((len(a) for a in ages), default=0)
    return covered if recent is None else min(covered, recent)


def vehicle_health(self: VehicleNode, *, final: bool) -> HealthMsg:
    """Loop timing and per-link counters (lock held)."""
    stats = self.stats or LoopStats(None)
    k = self.next_k or 0
    # Periodic reports cover the recent past; the final one the whole run.
    recent = None if final else HEALTH_WINDOW
    s = stats.summary(recent)
    links = []
    for j, _ in self.neighbours:
        c = self.box.counters(j)
        links.append(
            LinkHealth(
                peer=j,
                received=c.arrived,
                lost=c.lost,
                late=c.late,
                age_p50=_pct(self.ages[j], 50, recent),
                age_p99=_pct(self.ages[j], 99, recent),
            )
        )
    sc = self.box.counters(SENSOR)
    # Two different payloads for one stamp of one key (a second sender): per input key.
    # Realtime counts them in the mailbox, lockstep in the input's link.
    conflicts = {
        source_key(self.spec.id, src): self.box.counters(src).conflicts
        + (self.links[src].conflicts if src in self.links else 0)
        for src in self.sources
    }
    rejects = self._part.rejects.total if self._part is not None else 0
    extra: dict[str, float | int] = {
        "final": int(final),
        "deadline_misses": stats.deadline_misses,
        "stale_steps": self.stale_steps,
        "work_p50_ms": finite_or_zero(s["work"]["p50_ms"]),
        "work_p99_ms": finite_or_zero(s["work"]["p99_ms"]),
        "work_max_ms": finite_or_zero(s["work"]["max_ms"]),
        "lateness_p50_ms": finite_or_zero(s["lateness"]["p50_ms"]),
        "lateness_p99_ms": finite_or_zero(s["lateness"]["p99_ms"]),
        "lateness_max_ms": finite_or_zero(s["lateness"]["max_ms"]),
        "sensor_received": sc.received,
        "sensor_missing": sc.missing,
        "sensor_age_p50_ms": _pct(self.ages[SENSOR], 50, recent) * 1e3,
        "sensor_age_p99_ms": _pct(self.ages[SENSOR], 99, recent) * 1e3,
        # the most recent uses of an input the age percentiles above cover (bounded deques)
        "window_steps": _window(self.ages.values(), recent),
        **self.seat.counters(),
        "resent": self._part.resent if self._part is not None else 0,
        "handler_errors": self._part.handler_errors if self._part is not None else 0,
        "conflicts": sum(conflicts.values()),
        "skipped_steps": self.skipped_steps,
        "first_step": self.first_step,
        **{f"dropped_since:{j}": k for j, k in self.dropped.items()},
        "numpy_loaded": int("numpy" in sys.modules),  # issue 14: a vehicle never loads it
        **process_usage(memory=final),
    }
    for key, n in (self._part.rejects_by_key() if self._part is not None else {}).items():
        name = f"rejected:{key}"[:MAX_EXTRA_KEY]
        extra[name] = int(extra.get(name, 0)) + n
    for key, n in conflicts.items():
        if n:
            extra[f"conflicts:{key}"[:MAX_EXTRA_KEY]] = n
    for src, imp in self.imp.items():
        name = "sensor" if src == SENSOR else f"{src}->{self.spec.id}"
        for key, val in imp.counters.as_dict().items():
            extra[f"imp:{name}:{key}"] = val
    return HealthMsg(
        vehicle=self.spec.id,
        t=k * self.run.sample_period,
        k=k,
        period_p50=finite_or_zero(s["period"]["p50_ms"]) / 1e3,
        period_p99=finite_or_zero(s["period"]["p99_ms"]) / 1e3,
        period_max=finite_or_zero(s["period"]["max_ms"]) / 1e3,
        late_steps=stats.deadline_misses,
        missed_inputs=self.missed_inputs,
        links=tuple(links),
        rejects=rejects,
        extra=extra,
    )
