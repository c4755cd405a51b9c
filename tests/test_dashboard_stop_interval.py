"""The dashboard draws the stop point's predicted 90 % interval under random faults
(issue 24): the road view's two thin lines at p05 and p95 beside the dashed stop line, and
the position plot's band, as two batched entities whatever N is. Recordings written with the
Rerun SDK in this process and read back with ``rerun.chunk.RrdReader``; the numbers are
the model's (:func:`stop_distribution` with the same runs).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from rallypoint.dashboard import layout
from rallypoint.dashboard.facts import INTERVAL_SAMPLES, dashboard_facts, stop_interval
from rallypoint.dashboard.from_trajectory import facts_of, write_trajectory_rrd
from rallypoint.dashboard.layout import LayoutFacts, entity_paths
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.node import DashboardNode
from rallypoint.dashboard.readback import Recording
from rallypoint.dashboard.road import interval_text
from rallypoint.fleet.assemble import build_dashboard_brief
from rallypoint.model.reference import simulate_sampled
from rallypoint.model.stop_distribution import impairment_of, stop_distribution
from rallypoint.report.design_report import design_report
from rallypoint.runtime.briefs import DashboardBrief, RunInfo, read_brief, write_brief
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import TruthMsg
from tests.fleet_run import config

DURATION = 3.0


def _resolved(name: str, **overrides: object) -> Resolved:
    return resolve(load_scenario(config(name), {"timing.duration": DURATION, **overrides}))


def _model_interval(res: Resolved, samples: int) -> tuple[float, float]:
    """p05, p95 straight from the model: the scenario's policy, seeds from its seed on."""
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    d = stop_distribution(
        res.law,
        res.topology,
        res.initial,
        imp,
        res.scenario.timing.duration,
        policy=res.scenario.network.staleness,
        samples=samples,
        seed=res.scenario.seed,
    )
    assert d.p95 - d.p05 > 1e-3  # 30 % loss: a real interval
    return d.p05, d.p95


def test_the_reference_recording_draws_the_interval_under_random_loss(tmp_path: Path) -> None:
    res = _resolved("paper-leaderless", **{"network.loss": 0.3})
    lo, hi = _model_interval(res, INTERVAL_SAMPLES)
    facts = facts_of(res)
    assert facts.stop_interval == (lo, hi)
    assert facts.x_range is not None and facts.x_range[0] <= lo and hi <= facts.x_range[1]
    sim = simulate_sampled(res.law, res.topology, res.initial, DURATION, profile=res.profile)
    rec = Recording(write_trajectory_rrd(sim.trajectory, facts, tmp_path / "band.rrd"))
    assert {layout.STOP_BAND, layout.ROAD_STOP_BAND} <= rec.entity_paths()
    # The position plot's band: two instances, p05 and p95, on every stop-point mark.
    steps, band = rec.scalars(layout.STOP_BAND)
    stop_steps, _ = rec.scalars(layout.STOP)
    np.testing.assert_array_equal(steps, stop_steps)
    assert band.shape == (len(steps), 2) and len(steps) > 10
    assert np.all(band[:, 0] == lo) and np.all(band[:, 1] == hi)  # float64 in and out
    # The road: a thin line at each end of the interval, beside the dashed stop line.
    strips = np.asarray(rec.static(layout.ROAD_STOP_BAND, "LineStrips2D:strips"))
    assert strips.shape == (2, 2, 2)
    np.testing.assert_allclose(strips[:, :, 0], [[lo, lo], [hi, hi]], rtol=1e-6)  # float32
    dashed = np.asarray(rec.static(layout.ROAD_STOP, "LineStrips2D:strips"))
    # the same span as the dashes (which leave a gap before their end)
    assert dashed[0, 0, 1] == strips[0, 0, 1] and dashed[-1, 1, 1] < strips[0, 1, 1]
    assert strips[0, 1, 1] < facts.lanes()[-1] + layout.RULER_ROW * facts.lane_spacing
    label = rec.static(layout.ROAD_STOP_LABEL, "Points2D:labels")
    assert label == [f"stop point {facts.predicted_stop:.4g}, 90 % in {interval_text(lo, hi)}"]
    names = {v["name"] for v in rec.blueprint_views()}
    assert any("90 % interval" in n for n in names if n.startswith("Position"))
    assert any("90 % interval" in n for n in names if n.startswith("Road"))


def test_no_interval_without_random_faults_or_without_a_stop_point(tmp_path: Path) -> None:
    for name, over in [
        ("paper-leaderless", {}),
        ("paper-leaderless", {"network.delay": 0.05}),  # a fixed delay: deterministic
        ("paper-leader-follower", {"network.loss": 0.3}),  # a rally point, no stop point
    ]:
        res = _resolved(name, **over)
        facts = facts_of(res)
        assert facts.stop_interval is None, (name, over)
        paths = entity_paths(facts, live=False)
        assert layout.STOP_BAND not in paths and layout.ROAD_STOP_BAND not in paths


def test_the_band_is_two_entities_whatever_the_fleet_size() -> None:
    def paths(n: int, band: bool) -> set[str]:
        f = LayoutFacts(
            n=n,
            sample_period=0.01,
            edges=tuple((i, i + 1) for i in range(1, n)),
            predicted_stop=1.0,
            x_range=(0.0, 2.0),
            stop_interval=(0.9, 1.1) if band else None,
        )
        return set(entity_paths(f))

    for n in (5, 100):
        assert paths(n, True) - paths(n, False) == {layout.STOP_BAND, layout.ROAD_STOP_BAND}


def test_the_live_dashboard_draws_the_interval_design_computed(tmp_path: Path) -> None:
    """The launcher's path: design's report → the brief (stop_interval) → the dashboard
    process's layout → the recording."""
    res = _resolved("paper-leaderless", **{"network.loss": 0.3})
    report = design_report(res, with_delay_margin=False, stop_samples=50)
    dist = report["predicted_stop_distribution"]
    assert (dist["p05"], dist["p95"]) == _model_interval(res, 50)
    t = res.scenario.timing
    run = RunInfo(
        fleet="band",
        n=res.topology.n,
        sample_period=t.sample_period,
        steps=t.steps,
        clock="lockstep",
        time_scale=1.0,
        zenoh={},
        has_leader=False,
        dashboard=True,
    )
    brief = build_dashboard_brief(
        res,
        run,
        run_id="band",
        sink="save",
        rrd_path=str(tmp_path / "band.rrd"),
        report_path=str(tmp_path / "dashboard.json"),
        report=report,
    )
    assert brief.stop_interval == [dist["p05"], dist["p95"]]
    assert dashboard_facts(res, report)["stop_interval"] == brief.stop_interval
    back = read_brief(write_brief(tmp_path / "dashboard.brief.json", brief))
    assert isinstance(back, DashboardBrief) and back == brief

    node = DashboardNode(back)
    assert node.facts.stop_interval == (dist["p05"], dist["p95"])
    rec = rr.RecordingStream("rallypoint", recording_id="band")
    rec.save(tmp_path / "band.rrd", default_blueprint=layout.blueprint(node.facts))
    node.rec = rec
    node.logger = DashboardLogger(rec, node.facts)
    node.logger.start()
    keys = Keys("band")
    x = np.asarray(res.initial.x, dtype=float)
    for k in range(0, 60):
        msg = TruthMsg.from_arrays(k, k * t.sample_period, x, 0 * x, 0 * x)
        node.inbox.append((time.monotonic_ns(), keys.truth, encode(msg)))
    node.tick()
    node.finish()
    got = Recording(tmp_path / "band.rrd")
    steps, band = got.scalars(layout.STOP_BAND)
    assert len(steps) >= 1 and np.all(steps % node.logger._stop_every == 0)
    assert np.all(band == [dist["p05"], dist["p95"]])
    strips = np.asarray(got.static(layout.ROAD_STOP_BAND, "LineStrips2D:strips"))
    np.testing.assert_allclose(strips[:, 0, 0], [dist["p05"], dist["p95"]], rtol=1e-6)


def test_stop_interval_prefers_the_report_and_refuses_nonsense() -> None:
    res = _resolved("paper-leaderless", **{"network.loss": 0.3})
    made_up = {"p05": 1.0, "p95": 2.0, "policy": "hold", "mean": 1.5, "samples": 7}
    assert stop_interval(res, {"predicted_stop_distribution": made_up}) == made_up
    assert stop_interval(res, {"predicted_stop_distribution": None}) is None
    assert stop_interval(res, {"predicted_stop_distribution": {"p05": 1.0, "p95": None}}) is None
    got = stop_interval(res, samples=30)  # no report: computed
    assert got is not None and (got["p05"], got["p95"]) == _model_interval(res, 30)


@pytest.mark.parametrize(
    ("lo", "hi", "text"),
    [
        (40.0512, 40.3333, "[40.051, 40.333]"),
        (-0.123456, 0.2, "[-0.123, 0.200]"),
        (5, 5, "[5.0000, 5.0000]"),
    ],
)
def test_interval_text_shows_the_width(lo: float, hi: float, text: str) -> None:
    assert interval_text(lo, hi) == text
