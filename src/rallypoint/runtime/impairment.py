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
    """A seed for one link's stream, independent across links and streams.

    ``numpy.random.SeedSequence([run_seed, stream, src, dst]).generate_state(1, uint64)``,
    computed in plain Python (:func:`seed_sequence_state`) so a vehicle never imports numpy;
    tests/test_impairment.py checks it equals numpy's for random entropy.
    """
    return seed_sequence_state([run_seed, STREAMS[stream], src, dst])


_M32 = 0xFFFFFFFF
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_POOL = 4


def seed_sequence_state(entropy: list[int]) -> int:
    """The first uint64 word of numpy's ``SeedSequence(entropy).generate_state(1, uint64)``
    (numpy's algorithm: O'Neill's seed_seq hash mixing, pool of 4 words, no spawn key),
    for non-negative int entropy."""
    words: list[int] = []
    for n in entropy:
        if n < 0:
            raise ValueError(f"entropy must be >= 0, got {n}")
        words.append(n & _M32)
        n >>= 32
        while n:
            words.append(n & _M32)
            n >>= 32
    mult = [_INIT_A]

    def hashmix(value: int) -> int:
        value ^= mult[0]
        mult[0] = (mult[0] * _MULT_A) & _M32
        value = (value * mult[0]) & _M32
        return value ^ (value >> 16)

    def mix(x: int, y: int) -> int:
        r = (_MIX_L * x - _MIX_R * y) & _M32
        return r ^ (r >> 16)

    pool = [hashmix(words[i] if i < len(words) else 0) for i in range(_POOL)]
    for i_src in range(_POOL):
        for i_dst in range(_POOL):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    for i_src in range(_POOL, len(words)):
        for i_dst in range(_POOL):
            pool[i_dst] = mix(pool[i_dst], hashmix(words[i_src]))
    h = _INIT_B
    out = []
    for i in range(2):  # two uint32 words, little-endian, make the uint64
        v = pool[i % _POOL] ^ h
        h = (h * _MULT_B) & _M32
        v = (v * h) & _M32
        out.append(v ^ (v >> 16))
    return out[0] | (out[1] << 32)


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
