"""Injected loss, bursts, delay and outages on the one-process host (fleet/in_process.py).

The fleet's real nodes and receivers, as ``rallypoint up``'s flags configure them
(tests/host_run.py), in one process: lockstep on the in-memory bus, realtime under a
virtual clock. The impairment is the receivers' own (runtime/impairment.py, seeded per
link), so these runs are the runs a process fleet makes with the same flags — checked to
the bit in tests/test_fleet_impairment.py, which also runs loss, delay and jitter over Zenoh.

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
from tests.fleet_run import scenario_with
from tests.host_run import host_up
from tests.test_fleet_impairment import REALTIME_IMPAIRMENT, _binomial_ok

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    ("label", "flags"),
    [
        ("loss-free", ()),
        ("30% i.i.d.", ("--loss", "0.3")),
        ("20% bursty", ("--loss", "0.2", "--burst-length", "4")),
    ],
)
def test_ring_10_converges_under_loss(label: str, flags: tuple[str, ...]) -> None:
    run = host_up("ring-20", "--vehicles", "10", "--clock", "lockstep", *flags)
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


def test_delay_margin_prediction_holds() -> None:
    topo, des, ini = we.leaderless()
    margin = delay_margin_periods(des, topo, 0.01)
    assert margin is not None
    law = SampledLaw.build(des, 0.01)
    # The fleet at ½× and 1.5× the predicted margin: converges, then diverges.
    runs = {
        label: host_up(
            "paper-leaderless",
            "--clock",
            "lockstep",
            "--duration",
            "60",
            "--delay",
            f"{periods * 10}ms",
        )
        for label, periods in (("half", margin // 2), ("over", (3 * margin) // 2))
    }
    half, over = runs["half"], runs["over"]
    # (Half the margin is still a slow loop: it decays steadily but may not have settled.)
    assert spread_growth(half.truth()["x"]) < -0.5 and half.summary["final_spread"] < 1.0
    assert spread_growth(over.truth()["x"]) > 0 and not over.summary["converged"]
    # Measured boundary: bisect on the growth of the spread over the last third of a long
    # run of the delayed reference (which the fleet equals step for step:
    # test_fleet_in_process.py).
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
    run = host_up(cfg, "--clock", "lockstep")
    s = run.summary
    links = s["network"]["links"]
    cut = {name: link["outage_dropped"] for name, link in links.items()}
    # vehicle 4's neighbours are 2, 3 and 5: both directions of each link were down 2 s.
    assert set(cut) == {"2->4", "3->4", "5->4", "4->2", "4->3", "4->5"}
    assert all(v == 200 for v in cut.values())
    assert s["converged"] and run.code == 0


def test_realtime_delay_jitter_and_loss_converge_under_virtual_time() -> None:
    # Stale estimates slow the settling: 70 simulated s. Under virtual time no deadline is
    # the host's, so the only stale inputs are the injected ones.
    run = host_up("paper-leaderless", "--duration", "70", *REALTIME_IMPAIRMENT)
    s = run.summary
    tot = s["network"]["totals"]
    print(f"virtual realtime impaired: stop error {s['stop_error']}, loss {tot['measured_loss']}")
    assert s["clock"] == "realtime" and s["died"] == []
    assert _binomial_ok(tot["measured_loss"], 0.1, tot["sent"])
    assert tot["mean_delay_s"] == pytest.approx(
        0.03, abs=5 * 0.01 / math.sqrt(3 * tot["delivered"])
    )
    assert s["converged"] and run.code == 0


def test_lockstep_aligned_with_bounded_jitter_stops_at_the_undelayed_point() -> None:
    # 50 ms ± 20 ms: the newest stamps differ at the two ends of an edge, but both read the
    # common stamp k − 7 (the configured worst case), so the consensus terms still cancel.
    args = ("--clock", "lockstep", "--duration", "80", "--delay", "50ms", "--jitter", "20ms")
    run = host_up("paper-leaderless", *args, "--staleness", "aligned")
    s = run.summary
    print(f"aligned, 50 ± 20 ms: stop {s['reached_agreement']}, error {s['stop_error']:.2e}")
    assert s["converged"] and run.code == 0
    assert s["reached_agreement"] == pytest.approx(40.1857797, abs=1e-4)
    assert s["network"]["totals"]["mean_delay_s"] == pytest.approx(0.05, abs=2e-3)
