"""A lockstep run under random loss reads its own stop against the predicted distribution.

The run's summary carries the distribution `up` predicted before it started (the run's own
policy, 100 lockstep runs whose first seed is the run's), the run's z-score against it and
whether it fell inside the 90 % interval. The first sample *is* this run (same seed, same
fault streams), so the run's stop is known to 1e-9 before it ran.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rallypoint.model.stop_distribution import impairment_of, stop_samples
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import assert_no_children_left, config, up


def test_a_lossy_lockstep_run_scores_itself_against_the_predicted_distribution(
    tmp_path: Path,
) -> None:
    run = up(
        tmp_path,
        "paper-leaderless",
        *("--clock", "lockstep", "--duration", "4", "--loss", "0.3", "--seed", "7"),
        "--no-dashboard",
    )
    s = run.summary
    assert s["died"] == [], run.stderr
    d = s["predicted_stop_distribution"]
    assert d["samples"] == 100 and d["first_seed"] == 7 and d["policy"] == "hold"
    z = s["stop_z_score"]
    assert z == pytest.approx((s["reached_agreement"] - d["mean"]) / d["std"], rel=1e-12)
    assert s["stop_in_interval"] == (d["p05"] <= s["reached_agreement"] <= d["p95"])
    res = resolve(load_scenario(config("paper-leaderless"), {"network.loss": 0.3, "seed": 7}))
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    (own,) = stop_samples(res.law, res.topology, res.initial, imp, 4.0, policy="hold", seeds=[7])
    assert s["reached_agreement"] == pytest.approx(float(own), abs=1e-9)  # this very run
    assert_no_children_left(s)
