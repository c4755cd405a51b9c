"""Network impairment at the receiver, per directed link j → i (issue: impairment).

The kernel here has no netem, so the runtime injects faults itself, where a message is
received: loss (Bernoulli, or Gilbert–Elliott bursts given as mean loss + mean burst length),
delay (fixed + jitter: uniform, normal or exponential), duplication, reordering, and
scripted outages. Every link has its own random stream, seeded from the run seed and the
link, so a lockstep run is reproducible bit for bit and a different seed gives a different
fault pattern. Every decision is counted, so a test can check the fault really happened.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rallypoint.model.link_faults import FAULT_FIELDS, LinkFaults

#: Stream ids for seeding: the same link carries independent faults per stream.
STREAMS = {"estimate": 1, "sensor": 2, "control": 3}


@dataclass(frozen=True)
class LinkParams(LinkFaults):
    """What one receiver injects on one input link: the link's :class:`LinkFaults` plus its
    scripted outages ``[start, end)`` (simulated seconds)."""

    outages: tuple[tuple[float, float], ...] = ()

    @property
    def active(self) -> bool:
        """Whether this link is impaired at all."""
        return self.faulty or bool(self.outages)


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


def link_seed(run_seed: int, stream: str, src: int, dst: int) -> int:
    """A seed for one link's stream, independent across links and streams."""
    ss = np.random.SeedSequence([run_seed, STREAMS[stream], src, dst])
    return int(ss.generate_state(1, dtype=np.uint64)[0])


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
        p, burst = params.loss, max(1.0, params.burst_length)
        # Gilbert–Elliott with a lossless good state and an all-loss bad state:
        # mean burst = 1 / P(B→G), stationary loss = P(G→B) / (P(G→B) + P(B→G)).
        self._p_bg = 1.0 / burst
        self._p_gb = p * self._p_bg / (1.0 - p) if p < 1.0 else 1.0
        self._bursty = burst > 1.0 and p > 0.0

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


def periods(delay_s: float, sample_period: float) -> int:
    """A delay as a whole number of periods (lockstep): the next step boundary at or after it.

    A small tolerance keeps exact multiples (e.g. 30 ms at 10 ms) at their value.
    """
    return max(0, math.ceil(delay_s / sample_period - 1e-9))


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
