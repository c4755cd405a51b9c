"""The dashboard's layout, logger and reference writer, without Zenoh: real .rrd files
written with the Rerun SDK and read back with ``rerun.chunk.RrdReader``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import rerun as rr

from rallypoint.dashboard import layout
from rallypoint.dashboard.fast_decode import fast_control
from rallypoint.dashboard.from_trajectory import facts_of, steps_of, write_trajectory_rrd
from rallypoint.dashboard.layout import LayoutFacts, entity_paths
from rallypoint.dashboard.linger import default_serve_after
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.node import DashboardNode
from rallypoint.dashboard.readback import Recording
from rallypoint.dashboard.road import nice_ticks
from rallypoint.dashboard.sinks import SinkError, check_sink, web_viewer_url
from rallypoint.dashboard.step_rows import StepRows
from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.briefs import DashboardBrief, RunInfo, read_brief, write_brief
from rallypoint.runtime.mailbox import NewestMailbox, link_loss
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import ControlMsg, EstimateMsg, HealthMsg, LinkHealth, TruthMsg
from tests.fleet_run import REPO, config


def _resolved(name: str, duration: float):  # type: ignore[no-untyped-def]
    return resolve(load_scenario(config(name), {"timing.duration": duration}))


@pytest.mark.parametrize("name", ["paper-leaderless", "paper-leader-follower"])
def test_reference_rrd_holds_the_layout_and_the_trajectory(tmp_path: Path, name: str) -> None:
    res = _resolved(name, 3.0)
    sim = simulate_sampled(res.law, res.topology, res.initial, 3.0, profile=res.profile)
    traj = sim.trajectory
    facts = facts_of(res)
    out = write_trajectory_rrd(traj, facts, tmp_path / "reference.rrd")
    rec = Recording(out)
    assert set(entity_paths(facts, live=False)) <= rec.entity_paths()
    ks = steps_of(traj, res.law.sample_period)
    for entity, expected in [
        (layout.POS_TRUE, traj.x),
        (layout.VEL_TRUE, traj.v),
        (layout.DIST_TRUE, traj.d),
        (layout.POS_EST, traj.x_hat),
        (layout.DIST_EST, traj.d_hat),
        (layout.CONTROL, traj.u),
    ]:
        steps, values = rec.scalars(entity)
        np.testing.assert_array_equal(steps, ks)
        np.testing.assert_array_equal(values, expected)  # float64 in, float64 out
    steps, spread = rec.scalars(layout.SPREAD)
    np.testing.assert_allclose(spread[:, 0], traj.spread, rtol=0, atol=0)
    if name == "paper-leader-follower":
        steps, x0 = rec.scalars(layout.RALLY)
        assert traj.x0 is not None
        np.testing.assert_array_equal(x0[:, 0], traj.x0)
    else:
        assert facts.predicted_stop is not None
        steps, stop = rec.scalars(layout.STOP)
        assert len(steps) > 10 and np.all(stop == facts.predicted_stop)
    views = rec.blueprint_views()
    names = {v["name"] for v in views}
    assert any(n.startswith("Road") for n in names)
    assert any(n.startswith("Position") for n in names)
    assert {v["class"] for v in views} >= {"2D", "TimeSeries", "Graph", "TextDocument"}


def test_simulate_writes_reference_rrd_unless_told_not_to(tmp_path: Path) -> None:
    base = [sys.executable, "-m", "rallypoint.cli.main", "simulate", config("paper-leaderless")]
    base += ["--duration", "2", "--no-figures"]
    for out, extra in (("a", []), ("b", ["--no-rerun"])):
        # 2 s is too short to converge: exit 1, but the outputs are written
        proc = subprocess.run([*base, "--out", str(tmp_path / out), *extra], capture_output=True)
        assert proc.returncode == 1, proc.stderr
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["recording"] == "reference.rrd"
    rec = Recording(tmp_path / "a" / "reference.rrd")
    assert rec.recording_id == "paper-leaderless-reference"
    assert not (tmp_path / "b" / "reference.rrd").exists()


def test_step_rows_release_complete_rows_in_order_and_old_ones_with_holes() -> None:
    rows = StepRows(3, 1, max_age_ns=1000)
    assert rows.put(0, 0, (1.0,), 0) and rows.put(0, 1, (2.0,), 0)
    assert rows.put(1, 0, (3.0,), 10) and rows.put(1, 1, (4.0,), 10) and rows.put(1, 2, (5.0,), 10)
    assert rows.release(500) == ([], [], 0)  # row 0 is incomplete and young: both wait
    assert not rows.put(0, 1, (9.0,), 20)  # duplicate
    ks, blocks, samples = rows.release(1000)  # row 0 aged out
    assert ks == [0, 1] and samples == 5
    np.testing.assert_array_equal(blocks[0][0], [1.0, 2.0, np.nan])
    assert rows.put(0, 2, (6.0,), 30)  # vehicle 3, late: completes a copy of row 0 ...
    ks, blocks, samples = rows.release(31)
    assert ks == [0] and samples == 1  # ... released again, whole
    np.testing.assert_array_equal(blocks[0][0], [1.0, 2.0, 6.0])
    assert not rows.put(0, 2, (7.0,), 32) and not rows.put(1, 0, (7.0,), 32)  # duplicates
    rows.expected[2] = False  # vehicle 3 lost: rows no longer wait for it
    rows.put(2, 0, (1.0,), 40)
    rows.put(2, 1, (1.0,), 40)
    assert rows.release(41)[0] == [2]
    short = StepRows(2, 1, max_age_ns=0, keep=1)
    for k in range(3):
        short.put(k, 0, (0.0,), 0)
    short.release(0)
    assert not short.put(0, 1, (0.0,), 1) and short.put(2, 1, (0.0,), 1)  # only the last kept


def _brief(tmp_path: Path, n: int = 4, clock: str = "realtime") -> DashboardBrief:
    run = RunInfo(
        fleet="unit",
        n=n,
        sample_period=0.02,
        steps=100,
        clock=clock,
        time_scale=1.0,
        zenoh={},
        has_leader=False,
        dashboard=True,
    )
    return DashboardBrief(
        run=run,
        run_id="unit",
        title="unit",
        sink="save",
        url="",
        web_port=9090,
        grpc_port=9876,
        recording="unit",
        rrd_path=str(tmp_path / "unit.rrd"),
        report_path=str(tmp_path / "dashboard.json"),
        edges=[(i, i % n + 1, 1.0) for i in range(1, n + 1)],
        absolute=[1],
        controller="leaderless",
        C_d=[1.0],
        predicted_stop=0.5,
        x_range=[-1.0, 1.0],
    )


def test_dashboard_brief_round_trips(tmp_path: Path) -> None:
    spec = _brief(tmp_path)
    assert read_brief(write_brief(tmp_path / "d.json", spec)) == spec


def _node(tmp_path: Path, n: int = 4) -> DashboardNode:
    node = DashboardNode(_brief(tmp_path, n))
    rec = rr.RecordingStream("rallypoint", recording_id="unit")
    rec.save(tmp_path / "unit.rrd", default_blueprint=layout.blueprint(node.facts))
    node.rec = rec
    node.logger = DashboardLogger(rec, node.facts)
    node.logger.start()
    return node


def _feed(node: DashboardNode, k: int, n: int) -> None:
    keys = Keys("unit")
    now = time.monotonic_ns()
    x = np.arange(n, dtype=float) + k
    node.inbox.append((now, keys.truth, encode(TruthMsg.from_arrays(k, k * 0.02, x, x, x))))
    for i in range(1, n + 1):
        est = EstimateMsg(vehicle=i, k=k, t=k * 0.02, x=float(i), v=0.0, z=(2.0,), u=0.0)
        node.inbox.append((now, keys.estimate(i), encode(est)))
        node.inbox.append(
            (now, keys.control(i), encode(ControlMsg(vehicle=i, k=k, t=k * 0.02, u=0.5)))
        )


def test_node_logs_every_sample_it_receives_and_counts_the_rest(tmp_path: Path) -> None:
    n = 4
    node = _node(tmp_path, n)
    keys = Keys("unit")
    for k in range(20):
        _feed(node, k, n)
    node.inbox.append((time.monotonic_ns(), keys.estimate(2), b"\x00garbage"))
    wrong = EstimateMsg(vehicle=3, k=5, t=0.1, x=0.0, v=0.0, z=(1.0,), u=0.0)
    node.inbox.append((time.monotonic_ns(), keys.estimate(2), encode(wrong)))  # id != key
    node.inbox.append((time.monotonic_ns(), "rallypoint/unit/nowhere", b""))
    links = (LinkHealth(peer=2, received=90, lost=10, late=0, age_p50=0.02, age_p99=0.2),)
    health = HealthMsg(1, 0.4, 20, 0.02, 0.02, 0.02, 0, 0, links, 0, {"lateness_p99_ms": 0.5})
    node.inbox.append((time.monotonic_ns(), keys.health(1), encode(health)))
    node.tick()
    node.finish()
    c = node.counts
    assert c.received == 20 * (1 + 2 * n) + 4
    assert c.logged == 20 * (1 + 2 * n) + 1
    assert (c.rejected, c.unknown, c.late, c.downsampled, c.dropped) == (2, 1, 0, 0, 0)
    report = json.loads((tmp_path / "dashboard.json").read_text())
    assert report["samples"]["logged"] == c.logged
    rec = Recording(tmp_path / "unit.rrd")
    steps, x = rec.scalars(layout.POS_TRUE)
    np.testing.assert_array_equal(steps, np.arange(20))
    np.testing.assert_array_equal(x[3], np.arange(n) + 3.0)
    steps, dh = rec.scalars(layout.DIST_EST)
    assert np.all(dh == 2.0)  # d̂ = C_d ẑ
    _, loss = rec.scalars(layout.LINK_LOSS)
    link = node.facts.links.index((2, 1))
    assert loss[-1][link] == pytest.approx(0.1)


def test_link_counters_split_needed_stamps_into_arrived_and_lost() -> None:
    """The counters the link-loss panel and summary.json share: a stamp a step needed and
    did not have is missing; if it comes after all it is late (and received), else lost."""
    box: NewestMailbox[int] = NewestMailbox()
    for k in range(12):
        if k not in (3, 4, 7):  # 3 arrives late, 4 and 7 never
            box.put("j", k, k)
        if k == 6:
            box.put("j", 3, 3)
        if k == 8:
            box.put("j", 8, 8)  # a duplicate: not a second stamp
        if k in (10, 11):
            continue  # steps skipped (an overloaded host): stamps 10, 11 nobody needs
        assert box.need("j", k) == (k not in (3, 4, 7))
        box.need("j", k)  # asked twice: still one stamp
    c = box.counters("j")
    assert (c.received, c.duplicates, c.needed) == (11, 1, 10)
    assert (c.missing, c.late, c.lost, c.arrived) == (3, 1, 2, 8)
    assert link_loss(c.arrived, c.lost) == pytest.approx(0.2)  # 2 of 10 stamps needed
    assert link_loss(0, 0) is None


def test_link_loss_panel_is_the_summary_formula_since_the_start_and_recently(
    tmp_path: Path,
) -> None:
    node = _node(tmp_path, 2)
    keys = Keys("unit")

    def health(k: int, received: int, lost: int) -> None:
        links = (LinkHealth(2, received, lost, 0, 0.0, 0.0),)
        msg = HealthMsg(1, k * 0.02, k, 0.02, 0.02, 0.02, 0, 0, links, 0, {})
        _feed(node, k, 2)  # the network series are logged at the newest step seen
        node.inbox.append((time.monotonic_ns(), keys.health(1), encode(msg)))
        node.tick(final=True)

    health(50, 45, 5)  # 10 % over the first 50 stamps
    health(100, 95, 5)  # none of the next 50 lost
    health(150, 120, 30)  # half of the next 50
    node.finish()
    rec = Recording(tmp_path / "unit.rrd")
    link = node.facts.links.index((2, 1))
    steps, total = rec.scalars(layout.LINK_LOSS)
    _, recent = rec.scalars(layout.LINK_LOSS_RECENT)
    np.testing.assert_array_equal(steps, [50, 100, 150])
    np.testing.assert_allclose(total[:, link], [0.1, 0.05, 0.2])
    np.testing.assert_allclose(recent[:, link], [0.1, 0.0, 0.5])
    assert total[-1, link] == link_loss(120, 30)  # what summary.json says for 2->1


def test_node_downsamples_when_behind_and_says_so(tmp_path: Path) -> None:
    n = 3
    node = _node(tmp_path, n)
    for k in range(40):
        _feed(node, k, n)
    old = time.monotonic_ns() - 5_000_000_000  # the samples waited 5 s: far behind
    node.inbox = type(node.inbox)((old, key, p) for _, key, p in node.inbox)
    node.tick()
    node.finish()
    c = node.counts
    assert node.factor_max == 2 and c.downsampled > 0
    assert c.received == c.logged + c.downsampled
    assert any("behind" in e and "logging every 2nd step" in e for e in node.events)
    steps, _ = Recording(tmp_path / "unit.rrd").scalars(layout.POS_TRUE)
    assert np.all(steps % 2 == 0)


def test_nice_ticks_are_round_and_cover_the_road() -> None:
    np.testing.assert_allclose(nice_ticks(-30.0, 58.3), np.arange(-30.0, 51.0, 10.0))
    np.testing.assert_allclose(nice_ticks(-18.0, 19.5), np.arange(-15.0, 16.0, 5.0))
    np.testing.assert_allclose(nice_ticks(0.0, 1.0), np.linspace(0.0, 1.0, 11))
    labels = [f"{t:g}" for t in nice_ticks(-0.3, 0.3)]
    assert labels[:3] == ["-0.3", "-0.25", "-0.2"] and labels.count("0") == 1
    assert nice_ticks(5.0, 5.0).tolist() == [5.0]


def test_road_view_has_an_x_ruler_and_labels_clear_of_the_points(tmp_path: Path) -> None:
    res = _resolved("paper-leaderless", 2.0)
    sim = simulate_sampled(res.law, res.topology, res.initial, 2.0, profile=res.profile)
    facts = facts_of(res)
    lo, hi = facts.x_range or (0.0, 0.0)
    assert lo <= float(sim.trajectory.x.min()) and hi >= float(sim.trajectory.x.max())
    rec = Recording(write_trajectory_rrd(sim.trajectory, facts, tmp_path / "road.rrd"))
    ticks = nice_ticks(lo, hi)
    labels = rec.static(layout.ROAD_RULER, "Points2D:labels")
    assert labels[0] == f"x = {ticks[0]:g} m" and labels[1:] == [f"{t:g}" for t in ticks[1:]]
    ruler = np.asarray(rec.static(layout.ROAD_RULER, "Points2D:positions"))
    lanes, s = facts.lanes(), facts.lane_spacing
    np.testing.assert_allclose(ruler[:, 0], ticks)
    assert np.all(ruler[:, 1] > lanes[-1] + 0.3 * s)  # under the last lane: no point there
    assert len(rec.static(layout.ROAD_GRID, "LineStrips2D:strips")) == ticks.size
    stop = rec.static(layout.ROAD_STOP_LABEL, "Points2D:labels")
    assert stop == [f"stop point {facts.predicted_stop:.4g}"]
    # The numbers sit on anchors above the vehicles, not on them (nor on the estimates).
    assert rec.static(layout.ROAD_VEHICLES, "Points2D:show_labels") == [False]
    assert rec.static(layout.ROAD_LABELS, "Points2D:show_labels") == [True]
    vehicles, anchors = dict(rec.points(layout.ROAD_VEHICLES)), dict(rec.points(layout.ROAD_LABELS))
    assert vehicles.keys() == anchors.keys() and len(anchors) > 100
    for k, at in anchors.items():
        np.testing.assert_allclose(at[:, 0], vehicles[k][:, 0])  # positions are float32:
        np.testing.assert_allclose(vehicles[k][:, 1] - at[:, 1], layout.LABEL_LIFT * s, rtol=1e-5)
    assert next(lab for _, lab in rec.labels(layout.ROAD_LABELS)) == ["1", "2", "3", "4", "5"]


def test_serving_after_the_run_is_for_people_at_a_terminal_only() -> None:
    assert default_serve_after(True, True) == float("inf")
    assert default_serve_after(False, True) == default_serve_after(True, False) == 0.0


def test_ordinals() -> None:
    from rallypoint.dashboard.ingest import ordinal

    assert [ordinal(k) for k in (1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 64, 101, 112)] == [
        "1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd", "64th",
        "101st", "112th",
    ]  # fmt: skip


def test_layout_paths_and_facts() -> None:
    facts = LayoutFacts(n=3, sample_period=0.01, edges=((1, 2), (2, 3)), has_leader=True)
    assert facts.links == ((2, 1), (1, 2), (3, 2), (2, 3))
    paths = entity_paths(facts)
    assert layout.RALLY in paths and layout.process_path("leader") in paths
    assert layout.STOP not in paths  # no predicted stop point for leader-follower
    assert layout.vehicle_colors(25).shape == (25, 4)
    assert len({tuple(c) for c in layout.vehicle_colors(25)}) == 25


def test_sink_checks_give_one_line_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        with pytest.raises(SinkError, match="no display"):
            check_sink("spawn")
    with pytest.raises(SinkError, match="URL"):
        check_sink("connect")
    check_sink("save")
    url = web_viewer_url(9090, "rerun+http://127.0.0.1:9876/proxy")
    assert url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display check is Linux-only")
def test_up_with_spawn_and_no_display_exits_2_with_one_line(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    cmd = [sys.executable, "-m", "rallypoint.cli.main", "up", config("paper-leaderless")]
    cmd += ["--runs", str(tmp_path / "runs"), "--rerun", "spawn", "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--rerun spawn: no display" in lines[0]
    assert not (tmp_path / "runs").exists()


def test_fast_paths_accept_only_what_the_wire_decoder_accepts() -> None:
    est = EstimateMsg(vehicle=7, k=12, t=0.12, x=-1.5, v=2.0, z=(0.25, -3.0), u=0.5)
    ctl = ControlMsg(vehicle=2, k=0, t=0.0, u=-0.75)
    assert fast_control(encode(ctl)) == (2, 0, -0.75)
    base = msgpack.unpackb(encode(ctl))
    variants = [
        {**base, "u": 1},  # an int where a float is meant: the decoder normalises it
        {**base, "u": True},
        {**base, "u": float("nan")},
        {**base, "k": -1},
        {**base, "vehicle": 0},
        {**base, "t": 2},
        {**base, "extra": 1},
        {k: v for k, v in base.items() if k != "u"},
    ]
    for obj in variants:
        payload = msgpack.packb(obj, use_bin_type=True)
        assert fast_control(payload) is None, obj  # left to the decoder ...
    assert decode(msgpack.packb(variants[0]), ControlMsg).u == 1.0  # ... which may accept
    assert fast_control(b"\xc1") is None and fast_control(encode(est)) is None
