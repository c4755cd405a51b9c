"""A realtime fleet in one process under a virtual clock (fleet/in_process.run_virtual_realtime).

The real nodes run their realtime code — deadline timers, hold-last, the physics switching
controls at their arrival, health ticks — on an event loop whose time moves only when every
node is idle. Nothing is ever late, so the run equals the sampled reference; with impairment
it is the same run every time (the receivers' seeded streams, no host timing in it).
"""

from __future__ import annotations

import numpy as np
import pytest

from rallypoint.fleet.in_process import run_virtual_realtime
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config

pytestmark = pytest.mark.slow


def _resolved(name: str, duration: float, **overrides: object) -> Resolved:
    values: dict[str, object] = {"timing.duration": duration, "timing.clock": "realtime"}
    values.update(overrides)
    return resolve(load_scenario(config(name), values))


def test_the_paper_fleet_in_virtual_realtime_stops_where_the_reference_does() -> None:
    res = _resolved("paper-leaderless", 40.0)
    run = run_virtual_realtime(res)
    sim = reference_run(res)
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    np.testing.assert_allclose(run.x, sim.trajectory.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.v, sim.trajectory.v, rtol=0, atol=1e-9)
    s = run.summary
    assert s["clock"] == "realtime" and s["host"] == "in-process"
    assert s["converged"] is True and s["verdict"] == "converged"
    assert s["reached_agreement"] == pytest.approx(40.1857569632003, abs=1e-9)
    assert s["deadline_misses"] == 0 and s["steps_seen"] == s["steps_expected"] + 1
    assert all(v["steps_with_stale_inputs"] == 0 for v in s["processes"]["vehicles"].values())
    assert s["wall_time_s"] == pytest.approx(40.0, abs=0.5)  # virtual seconds


def test_an_impaired_virtual_realtime_run_is_the_same_run_every_time() -> None:
    res = _resolved("paper-leaderless", 4.0, **{"network.loss": 0.2, "network.delay": 0.02})
    a, b = run_virtual_realtime(res), run_virtual_realtime(res)
    np.testing.assert_array_equal(a.x, b.x)
    sim = reference_run(res)
    assert np.abs(a.x - sim.trajectory.x).max() > 1e-6  # the impairment acted
    links = a.summary["links"]
    lost = sum(link["lost"] for link in links.values())
    received = sum(link["received"] for link in links.values())
    assert 0.15 < lost / (lost + received) < 0.25  # the configured 20 % loss, measured
    assert a.summary["links"] == b.summary["links"]


def test_ring_20_as_written_converges_in_virtual_realtime() -> None:
    # The scenario as shipped: 20 vehicles at 50 Hz for 120 s. The reference settles at
    # ~73 s and is 27× inside the 1e-3 speed tolerance at 120 s: converged, exit 0.
    res = resolve(load_scenario(config("ring-20"), {}))
    assert res.scenario.timing.clock == "realtime" and res.topology.n == 20
    run = run_virtual_realtime(res)
    s = run.summary
    print(f"ring-20: stop error {s['stop_error']}, max |v| {s['final_max_speed']}")
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    assert s["deadline_misses"] == 0 and s["final_spread"] < 0.05
    assert s["converged"] is True and s["verdict"] == "converged", s["verdict_reason"]
