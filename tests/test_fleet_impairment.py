"""Injected packet loss, delay and jitter on the real fleet (processes over Zenoh).

The same impairment on the one-process host (bursts, outages, the delay margin, ring-10
under loss): tests/test_fleet_impairment_host.py.

Rate bounds: a measured loss over n messages must lie within 5 binomial standard deviations
of the configured p. The fleet verdict ("converged") is stationary consensus — at rest at
one common point — which delays move but do not prevent (docs/algorithm.md §6).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.fleet_run import assert_no_children_left, up
from tests.host_run import host_up

pytestmark = pytest.mark.slow


#: the realtime impairment both hosts run (here over Zenoh, there under virtual time)
REALTIME_IMPAIRMENT = ("--delay", "30ms", "--jitter", "10ms", "--loss", "0.1")


def _binomial_ok(measured: float, p: float, n: float) -> bool:
    return abs(measured - p) <= 5 * math.sqrt(p * (1 - p) / n) + 1e-12


def test_lockstep_loss_and_delay_are_what_was_configured_and_reproducible(
    tmp_path: Path,
) -> None:
    # One real fleet; the same flags on the one-process host give the same run to the bit
    # (the receivers' seeded streams are the run's, not the host's), and another seed another.
    args = (
        "--clock",
        "lockstep",
        "--duration",
        "5",
        "--loss",
        "0.2",
        "--delay",
        "30ms",
        "--no-dashboard",
    )
    a = up(tmp_path / "a", "paper-leaderless", *args, "--seed", "11")
    b = host_up("paper-leaderless", *args, "--seed", "11")
    c = host_up("paper-leaderless", *args, "--seed", "12")
    tot = a.summary["network"]["totals"]
    assert tot["sent"] > 4000
    assert _binomial_ok(tot["measured_loss"], 0.2, tot["sent"])
    assert tot["mean_delay_s"] == pytest.approx(0.03, abs=1e-12)
    for name, link in a.summary["network"]["links"].items():
        assert _binomial_ok(link["measured_loss"], 0.2, link["sent"]), name
        assert link["age_p50_s"] >= 0.03  # nothing younger than the injected delay is used
    # Same seed: the identical run, to the bit; another seed: another fault pattern.
    assert a.summary["network"] == b.summary["network"]
    assert a.summary["final_x"] == b.summary["final_x"]
    np.testing.assert_array_equal(a.truth()["x"], b.truth()["x"])
    assert c.summary["network"]["links"] != a.summary["network"]["links"]
    assert c.summary["final_x"] != a.summary["final_x"]
    assert a.summary["died"] == []
    assert_no_children_left(a.summary)


def test_realtime_delay_jitter_and_loss(tmp_path: Path) -> None:
    # What the wall clock adds: the receivers' delay and jitter timed by real timers, in
    # real processes. 20 simulated s at twice the wall clock; that the run then converges is
    # tested on the one-process host under virtual time (test_fleet_impairment_host.py).
    # What it asserts — the receivers' measured loss, delay and jitter — is counted per
    # message, whatever the host's timing, so it is asserted on every run: no miss-rate gate
    # (a 20 s run's misses are mostly its start-up's; 27–29 % on a CI host of this kind).
    run = up(
        tmp_path,
        "paper-leaderless",
        "--duration",
        "20",
        "--time-scale",
        "2",
        *REALTIME_IMPAIRMENT,
        "--no-dashboard",
    )
    s = run.summary
    tot = s["network"]["totals"]
    print(
        f"realtime impaired: loss {tot['measured_loss']:.3f}, "
        f"delay {tot['mean_delay_s']:.4f} s, miss rate {s['deadline_miss_rate']}"
    )
    assert s["died"] == []
    assert _binomial_ok(tot["measured_loss"], 0.1, tot["sent"])
    # uniform jitter of ±10 ms about 30 ms: the mean within 5 standard errors
    assert tot["mean_delay_s"] == pytest.approx(
        0.03, abs=5 * 0.01 / math.sqrt(3 * tot["delivered"])
    )
    assert set(s["exit_codes"].values()) == {0}
    assert_no_children_left(s)
