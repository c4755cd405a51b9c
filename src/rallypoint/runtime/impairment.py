"""Network impairment at the receiver, per directed link j → i (issue: impairment).

The kernel here has no netem, so the runtime injects faults itself, where a message is
received: loss (Bernoulli, or Gilbert–Elliott bursts given as mean loss + mean burst length),
delay (fixed + jitter: uniform, normal or exponential), duplication, reordering, and
scripted outages. Every link has its own random stream, seeded from the run seed and the
link, so a lockstep run is reproducible bit for bit and a different seed gives a different
fault pattern. Every decision is counted, so a test can check the fault really happened.

The pure part — the seeds, the Gilbert–Elliott chain's probabilities, a delay in whole
periods, :class:`LinkParams` — lives in :mod:`rallypoint.model.fault_streams` (re-exported
here), where the stop-point Monte Carlo (:mod:`rallypoint.model.stop_distribution`) draws the
very same faults for many runs at once.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

from rallypoint.model.fault_streams import (
    STREAMS,
    LinkParams,
    gilbert_elliott,
    link_seed,
    periods,
    seed_sequence_state,
)
from rallypoint.model.link_faults import FAULT_FIELDS, LinkFaults

__all__ = [
    "STREAMS",
    "FaultCounters",
    "FaultInjector",
    "LinkParams",
    "link_seed",
    "params_from_dict",
    "periods",
    "seed_sequence_state",
]


@dataclass
class FaultCounters:
    """What the impairment did to one link."""

    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    outage_dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    delay_sum: float = 0.0
    bursts: int = 0  # completed runs of consecutive losses
    burst_msgs: int = 0  # messages in those runs
    _run: int = field(default=0, repr=False)

    def as_dict(self) -> dict[str, float]:
        """Counts plus measured loss rate, mean applied delay and mean burst length."""
        runs = self.bursts + (1 if self._run else 0)
        msgs = self.burst_msgs + self._run
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "outage_dropped": self.outage_dropped,
            "delayed": self.delayed,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "measured_loss": self.dropped / self.sent if self.sent else 0.0,
            "mean_delay_s": self.delay_sum / self.delivered if self.delivered else 0.0,
            "mean_burst_length": msgs / runs if runs else 0.0,
        }


class FaultInjector:
    """The fault process of one directed link.

    ``decide(t)`` is called once per message in arrival order (stamp order on a reliable
    link) and returns the extra delays, in simulated seconds, of the copies to deliver:
    ``[]`` dropped, ``[d]`` delivered after d, ``[d, d2]`` delivered twice.
    """

    def __init__(self, params: LinkParams, seed: int, reorder_extra: float) -> None:
        self.params = params
        self.rng = random.Random(seed)
        self.reorder_extra = reorder_extra
        self.counters = FaultCounters()
        self._bad = False
        # Gilbert–Elliott with a lossless good state and an all-loss bad state
        # (model/fault_streams.py: the same chain the stop-point Monte Carlo draws).
        self._p_gb, self._p_bg, self._bursty = gilbert_elliott(params.loss, params.burst_length)

    def _lost(self) -> bool:
        if not self._bursty:
            return self.params.loss > 0.0 and self.rng.random() < self.params.loss
        if self._bad:
            self._bad = self.rng.random() >= self._p_bg
        else:
            self._bad = self.rng.random() < self._p_gb
        return self._bad

    def _jitter(self) -> float:
        j = self.params.jitter
        if j <= 0.0:
            return 0.0
        dist = self.params.jitter_distribution
        if dist == "normal":
            return self.rng.gauss(0.0, j)
        if dist == "exponential":
            return self.rng.expovariate(1.0 / j)
        return self.rng.uniform(-j, j)

    def decide(self, t: float) -> list[float]:
        """Fault decision for the next message, stamped at simulated time ``t``."""
        c = self.counters
        c.sent += 1
        prm = self.params
        if any(a <= t < b for a, b in prm.outages):
            c.dropped += 1
            c.outage_dropped += 1
            return []
        if self._lost():
            c.dropped += 1
            c._run += 1
            return []
        if c._run:
            c.bursts += 1
            c.burst_msgs += c._run
            c._run = 0
        d = max(0.0, prm.delay + self._jitter())
        if prm.reorder and self.rng.random() < prm.reorder:
            d += self.reorder_extra  # held back so the next message overtakes it
            c.reordered += 1
        copies = [d]
        if prm.duplicate and self.rng.random() < prm.duplicate:
            copies.append(d + 0.25 * self.reorder_extra)
            c.duplicated += 1
        c.delivered += 1
        if d > 0.0:
            c.delayed += 1
        c.delay_sum += d
        return copies


def params_from_dict(d: dict[str, Any]) -> LinkParams:
    """A LinkParams from its JSON form (briefs)."""
    default = LinkFaults()
    faults = {
        name: type(getattr(default, name))(d.get(name, getattr(default, name)))
        for name in FAULT_FIELDS
    }
    return LinkParams(
        **faults, outages=tuple((float(a), float(b)) for a, b in d.get("outages", ()))
    )
