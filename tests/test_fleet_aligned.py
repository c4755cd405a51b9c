"""The ``aligned`` staleness policy on the real fleet (processes over Zenoh, lockstep).

With a fixed injected delay every vehicle pairs neighbour j's estimate stamped k − d with
its own estimate stamped k − d in the consensus terms (docs/algorithm.md §6): the fleet must
equal the delayed reference step for step and stop where the undelayed loop stops. (Under
bounded jitter, over a whole run: tests/test_fleet_impairment_host.py.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rallypoint.model.delayed import simulate_delayed
from rallypoint.model.sampled import SampledLaw
from tests import worked_example as we
from tests.fleet_run import assert_no_children_left, up

pytestmark = pytest.mark.slow


def test_lockstep_aligned_fixed_delay_equals_the_delayed_reference(tmp_path: Path) -> None:
    run = up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "5",
        "--delay",
        "50ms",
        "--staleness",
        "aligned",
        "--no-dashboard",
    )
    topo, des, ini = we.leaderless()
    law = SampledLaw.build(des, 0.01)
    _, x, v = simulate_delayed(law, topo, ini, 5.0, 5, policy="aligned")
    truth = run.truth()
    np.testing.assert_allclose(truth["x"], x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth["v"], v, rtol=0, atol=1e-9)
    # Not the hold trajectory: the policy really reached the vehicles.
    _, x_hold, _ = simulate_delayed(law, topo, ini, 5.0, 5)
    assert np.abs(truth["x"] - x_hold).max() > 1e-3
    s = run.summary
    assert s["predicted_agreement_delayed"] == pytest.approx(40.1857797, abs=1e-6)
    counts = [p["aligned_fallbacks"] for p in s["processes"]["vehicles"].values()]
    assert counts == [0] * 5  # a fixed delay never reaches past the history
    assert s["died"] == []
    assert_no_children_left(s)
