"""Injected packet loss, delay, bursts and outages on the real fleet (processes over Zenoh).

Rate bounds: a measured loss over n messages must lie within 5 binomial standard deviations
of the configured p. The fleet verdict ("converged") is stationary consensus — at rest at
one common point — which delays move but do not prevent (docs/algorithm.md §6).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rallypoint.model.delayed import simulate_delayed, spread_growth
from rallypoint.model.margins import delay_margin_periods
from rallypoint.model.sampled import SampledLaw
from tests import worked_example as we
from tests.fleet_run import (
    assert_no_children_left,
    scenario_with,
    up,
    up_on_a_host_that_keeps_up,
)

pytestmark = pytest.mark.slow


def _binomial_ok(measured: float, p: float, n: float) -> bool:
    return abs(measured - p) <= 5 * math.sqrt(p * (1 - p) / n) + 1e-12


def test_lockstep_loss_and_delay_are_what_was_configured_and_reproducible(
    tmp_path: Path,
) -> None:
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
    b = up(tmp_path / "b", "paper-leaderless", *args, "--seed", "11")
    c = up(tmp_path / "c", "paper-leaderless", *args, "--seed", "12")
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
    assert c.summary["network"]["links"] != a.summary["network"]["links"]
    assert c.summary["final_x"] != a.summary["final_x"]
    for run in (a, b, c):
        assert run.summary["died"] == []
        assert_no_children_left(run.summary)


def test_lockstep_fixed_delay_equals_the_delayed_reference(tmp_path: Path) -> None:
    run = up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "5",
        "--delay",
        "50ms",
        "--no-dashboard",
    )
    topo, des, ini = we.leaderless()
    _, x, v = simulate_delayed(SampledLaw.build(des, 0.01), topo, ini, 5.0, 5)
    truth = run.truth()
    np.testing.assert_allclose(truth["x"], x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], v, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("label", "flags"),
    [
        ("loss-free", ()),
        ("30% i.i.d.", ("--loss", "0.3")),
        ("20% bursty", ("--loss", "0.2", "--burst-length", "4")),
    ],
)
def test_ring_10_converges_under_loss(tmp_path: Path, label: str, flags: tuple[str, ...]) -> None:
    run = up(
        tmp_path, "ring-20", "--vehicles", "10", "--clock", "lockstep", "--no-dashboard", *flags
    )
    s = run.summary
    print(f"ring-10 {label}: settling {s['settling_time']} s, spread {s['final_spread']:.2e}")
    initial_spread = 40.0  # ring-20's random initial positions span about ±20
    assert s["final_spread"] < 1e-3 * initial_spread
    assert s["converged"] and run.code == 0
    if flags:
        tot = s["network"]["totals"]
        assert _binomial_ok(tot["measured_loss"], float(flags[1]), tot["sent"] / 8)
    if "--burst-length" in flags:
        bursts = [link["mean_burst_length"] for link in s["network"]["links"].values()]
        assert np.mean(bursts) == pytest.approx(4.0, rel=0.2)


def test_delay_margin_prediction_holds(tmp_path: Path) -> None:
    topo, des, ini = we.leaderless()
    margin = delay_margin_periods(des, topo, 0.01)
    assert margin is not None
    law = SampledLaw.build(des, 0.01)
    # The real fleet at ½× and 1.5× the predicted margin: converges, then diverges.
    half = up(
        tmp_path / "half",
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "60",
        "--delay",
        f"{margin // 2 * 10}ms",
        "--no-dashboard",
    )
    over = up(
        tmp_path / "over",
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "60",
        "--delay",
        f"{(3 * margin) // 2 * 10}ms",
        "--no-dashboard",
    )
    # (Half the margin is still a slow loop: it decays steadily but may not have settled.)
    assert spread_growth(half.truth()["x"]) < -0.5 and half.summary["final_spread"] < 1.0
    assert spread_growth(over.truth()["x"]) > 0 and not over.summary["converged"]
    # Measured boundary: bisect on the growth of the spread over the last third of a long
    # run of the delayed reference (which the fleet equals step for step, tested above).
    lo, hi = margin // 2, (3 * margin) // 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        _, x, _ = simulate_delayed(law, topo, ini, 200.0, mid, record_every=10)
        lo, hi = (mid, hi) if spread_growth(x) < 0 else (lo, mid)
    print(f"delay margin: predicted {margin} periods, measured boundary {lo}|{hi}")
    assert abs(lo - margin) <= 2


def test_outage_of_one_vehicle_for_two_seconds(tmp_path: Path) -> None:
    cfg = scenario_with(
        tmp_path, "paper-leaderless", "[[network.outage]]\nvehicle = 4\nstart = 10.0\nend = 12.0"
    )
    run = up(tmp_path, cfg, "--clock", "lockstep", "--no-dashboard")
    s = run.summary
    links = s["network"]["links"]
    cut = {name: link["outage_dropped"] for name, link in links.items()}
    # vehicle 4's neighbours are 2, 3 and 5: both directions of each link were down 2 s.
    assert set(cut) == {"2->4", "3->4", "5->4", "4->2", "4->3", "4->5"}
    assert all(v == 200 for v in cut.values())
    assert s["converged"] and run.code == 0


def test_realtime_delay_jitter_and_loss(tmp_path: Path) -> None:
    # Stale estimates slow the settling: give it 70 simulated s, at twice the wall clock.
    # Lost and late estimates count as misses by design (~4 % on a quiet host); far above
    # that, the host, not the injected faults, is what the run measures.
    run = up_on_a_host_that_keeps_up(
        tmp_path,
        "paper-leaderless",
        "--duration",
        "70",
        "--time-scale",
        "2",
        "--delay",
        "30ms",
        "--jitter",
        "10ms",
        "--loss",
        "0.1",
        "--no-dashboard",
        max_miss_rate=0.15,
    )
    s = run.summary
    tot = s["network"]["totals"]
    print(
        f"realtime impaired: stop error {s['stop_error']}, loss {tot['measured_loss']:.3f}, "
        f"delay {tot['mean_delay_s']:.4f} s, miss rate {s['deadline_miss_rate']}"
    )
    assert _binomial_ok(tot["measured_loss"], 0.1, tot["sent"])
    assert tot["mean_delay_s"] == pytest.approx(
        0.03, abs=5 * 0.01 / math.sqrt(3 * tot["delivered"])
    )
    assert s["converged"] and run.code == 0
    assert_no_children_left(s)
