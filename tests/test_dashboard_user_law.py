"""The dashboard under a user law (docs/laws.md): the estimate keys carry shares records,
read by the width the brief names; shares named ``x``, ``v`` (and ``z1`` … with C_d) are
the estimate, anything else NaN; the built-in path (no shares in the brief) unchanged. The
brief names the shares, and the design facts name the law, not the paper's gains.

In process, no fleet: the node's inbox is fed by hand, its recording read back.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from rallypoint.dashboard import layout
from rallypoint.dashboard.facts import dashboard_facts
from rallypoint.dashboard.ingest import facts_from_brief, share_columns
from rallypoint.dashboard.layout import design_markdown
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.node import DashboardNode
from rallypoint.dashboard.readback import Recording
from rallypoint.fleet.assemble import build_dashboard_brief
from rallypoint.runtime.briefs import DashboardBrief, RunInfo, read_brief, write_brief
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.codec import encode
from rallypoint.wire.fast import pack_control, pack_estimate, pack_shares
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import EstimateMsg, TruthMsg
from tests.fleet_run import config
from tests.test_dashboard_layout import _brief

KEYS = Keys("unit")
N = 3
STEPS = 12


def _node(tmp_path: Path, shares: list[str], *, C_d: tuple[float, ...] = (1.0,)) -> DashboardNode:
    brief = dataclasses.replace(_brief(tmp_path, N), shares=shares, C_d=list(C_d))
    node = DashboardNode(brief)
    rec = rr.RecordingStream("rallypoint", recording_id="unit")
    rec.save(tmp_path / "unit.rrd", default_blueprint=layout.blueprint(node.facts))
    node.rec = rec
    node.logger = DashboardLogger(rec, node.facts)
    node.logger.start()
    return node


def _share(i: int, k: int, width: int) -> tuple[float, ...]:
    """Vehicle i's share at step k: entry c is 10·i + k + c/10 (every entry distinct)."""
    return tuple(10.0 * i + k + c / 10 for c in range(width))


def _feed(node: DashboardNode, width: int, steps: int = STEPS) -> None:
    """Truth, one shares record per vehicle and one control per vehicle, every step."""
    now = time.monotonic_ns()
    for k in range(steps):
        x = np.arange(N, dtype=float) + k
        truth = encode(TruthMsg.from_arrays(k, k * 0.02, x, x, x))
        node.inbox.append((now, KEYS.truth, truth))
        for i in range(1, N + 1):
            record = pack_shares(i, k, k * 0.02, _share(i, k, width))
            node.inbox.append((now, KEYS.estimate(i), record))
            node.inbox.append((now, KEYS.control(i), pack_control(i, k, k * 0.02, 0.5)))


def _run(node: DashboardNode) -> Recording:
    node.tick()
    node.finish()
    return Recording(node.spec.rrd_path)


def test_shares_named_x_and_v_are_the_estimate_and_reach_the_recording(
    tmp_path: Path,
) -> None:
    node = _node(tmp_path, ["v", "x"])  # in the law's order: v first
    _feed(node, 2)
    rec = _run(node)
    c = node.counts
    assert c.rejected == 0 and c.late == 0 and c.unknown == 0
    assert c.received == c.logged == STEPS * (1 + 2 * N)
    steps, xh = rec.scalars(layout.POS_EST)
    np.testing.assert_array_equal(steps, np.arange(STEPS))
    want = np.array([[_share(i, k, 2)[1] for i in range(1, N + 1)] for k in range(STEPS)])
    np.testing.assert_array_equal(xh, want)  # x̂ = the share named x
    _, vh = rec.scalars(layout.VEL_EST)
    np.testing.assert_array_equal(vh, want - 0.1)  # v̂ = the share named v (column 0)
    _, dh = rec.scalars(layout.DIST_EST)
    assert dh.shape == (STEPS, N) and np.isnan(dh).all()  # no ẑ shared: d̂ is NaN
    _, err = rec.scalars(layout.OBSERVER_ERROR)
    assert np.isfinite(err).all()  # from x̂, v̂ alone
    positions = dict(rec.points(layout.ROAD_ESTIMATES))
    np.testing.assert_allclose(positions[5][:, 0], want[5], rtol=1e-6)  # float32 points


def test_a_law_sharing_neither_x_nor_v_logs_nan_estimates_and_every_other_row(
    tmp_path: Path,
) -> None:
    node = _node(tmp_path, ["q"])
    _feed(node, 1)
    rec = _run(node)
    c = node.counts
    assert c.rejected == 0
    assert c.received == c.logged == STEPS * (1 + 2 * N)  # accepted, logged as NaN rows
    for entity in (layout.POS_EST, layout.VEL_EST, layout.DIST_EST):
        steps, values = rec.scalars(entity)
        np.testing.assert_array_equal(steps, np.arange(STEPS))
        assert values.shape == (STEPS, N) and np.isnan(values).all()
    for entity in (layout.POS_TRUE, layout.CONTROL, layout.SPREAD):  # at the same rate
        steps, values = rec.scalars(entity)
        np.testing.assert_array_equal(steps, np.arange(STEPS))
        assert np.isfinite(values).all()
    _, err = rec.scalars(layout.OBSERVER_ERROR)
    assert len(err) == STEPS and np.isnan(err).all()  # nothing estimated: not an error of 0


def test_shared_z_entries_give_the_disturbance_estimate_through_C_d(tmp_path: Path) -> None:
    node = _node(tmp_path, ["z1", "x", "z2", "r"], C_d=(2.0, -1.0))
    _feed(node, 4)
    rec = _run(node)
    assert node.counts.rejected == 0
    _, dh = rec.scalars(layout.DIST_EST)
    z1 = np.array([[_share(i, k, 4)[0] for i in range(1, N + 1)] for k in range(STEPS)])
    np.testing.assert_allclose(dh, 2.0 * z1 - (z1 + 0.2), rtol=0, atol=1e-12)
    _, vh = rec.scalars(layout.VEL_EST)
    assert np.isnan(vh).all()  # no share named v
    assert share_columns(("z1", "x", "z2", "r"), 2) == (1, None, (0, 2))
    assert share_columns(("z1", "x"), 2) == (1, None, None)  # ẑ only when whole


def test_a_malformed_shares_record_is_a_reject(tmp_path: Path) -> None:
    node = _node(tmp_path, ["x", "v"])
    now = time.monotonic_ns()
    good = pack_shares(2, 3, 0.06, (1.25, 2.0))
    bad = [
        pack_shares(2, 3, 0.06, (1.0, 2.0, 3.0)),  # the wrong width
        pack_shares(2, 3, 0.06, (1.0,)),  # the wrong width
        pack_shares(1, 3, 0.06, (1.0, 2.0)),  # vehicle 1 on vehicle 2's key
        good[:-1],  # truncated
        good[:-8] + np.float64("nan").tobytes(),  # not finite
        pack_estimate(2, 3, 0.06, 1.0, 2.0, (0.5,), 0.0),  # an estimate: 4 floats, not 2
        b"\x00garbage",
    ]
    for payload in bad:
        node.inbox.append((now, KEYS.estimate(2), payload))
    node.inbox.append((now, KEYS.estimate(2), good))
    node.inbox.append((now, f"{KEYS.prefix}/vehicle/9/estimate", good))  # not a vehicle
    rec = _run(node)
    c = node.counts
    assert c.rejected == len(bad) + 1
    assert c.logged == 1
    steps, xh = rec.scalars(layout.POS_EST)
    assert steps.tolist() == [3]
    assert xh[0, 1] == 1.25 and np.isnan(xh[0, [0, 2]]).all()


def test_an_estimate_layout_record_is_read_as_the_flat_share_when_the_widths_match(
    tmp_path: Path,
) -> None:
    # a law sharing (x, v, u, z1) travels as estimate records (runtime/vehicle_node.py);
    # were the brief to name those shares, share_fields reads them as the flat share
    node = _node(tmp_path, ["x", "v", "u", "z1"], C_d=(3.0,))
    node.inbox.append(
        (time.monotonic_ns(), KEYS.estimate(1), pack_estimate(1, 0, 0.0, 4.0, 5.0, (2.0,), 1.0))
    )
    rec = _run(node)
    assert node.counts.rejected == 0
    assert rec.scalars(layout.POS_EST)[1][0, 0] == 4.0
    assert rec.scalars(layout.DIST_EST)[1][0, 0] == 6.0


def test_without_shares_an_estimate_decodes_as_before_and_a_shares_record_is_a_reject(
    tmp_path: Path,
) -> None:
    node = _node(tmp_path, [])
    now = time.monotonic_ns()
    node.inbox.append((now, KEYS.estimate(1), pack_estimate(1, 0, 0.0, 4.0, 5.0, (2.0,), 1.0)))
    msg = EstimateMsg(vehicle=2, k=0, t=0.0, x=7.0, v=8.0, z=(3.0,), u=0.0)
    node.inbox.append((now, KEYS.estimate(2), encode(msg)))
    node.inbox.append((now, KEYS.estimate(3), pack_shares(3, 0, 0.0, (1.0, 2.0))))
    rec = _run(node)
    assert (node.counts.logged, node.counts.rejected) == (2, 1)
    np.testing.assert_array_equal(rec.scalars(layout.POS_EST)[1][0, :2], [4.0, 7.0])
    np.testing.assert_array_equal(rec.scalars(layout.VEL_EST)[1][0, :2], [5.0, 8.0])
    np.testing.assert_array_equal(rec.scalars(layout.DIST_EST)[1][0, :2], [2.0, 3.0])


def test_behind_the_shares_records_are_downsampled_by_their_stamp(tmp_path: Path) -> None:
    node = _node(tmp_path, ["x", "v"])
    node.factor = 4
    now = time.monotonic_ns()
    for k in range(8):
        node.inbox.append((now, KEYS.estimate(1), pack_shares(1, k, k * 0.02, (1.0, 2.0))))
    node._drain(len(node.inbox))
    assert (node.counts.downsampled, node.counts.rejected) == (6, 0)
    assert sorted(node.est_rows._rows) == [0, 4]


# --- the brief and the design facts --------------------------------------------------------

_LAWS = '''
class QLaw:
    """Shares one float, predicts nothing."""

    shares = ("q",)

    def __init__(self, params):
        self.gain = float(params.get("gain", 1.0))

    def initial(self, vehicle):
        return (0.0,), None

    def step(self, vehicle, state, inputs):
        r = inputs.reading or 0.0
        return -self.gain * r, (r,), state


class XVLaw(QLaw):
    """Shares (x, v) and says where the fleet stops."""

    shares = ("x", "v")

    def initial(self, vehicle):
        return (0.0, 0.0), None

    def step(self, vehicle, state, inputs):
        r = inputs.reading or 0.0
        return -self.gain * r, (r, 0.0), state

    def predict(self, fleet):
        return 1.5
'''


def _user_scenario(tmp_path: Path, name: str) -> Path:
    (tmp_path / "laws.py").write_text(_LAWS)
    scn = tmp_path / f"{name}.toml"
    scn.write_text(
        f'name = "user-{name}"\ncontroller = "laws.py:{name}"\n\n[law]\ngain = 2.0\n\n'
        "[vehicle]\ng1 = 1.0\ng2 = 0.0\n\n"
        "[graph]\nedges = [[1, 2], [2, 3]]\nabsolute = [1]\n\n"
        '[disturbance]\nshape = "constant"\nvalues = [0.0, 0.0, 0.0]\n\n'
        "[initial]\nx = [-1.0, 0.0, 2.0]\nv = [0.0, 0.0, 0.0]\n\n"
        '[timing]\nsample_period = 0.01\nduration = 2.0\nclock = "lockstep"\n'
    )
    return scn


def _dashboard_brief(tmp_path: Path, path: Path) -> DashboardBrief:
    res = resolve(load_scenario(path, {}))
    t = res.scenario.timing
    run = RunInfo(
        fleet="unit",
        n=res.topology.n,
        sample_period=t.sample_period,
        steps=t.steps,
        clock=t.clock,
        time_scale=1.0,
        zenoh={},
        has_leader=res.profile is not None,
        dashboard=True,
    )
    return build_dashboard_brief(res, run, run_id="unit", sink="save", rrd_path="", report_path="")


@pytest.mark.parametrize(
    ("name", "shares", "stop"), [("QLaw", ["q"], None), ("XVLaw", ["x", "v"], 1.5)]
)
def test_the_brief_names_a_user_laws_shares_and_its_facts_the_law(
    tmp_path: Path, name: str, shares: list[str], stop: float | None
) -> None:
    brief = _dashboard_brief(tmp_path, _user_scenario(tmp_path, name))
    assert brief.shares == shares
    assert read_brief(write_brief(tmp_path / "d.json", brief)) == brief
    assert brief.controller == name
    assert brief.predicted_stop == stop
    d = brief.design
    assert d["law"] == name and d["law reference"].endswith(f"laws.py:{name}")
    assert d["shares"] == ", ".join(shares) and d["[law] gain"] == 2.0
    assert not {"k_cx", "k_cv", "alpha_v", "K_o"} & set(d)  # no paper gains
    text = design_markdown(facts_from_brief(brief))
    assert "| law | " + name in text
    if stop is None:
        assert "| predicted stop point | no prediction |" in text
        assert layout.STOP not in layout.entity_paths(facts_from_brief(brief))
    else:
        assert "| predicted stop point | 1.5 |" in text


def test_a_built_in_law_leaves_the_shares_empty_and_its_design_as_it_was(
    tmp_path: Path,
) -> None:
    brief = _dashboard_brief(tmp_path, Path(config("paper-leaderless")))
    assert brief.shares == []
    assert brief.controller == "leaderless" and "k_cx" in brief.design
    assert "law" not in brief.design
    # a brief written before the field reads back with the estimate layout
    path = write_brief(tmp_path / "old.json", brief)
    raw = json.loads(path.read_text())
    del raw["shares"]
    path.write_text(json.dumps(raw))
    assert read_brief(path) == brief


def test_dashboard_facts_of_a_user_law_do_not_need_the_paper_design(tmp_path: Path) -> None:
    res = resolve(load_scenario(_user_scenario(tmp_path, "QLaw"), {}))
    assert res.user_law is not None
    facts = dashboard_facts(res, {"law": {"design": {"ki limit": 6.0}}})
    assert facts["controller"] == "QLaw" and facts["predicted_stop"] is None
    assert facts["design"]["design: ki limit"] == 6.0
    lo, hi = facts["x_range"]
    assert math.isfinite(lo) and math.isfinite(hi) and lo <= -1.0 and hi >= 2.0
