"""The runtime's link faults for many lockstep runs at once, draw for draw.

A receiver's :class:`rallypoint.runtime.impairment.FaultInjector` decides each message of a
link from a ``random.Random`` seeded with :func:`~rallypoint.model.fault_streams.link_seed`
(run seed, stream, src, dst). This module makes the same decisions for every (run seed,
link) at once, for :mod:`rallypoint.model.stop_distribution`:

- the generator: CPython's ``random.seed(n)`` is MT19937's ``init_by_array`` on n's 32-bit
  words, and ``random()`` its 53-bit double; numpy's legacy ``RandomState.seed`` given the same
  words as a list is the same generator with the same doubles (tests/test_stop_distribution.py
  holds them equal), so a stream's draws come out as one numpy array;
- the order: per stamp 0, 1, … in stamp order (lockstep, ``runtime/lockstep_link.py``), the
  loss draw (Bernoulli, or the Gilbert–Elliott chain: :func:`gilbert_elliott`), then for a
  delivered message the jitter (uniform ``a + (b − a)·u``, exponential ``−log(1 − u)/λ``,
  normal by ``random.gauss``, which keeps its second value for the next call), reorder
  (+ one period), duplicate; nothing in an outage (``a ≤ k·T_s < b``);
- the outcome: per stamp a delay in whole periods (:func:`periods`), −1 if lost. A duplicate
  copy is the same stamp again, which the mailbox ignores, so only its draw matters.

:func:`link_delays` is that, vectorised over streams (one pass over the stamps when a message
can take more than its loss draw); :func:`releases` turns delays into what a receiver can use
at each step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.fault_streams import STREAMS, gilbert_elliott, link_seed, periods
from rallypoint.model.link_faults import LinkFaults

__all__ = [
    "FaultTable",
    "Streams",
    "draws_per_message",
    "fault_table",
    "link_arrivals",
    "link_delays",
    "link_seeds",
    "may_be_late",
    "outages_of",
    "releases",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Int16Array = NDArray[np.int16]
U64Array = NDArray[np.uint64]

#: what one sub-batch of general fault draws may take (bytes of uniform doubles)
POOL_BYTES = 64 * 2**20
_TWOPI = 2.0 * math.pi
_LONGEST = int(np.iinfo(np.int16).max) - 1


def outages_of(p: LinkFaults) -> tuple[tuple[float, float], ...]:
    """A link's scripted outages (a :class:`~rallypoint.model.fault_streams.LinkParams`
    carries them; a plain :class:`LinkFaults` has none)."""
    return tuple(getattr(p, "outages", ()))


# ----------------------------------------------------------------------- seeds

_M32 = np.uint64(0xFFFFFFFF)
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)


def _hash_constants(calls: int) -> list[tuple[np.uint64, np.uint64]]:
    """seed_seq's hashmix multipliers (before, after) per call: they do not depend on the
    values hashed."""
    out, mult = [], _INIT_A
    for _ in range(calls):
        nxt = (mult * _MULT_A) & 0xFFFFFFFF
        out.append((np.uint64(mult), np.uint64(nxt)))
        mult = nxt
    return out


_HASH = _hash_constants(16)


def _seed_sequence_4(words: list[U64Array]) -> U64Array:
    """:func:`~rallypoint.model.fault_streams.seed_sequence_state` for entropy of exactly
    four 32-bit words, vectorised (uint64 arithmetic, masked to 32 bits)."""
    calls = iter(_HASH)

    def hashmix(value: U64Array) -> U64Array:
        before, after = next(calls)
        v = ((value ^ before) * after) & _M32
        return np.asarray(v ^ (v >> np.uint64(16)), dtype=np.uint64)

    def mix(x: U64Array, y: U64Array) -> U64Array:
        r = (_MIX_L * x - _MIX_R * y) & _M32
        return np.asarray(r ^ (r >> np.uint64(16)), dtype=np.uint64)

    pool = [hashmix(w) for w in words]
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    h = _INIT_B
    out = []
    for i in range(2):
        v = pool[i] ^ np.uint64(h)
        h = (h * _MULT_B) & 0xFFFFFFFF
        v = (v * np.uint64(h)) & _M32
        out.append(v ^ (v >> np.uint64(16)))
    return np.asarray(out[0] | (out[1] << np.uint64(32)), dtype=np.uint64)


def link_seeds(run_seeds: Sequence[int], stream: str, src: int, dst: int) -> list[int]:
    """:func:`link_seed` of one link for every run seed (vectorised when every run seed is
    below 2**32, the usual case)."""
    if not run_seeds:
        return []
    if max(run_seeds) > 0xFFFFFFFF or min(run_seeds) < 0:
        return [link_seed(r, stream, src, dst) for r in run_seeds]
    n = len(run_seeds)
    words = [
        np.asarray(run_seeds, dtype=np.uint64),
        np.full(n, STREAMS[stream], dtype=np.uint64),
        np.full(n, src, dtype=np.uint64),
        np.full(n, dst, dtype=np.uint64),
    ]
    return [int(s) for s in _seed_sequence_4(words)]


def _key(seed: int) -> list[int]:
    """CPython's ``random.seed(n)`` key: n's 32-bit words, least significant first."""
    words = [seed & 0xFFFFFFFF]
    seed >>= 32
    while seed:
        words.append(seed & 0xFFFFFFFF)
        seed >>= 32
    return words


class Streams:
    """Uniform doubles of many links' streams, each the ``random.Random(seed)`` a receiver's
    injector draws from (one reused numpy generator, reseeded per stream)."""

    def __init__(self) -> None:
        self._rs = np.random.RandomState(0)

    def draws(self, seed: int, count: int) -> FloatArray:
        """The first ``count`` values ``random.Random(seed).random()`` returns."""
        self._rs.seed(_key(seed))  # a list: init_by_array, as CPython seeds from an int
        return np.asarray(self._rs.random_sample(count), dtype=np.float64)


# ----------------------------------------------------------------------- one link's delays


def draws_per_message(p: LinkFaults) -> tuple[bool, int]:
    """(whether every message takes a loss draw, the most further draws a delivered message
    takes: jitter 1 — normal 2 —, reorder 1, duplicate 1)."""
    _, _, bursty = gilbert_elliott(p.loss, p.burst_length)
    jit = 0 if p.jitter <= 0.0 else (2 if p.jitter_distribution == "normal" else 1)
    return bursty or p.loss > 0.0, jit + (1 if p.reorder else 0) + (1 if p.duplicate else 0)


def _up(p: LinkFaults, steps: int, ts: float) -> BoolArray:
    """Stamps not in an outage (``FaultInjector.decide``: ``a <= k·T_s < b``)."""
    t = np.arange(steps, dtype=np.float64) * ts
    up = np.ones(steps, dtype=bool)
    for a, b in outages_of(p):
        up &= ~((a <= t) & (t < b))
    return up


def _bernoulli_kept(
    p: LinkFaults, up: BoolArray, seeds: Sequence[int], streams: Streams
) -> BoolArray:
    """(streams, steps): which stamps arrive, under independent loss (one draw per message
    when loss > 0, none otherwise; none, and nothing arrives, in an outage)."""
    n_up = int(up.sum())
    if p.loss <= 0.0:
        return np.asarray(np.broadcast_to(up, (len(seeds), up.size)).copy())
    out = np.zeros((len(seeds), up.size), dtype=bool)
    every = n_up == up.size
    for b, seed in enumerate(seeds):
        kept = streams.draws(seed, n_up) >= p.loss  # lost iff random() < loss
        if every:
            out[b] = kept
        else:
            out[b, up] = kept
    return out


def _bernoulli(
    p: LinkFaults, up: BoolArray, seeds: Sequence[int], streams: Streams, ts: float
) -> Int16Array:
    """Independent loss and a fixed delay: one draw per message when loss > 0, else none."""
    fixed = np.int16(min(periods(max(0.0, p.delay + 0.0), ts), _LONGEST))
    return np.where(_bernoulli_kept(p, up, seeds, streams), fixed, np.int16(-1)).astype(np.int16)


def _general(
    p: LinkFaults, up: BoolArray, seeds: Sequence[int], streams: Streams, ts: float
) -> Int16Array:
    """Every fault, stamp by stamp, vectorised over the streams (``FaultInjector.decide``)."""
    loss_draw, extra = draws_per_message(p)
    width = int(up.sum()) * ((1 if loss_draw else 0) + extra) + 2  # + 2: reads never used
    chunk = max(1, POOL_BYTES // (8 * width))
    out = np.full((len(seeds), up.size), -1, dtype=np.int16)
    p_gb, p_bg, bursty = gilbert_elliott(p.loss, p.burst_length)
    j, dist, delay = p.jitter, p.jitter_distribution, float(p.delay)
    stamps = np.flatnonzero(up)
    for c0 in range(0, len(seeds), chunk):
        part = seeds[c0 : c0 + chunk]
        b = len(part)
        pool = np.empty((b, width))
        for r, seed in enumerate(part):
            pool[r] = streams.draws(seed, width)
        rows = np.arange(b)
        ptr = np.zeros(b, dtype=np.int64)
        bad = np.zeros(b, dtype=bool)
        g_have = np.zeros(b, dtype=bool)
        g_next = np.zeros(b)
        block = out[c0 : c0 + b]
        for s in stamps:
            deliv = np.ones(b, dtype=bool)
            if loss_draw:
                u = pool[rows, ptr]
                ptr += 1
                if bursty:  # the chain: stay bad unless u < P(B→G); turn bad if u < P(G→B)
                    bad = np.where(bad, u >= p_bg, u < p_gb)
                    deliv = ~bad
                else:
                    deliv = ~(u < p.loss)
            d = np.full(b, delay + 0.0)
            if j > 0.0:
                if dist == "normal":  # random.gauss: two draws, the second value kept
                    need = deliv & ~g_have
                    x2pi = pool[rows, ptr] * _TWOPI
                    g2rad = np.sqrt(-2.0 * np.log(1.0 - pool[rows, ptr + 1]))
                    z = np.where(g_have, g_next, np.cos(x2pi) * g2rad)
                    g_next = np.where(need, np.sin(x2pi) * g2rad, g_next)
                    g_have = np.where(deliv, ~g_have, g_have)
                    ptr += 2 * need
                    d = delay + (0.0 + z * j)
                else:
                    u = pool[rows, ptr]
                    ptr += deliv
                    if dist == "exponential":
                        d = delay + (-np.log(1.0 - u) / (1.0 / j))
                    else:
                        d = delay + (-j + (j - -j) * u)
            d = np.maximum(0.0, d)
            if p.reorder:  # held back one period so that the next message overtakes it
                u = pool[rows, ptr]
                ptr += deliv
                d = np.where(u < p.reorder, d + ts, d)
            if p.duplicate:
                ptr += deliv  # the second copy's draw; the copy itself changes nothing
            whole = np.maximum(0.0, np.ceil(d / ts - 1e-9))
            if deliv.any() and whole[deliv].max() > _LONGEST:
                raise ValueError(
                    f"a delay of {whole[deliv].max():.0f} periods: too long to simulate"
                )
            block[:, s] = np.where(deliv, whole, -1.0).astype(np.int16)
    return out


def link_delays(
    p: LinkFaults, steps: int, sample_period: float, seeds: Sequence[int], streams: Streams
) -> Int16Array:
    """(len(seeds), steps): the delay in whole periods of stamps 0 … steps − 1 on a link with
    faults ``p`` drawing from ``random.Random(seed)`` per row, −1 where lost (or in an
    outage) — what ``FaultInjector(p, seed, reorder_extra=T_s).decide`` gives in lockstep."""
    up = _up(p, steps, sample_period)
    _, extra = draws_per_message(p)
    if extra == 0 and not gilbert_elliott(p.loss, p.burst_length)[2]:
        return _bernoulli(p, up, seeds, streams, sample_period)
    return _general(p, up, seeds, streams, sample_period)


def link_arrivals(
    p: LinkFaults, steps: int, sample_period: float, seeds: Sequence[int], streams: Streams
) -> BoolArray:
    """(len(seeds), steps): whether each stamp arrives at all, for a link none of whose
    messages can be late (:func:`may_be_late` false): ``link_delays(...) >= 0``, without the
    delays in between for independent loss."""
    up = _up(p, steps, sample_period)
    _, extra = draws_per_message(p)
    if extra == 0 and not gilbert_elliott(p.loss, p.burst_length)[2]:
        return _bernoulli_kept(p, up, seeds, streams)
    return np.asarray(_general(p, up, seeds, streams, sample_period) >= 0)


# ----------------------------------------------------------------------- releases


def releases(delays: Int16Array, floor: int = 0) -> Int16Array:
    """Per step k (axis 0): the age k − s of the newest stamp s that becomes usable at k, −1
    if none; stamp s becomes usable at s + max(delay_s, floor) (floor 0: when it arrives;
    floor L: the aligned policy's stamps ≤ k − L)."""
    ages = delays if floor == 0 else np.where(delays >= 0, np.maximum(delays, floor), -1)
    ages = ages.astype(np.int16, copy=False)
    steps = ages.shape[0]
    top = int(ages.max(initial=-1))
    if top <= 0:
        return ages  # nothing late: a stamp is usable at its own step or never
    out = np.full(ages.shape, -1, dtype=np.int16)
    for d in range(min(top, steps - 1) + 1):  # ascending: the smallest age is the newest
        hit = ages[: steps - d] == d
        if hit.any():
            tgt = out[d:]
            np.copyto(tgt, np.int16(d), where=hit & (tgt < 0))
    return out


def may_be_late(p: LinkFaults) -> bool:
    """Whether a message of this link can arrive after its own step (a delay, jitter or
    reordering configured)."""
    return p.delay > 0.0 or p.jitter > 0.0 or p.reorder > 0.0


@dataclass
class FaultTable:
    """One kind of link over a batch of run seeds.

    Either ``delivered``, when no message can be late: stamp k usable at step k or never,
    bits packed along the steps, (⌈steps/8⌉, links, seeds) (:meth:`arrived`);
    or ``rel``, (steps, links, seeds): the age of the newest stamp usable from step k, −1 if
    none, and ``lagged`` the same for the aligned policy's stamps ≤ k − L (None without
    it). ``depth``: how many stamps of the senders' values a receiver may reach back.
    """

    seeds: int
    depth: int
    delivered: NDArray[np.uint8] | None = None
    rel: Int16Array | None = None
    lagged: Int16Array | None = None

    def arrived(self, k: int) -> BoolArray:
        """(links, seeds): whether stamp k is usable at step k (``delivered`` tables)."""
        assert self.delivered is not None
        return np.asarray(self.delivered[k >> 3] & np.uint8(0x80 >> (k & 7)) != 0)


#: bytes of one chunk of a group's (streams, steps) delays while a table is built
_CHUNK_BYTES = 64 * 2**20


def fault_table(
    links: Sequence[tuple[int, tuple[str, int, int], LinkFaults]],
    width: int,
    run_seeds: Sequence[int],
    steps: int,
    sample_period: float,
    streams: Streams,
    lag: int | None = None,
) -> FaultTable:
    """The releases of ``width`` links of one kind, the impaired ones given as (column, the
    runtime's seeding triple (stream, src, dst), faults), for every run seed."""
    s_n = len(run_seeds)
    late = bool(lag) or any(may_be_late(p) for _, _, p in links)
    if late:
        delays = np.zeros((steps, width, s_n), dtype=np.int16)
    else:
        packed = np.full(((steps + 7) // 8, width, s_n), 0xFF, dtype=np.uint8)
    # Links with the same faults and outages are drawn together: one vectorised pass (in
    # chunks of links, to bound the memory of the (streams, steps) delays).
    groups: dict[tuple[object, ...], list[tuple[int, tuple[str, int, int], LinkFaults]]] = {}
    for col, key, p in links:
        groups.setdefault((*p.faults().values(), outages_of(p)), []).append((col, key, p))
    per_chunk = max(1, _CHUNK_BYTES // max(1, 8 * s_n * steps))  # the draws: doubles
    for members in groups.values():
        for c0 in range(0, len(members), per_chunk):
            part = members[c0 : c0 + per_chunk]
            seeds = [
                s for _, (kind, src, dst), _ in part for s in link_seeds(run_seeds, kind, src, dst)
            ]
            cols = [col for col, _, _ in part]
            if late:
                got = link_delays(part[0][2], steps, sample_period, seeds, streams)
                delays[:, cols, :] = got.reshape(len(part), s_n, steps).transpose(2, 0, 1)
            else:
                kept = link_arrivals(part[0][2], steps, sample_period, seeds, streams)
                bits = np.packbits(kept, axis=1)  # (streams, ⌈steps/8⌉), stamp 0 the top bit
                packed[:, cols, :] = bits.reshape(len(part), s_n, -1).transpose(2, 0, 1)
    if not late:
        return FaultTable(seeds=s_n, depth=1, delivered=packed)
    return FaultTable(
        seeds=s_n,
        depth=max(int(delays.max(initial=0)), lag or 0) + 1,
        rel=releases(delays),
        lagged=releases(delays, lag) if lag is not None else None,
    )
