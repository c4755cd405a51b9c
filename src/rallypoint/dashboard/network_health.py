"""The fleet's network health as the dashboard shows it: per link, per vehicle, physics.

Built from the health messages the vehicles and the physics publish, and from the lateness
of the estimates: loss and message age per directed link, deadline jitter and misses per
vehicle, estimate latency, the physics' late steps. A link's loss is
:func:`~rallypoint.runtime.mailbox.link_loss` of the receiver's ``LinkHealth`` counters,
the function and counters ``summary.json["links"][...]["loss"]`` comes from: over the whole
run so far (its last value is the summary's), and over the last health interval.
:meth:`NetworkHealth.log` writes them as series, :meth:`NetworkHealth.color_links` colours
the graph's edges by the worse direction of each.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from rallypoint.dashboard import layout
from rallypoint.dashboard.layout import LayoutFacts
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.mailbox import link_loss
from rallypoint.runtime.vehicle_node import HEALTH_EVERY_S
from rallypoint.wire.messages import DecodeError, HealthMsg

__all__ = ["NetworkHealth"]


class NetworkHealth:
    """Network state, one slot per directed link (``facts.links``) / vehicle."""

    def __init__(self, facts: LayoutFacts, run: RunInfo) -> None:
        self.facts = facts
        self.run = run
        self.n = run.n
        self._link_index = {link: m for m, link in enumerate(facts.links)}
        nl = len(self._link_index)
        self.loss = np.full(nl, np.nan)  # since the start of the run
        self.loss_recent = np.full(nl, np.nan)  # since the receiver's previous health
        self.age50 = np.full(nl, np.nan)
        self.age99 = np.full(nl, np.nan)
        self._link_prev: dict[int, tuple[int, int]] = {}
        self.jitter = np.full(self.n, np.nan)
        self.misses = np.full(self.n, np.nan)
        self._latency: list[list[float]] = [[] for _ in range(self.n)]
        self._physics_misses: float | None = None
        # One row per health period of simulated time (the newest state in it), at the
        # step it was reported: a lockstep run's reports arrive in bursts faster than the
        # flushes, and one row per flush would keep only the last of each burst.
        self._every = max(1, round(HEALTH_EVERY_S / run.sample_period))
        self._rows: dict[int, tuple[int, list[NDArray[np.float64]]]] = {}

    def on_health(self, msg: HealthMsg, *, physics: bool) -> None:
        """Take in a vehicle's (or the physics') health; ``DecodeError`` if not of this fleet."""
        if physics:
            self._physics_misses = float(msg.late_steps)
            self._keep(msg.k)
            return
        i = msg.vehicle
        if not 1 <= i <= self.n:
            raise DecodeError(f"HealthMsg.vehicle: {i} is not a vehicle of this fleet")
        for link in msg.links:
            m = self._link_index.get((link.peer, i))
            if m is None:
                continue
            self.loss[m] = _nan_if_none(link_loss(link.received, link.lost))
            prev_rx, prev_lost = self._link_prev.get(m, (0, 0))
            # A stamp counted lost last time may have arrived since (late): lost can shrink.
            d_lost = max(link.lost - prev_lost, 0)
            recent = link_loss(max(link.received - prev_rx, 0), d_lost)
            if recent is not None:
                self.loss_recent[m] = recent
            self._link_prev[m] = (link.received, link.lost)
            self.age50[m] = link.age_p50 * 1e3
            self.age99[m] = link.age_p99 * 1e3
        self.jitter[i - 1] = float(msg.extra.get("lateness_p99_ms", 0.0))
        self.misses[i - 1] = float(msg.late_steps)
        self._keep(msg.k)

    def _keep(self, k: int) -> None:
        bucket = k // self._every
        newest = max(k, self._rows[bucket][0]) if bucket in self._rows else k
        arrays = [self.loss, self.loss_recent, self.age50, self.age99, self.jitter, self.misses]
        phys = np.array([math.nan if self._physics_misses is None else self._physics_misses])
        self._rows[bucket] = (newest, [a.copy() for a in arrays] + [phys])

    def latency(self, vehicle: int, seconds: float) -> None:
        """One estimate of ``vehicle`` (1-based) arrived ``seconds`` after its step's deadline."""
        self._latency[vehicle - 1].append(seconds)

    def link_level(self, m: int) -> int:
        """0 unknown, 1 good, 2 degraded, 3 bad (by the recent loss: the link as it is now)."""
        loss, age = self.loss_recent[m], self.age99[m]
        if math.isnan(loss) and math.isnan(age):
            return 0
        period_ms = self.run.sample_period / self.run.time_scale * 1e3
        if (loss == loss and loss >= 0.2) or (age == age and age > 5 * period_ms):
            return 3
        if (loss == loss and loss >= 0.02) or (age == age and age > 2 * period_ms):
            return 2
        return 1

    def color_links(self, lg: DashboardLogger, lost: set[int]) -> None:
        """Colour every edge of the graph; an edge to a ``lost`` vehicle is bad."""
        palette = [layout.UNKNOWN, layout.GOOD, layout.WARN, layout.BAD]
        for e, (i, j) in enumerate(self.facts.edges):
            if i in lost or j in lost:
                level = 3
            else:
                level = max(
                    self.link_level(self._link_index[(i, j)]),
                    self.link_level(self._link_index[(j, i)]),
                )
            lg.link_colors[e] = palette[level]

    def log(self, lg: DashboardLogger, k: int) -> None:
        """Write the latency at step k, and the health rows kept since, at their steps."""
        if any(self._latency[j] for j in range(self.n)):
            lat = np.array([np.mean(v) * 1e3 if v else np.nan for v in self._latency])
            lg.series(layout.LATENCY, k, lat)
            self._latency = [[] for _ in range(self.n)]
        rows, self._rows = self._rows, {}
        for _, (at, (loss, recent, a50, a99, jitter, misses, phys)) in sorted(rows.items()):
            if len(loss):
                lg.series(layout.LINK_LOSS, at, loss)
                lg.series(layout.LINK_LOSS_RECENT, at, recent)
                lg.series(layout.LINK_AGE_P50, at, a50)
                lg.series(layout.LINK_AGE_P99, at, a99)
            lg.series(layout.JITTER, at, jitter)
            lg.series(layout.DEADLINE_MISSES, at, misses)
            if self._physics_misses is not None:
                lg.series(layout.PHYSICS_MISSES, at, phys)


def _nan_if_none(value: float | None) -> float:
    return math.nan if value is None else value
