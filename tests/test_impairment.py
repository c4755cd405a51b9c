"""The impairment model on its own (no network): every fault happens at the configured rate.

Bounds: a measured rate over n draws must lie within 5 binomial standard deviations of the
configured p (false-failure odds ~6e-7 per check); a mean delay within 5 standard errors.
"""

from __future__ import annotations

import math
import statistics

import pytest

from rallypoint.runtime.impairment import FaultInjector, LinkParams, link_seed, periods

N = 20_000


def _within(measured: float, p: float, n: int) -> bool:
    return abs(measured - p) <= 5 * math.sqrt(p * (1 - p) / n) + 1e-12


@pytest.mark.parametrize("loss", [0.0, 0.1, 0.3, 0.5])
def test_bernoulli_loss_rate(loss: float) -> None:
    imp = FaultInjector(LinkParams(loss=loss), seed=1, reorder_extra=0.01)
    kept = sum(bool(imp.decide(k * 0.01)) for k in range(N))
    c = imp.counters.as_dict()
    assert c["sent"] == N and c["dropped"] == N - kept
    assert _within(c["measured_loss"], loss, N)
    if loss == 0.0:
        assert c["dropped"] == 0


@pytest.mark.parametrize(("loss", "burst"), [(0.2, 4.0), (0.3, 8.0)])
def test_gilbert_elliott_mean_loss_and_burst_length(loss: float, burst: float) -> None:
    imp = FaultInjector(LinkParams(loss=loss, burst_length=burst), seed=2, reorder_extra=0.01)
    for k in range(100_000):
        imp.decide(k * 0.01)
    c = imp.counters.as_dict()
    # Bursts make draws correlated: allow the effective sample size n / (2·burst).
    assert _within(c["measured_loss"], loss, int(100_000 / (2 * burst)))
    assert c["mean_burst_length"] == pytest.approx(burst, rel=0.1)


@pytest.mark.parametrize("dist", ["uniform", "normal", "exponential"])
def test_delay_and_jitter(dist: str) -> None:
    prm = LinkParams(delay=0.03, jitter=0.01, jitter_distribution=dist)
    imp = FaultInjector(prm, seed=3, reorder_extra=0.01)
    delays = [imp.decide(k * 0.01)[0] for k in range(N)]
    assert min(delays) >= 0.0
    mean = {"uniform": 0.03, "normal": 0.03, "exponential": 0.04}[dist]
    sd = {"uniform": 0.01 / math.sqrt(3), "normal": 0.01, "exponential": 0.01}[dist]
    assert statistics.fmean(delays) == pytest.approx(mean, abs=5 * sd / math.sqrt(N))
    assert imp.counters.delayed == sum(d > 0 for d in delays)


def test_duplication_reordering_and_outage() -> None:
    prm = LinkParams(duplicate=0.1, reorder=0.2, outages=((1.0, 3.0),))
    imp = FaultInjector(prm, seed=4, reorder_extra=0.01)
    out = [imp.decide(k * 0.01) for k in range(1000)]  # t = 0 .. 9.99 s
    assert all(out[k] == [] for k in range(100, 300))  # down from 1 s to 3 s
    c = imp.counters
    assert c.outage_dropped == 200 and c.dropped == 200
    assert _within(c.duplicated / c.delivered, 0.1, c.delivered)
    assert _within(c.reordered / c.delivered, 0.2, c.delivered)
    assert sum(len(o) == 2 for o in out) == c.duplicated


def test_seeds_make_patterns_reproducible_and_distinct() -> None:
    def pattern(seed: int) -> list[bool]:
        imp = FaultInjector(LinkParams(loss=0.3), seed=seed, reorder_extra=0.01)
        return [bool(imp.decide(k * 0.01)) for k in range(500)]

    s1, s2 = link_seed(7, "estimate", 1, 2), link_seed(7, "estimate", 2, 1)
    assert pattern(s1) == pattern(s1)
    assert pattern(s1) != pattern(s2)  # each direction has its own stream
    assert link_seed(7, "estimate", 1, 2) != link_seed(8, "estimate", 1, 2)


def test_delay_in_whole_periods() -> None:
    assert periods(0.0, 0.01) == 0
    assert periods(0.03, 0.01) == 3  # exact multiples stay
    assert periods(0.031, 0.01) == 4  # otherwise the next step boundary
