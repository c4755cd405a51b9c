"""Where a link's faults come from: its seeded stream, its burst chain, its delay in periods.

The pure part of the receiver-side impairment (docs/runtime.md, "Network impairment"),
shared by the runtime's :class:`rallypoint.runtime.impairment.FaultInjector`, which draws a
link's faults message by message, and by :mod:`rallypoint.model.stop_distribution`, which
draws the same faults for hundreds of runs at once: one definition of the seeds, of the
Gilbert–Elliott chain's probabilities and of a delay as whole periods, so the two cannot
drift apart. Standard library only (a vehicle process imports it, never numpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rallypoint.model.link_faults import LinkFaults

__all__ = [
    "STREAMS",
    "LinkParams",
    "gilbert_elliott",
    "link_seed",
    "periods",
    "seed_sequence_state",
]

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


def gilbert_elliott(loss: float, burst_length: float) -> tuple[float, float, bool]:
    """``(P(G→B), P(B→G), bursty)`` of a link's loss chain.

    Gilbert–Elliott with a lossless good state and an all-loss bad state: mean burst =
    1 / P(B→G), stationary loss = P(G→B) / (P(G→B) + P(B→G)). ``bursty`` is False for a
    mean burst of at most one message (or no loss): the loss is then Bernoulli(``loss``).
    """
    p, burst = loss, max(1.0, burst_length)
    p_bg = 1.0 / burst
    p_gb = p * p_bg / (1.0 - p) if p < 1.0 else 1.0
    return p_gb, p_bg, burst > 1.0 and p > 0.0


def periods(delay_s: float, sample_period: float) -> int:
    """A delay as a whole number of periods (lockstep): the next step boundary at or after it.

    A small tolerance keeps exact multiples (e.g. 30 ms at 10 ms) at their value.
    """
    return max(0, math.ceil(delay_s / sample_period - 1e-9))
