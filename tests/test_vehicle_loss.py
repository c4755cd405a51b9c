"""The N−1 table (docs/algorithm-notes.md, "Losing a vehicle (N−1)"): each single-vehicle loss
checked for structure and for certification by the gains designed for the whole fleet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rallypoint.model.agreement import predicted_agreement, predicted_agreement_sampled
from rallypoint.model.design import STABILITY_EPS, Controller, design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.margins import max_stable_sample_period
from rallypoint.model.reference import InitialState, simulate_sampled
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology
from rallypoint.model.vehicle_loss import Verdict, n_minus_1, vehicle_loss, without_vehicle
from rallypoint.report import design_report as dr
from rallypoint.report.summary import json_safe
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.random_fleet import PRESETS, random_topology

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PAPER_EDGES = [(1, 2), (1, 3), (2, 4), (3, 4), (4, 5)]  # docs/algorithm.md §7


def _resolved(name: str) -> Resolved:
    return resolve(load_scenario(CONFIGS / f"{name}.toml"))


def test_without_vehicle_renumbers_and_drops_edges_and_b() -> None:
    topo = Topology.from_edges(5, PAPER_EDGES, [1, 2])
    reduced, keep = without_vehicle(topo, 0)
    assert list(keep) == [1, 2, 3, 4]
    assert reduced.n == 4 and reduced.b == (1.0, 0.0, 0.0, 0.0)
    # Old edges 2-4, 3-4, 4-5 (1-based) become 1-3, 2-3, 3-4: vehicle 1's edges are gone.
    assert sorted((i, j) for i, j, _ in reduced.edges) == [(0, 2), (1, 2), (2, 3)]


def test_paper_leaderless_cut_vertex_disconnects_leaf_is_certified() -> None:
    res = _resolved("paper-leaderless")
    rows = n_minus_1(res.design, res.topology, res.law, res.initial)
    # 1-2-4-3-1 is a cycle with 5 hanging off 4: 4 is the only cut vertex, 5 the only leaf.
    assert [r.verdict for r in rows] == [Verdict.OK] * 3 + [Verdict.DISCONNECTS, Verdict.OK]
    cut = rows[3]
    assert not cut.connected and cut.cut_off == (5,) and cut.lambda2 == 0.0
    assert cut.certified_continuous is None and cut.stop_sampled is None
    leaf = rows[4]
    assert leaf.connected and leaf.h_positive
    assert leaf.certified_continuous and leaf.certified_sampled
    # Survivors 1-2-4-3-1 form a 4-cycle: λ = 0, 2, 2, 4.
    assert leaf.lambda2 == pytest.approx(2.0, abs=1e-12)
    assert leaf.controller_max_real is not None and leaf.controller_max_real < STABILITY_EPS
    assert leaf.observer_radius is not None and leaf.observer_radius < 1.0


def test_leaf_loss_stop_point_is_the_survivors_own() -> None:
    """Vehicle 5 lost at t = 0: the four survivors are a fleet of their own; their predicted
    stop is where the sampled reference run of just them stops."""
    res = _resolved("paper-leaderless")
    row = vehicle_loss(res.design, res.topology, res.law, 4, res.initial)
    sub_topo = Topology.from_edges(4, PAPER_EDGES[:4], [1, 2])
    ini = res.initial
    sub = InitialState(ini.x[:4], ini.v[:4], ini.z[:4], ini.observer[:4])
    assert row.stop_continuous == pytest.approx(
        predicted_agreement(res.design, sub_topo, sub), abs=1e-12
    )
    assert row.stop_sampled == pytest.approx(
        predicted_agreement_sampled(res.law, sub_topo, sub), abs=1e-12
    )
    assert row.stop_sampled == pytest.approx(41.496186, abs=1e-6)
    assert abs(row.stop_sampled - 40.18578) > 1.0  # the loss moves the stop point
    run = simulate_sampled(res.law, sub_topo, sub, 150.0, record_every=1000)
    assert float(run.final_plant[:, 0].mean()) == pytest.approx(row.stop_sampled, abs=1e-5)


def test_paper_leader_follower_cut_vertex_strands_an_unanchored_vehicle() -> None:
    res = _resolved("paper-leader-follower")
    rows = n_minus_1(res.design, res.topology, res.law, res.initial)
    assert [r.verdict for r in rows] == [Verdict.OK] * 3 + [Verdict.DISCONNECTS, Verdict.OK]
    assert rows[3].h_positive is False and rows[3].cut_off == (5,) and rows[3].mu1 == 0.0
    assert all(r.stop_sampled is None for r in rows)  # leader-follower stops at the rally point


def test_leader_follower_losing_the_only_anchor_makes_h_singular() -> None:
    """Only vehicle 1 hears the leader: losing it leaves a connected graph whose H' = L' is
    singular — no vehicle knows the rally point any more."""
    topo = Topology.from_edges(5, PAPER_EDGES, [1])
    des = design(topo, DisturbanceShape.sinusoid(0.5), controller=Controller.LEADER_FOLLOWER)
    law = SampledLaw.build(des, 0.01)
    row = vehicle_loss(des, topo, law, 0)
    assert row.connected and row.h_positive is False
    assert row.verdict is Verdict.DISCONNECTS and row.cut_off == (2, 3, 4, 5)
    assert vehicle_loss(des, topo, law, 4).verdict is Verdict.OK


def test_leaderless_losing_the_last_absolute_sensor_disconnects() -> None:
    # design() refuses a leaderless graph without b_i = 1 (its observer runs on H): so does N−1.
    topo = Topology.from_edges(5, PAPER_EDGES, [3])
    des = design(topo, DisturbanceShape.constant())
    row = vehicle_loss(des, topo, SampledLaw.build(des, 0.01), 2)
    assert row.connected and row.h_positive is False and row.verdict is Verdict.DISCONNECTS


def _broom(n: int) -> Topology:
    """Vehicle 1 (absolute) linked to every vehicle of the path 2–…–n; n also absolute."""
    edges = [(1, k) for k in range(2, n + 1)] + [(k, k + 1) for k in range(2, n)]
    return Topology.from_edges(n, edges, [1, n])


def test_connected_but_uncertified_through_the_observer() -> None:
    """Losing the hub leaves a path anchored at one end only: μ1' falls below what K_o
    tolerates, while the consensus loop survives a λ2' far below λ2/2."""
    topo = _broom(9)
    des = design(topo, DisturbanceShape.constant())
    row = vehicle_loss(des, topo, SampledLaw.build(des, 0.01), 0)
    assert row.connected and row.h_positive
    assert row.verdict is Verdict.UNCERTIFIED
    assert row.lambda2 < 0.5 * des.spectra.lambda2  # outside the LQR's guaranteed [1/2, ∞)
    assert row.controller_max_real is not None and row.controller_max_real < STABILITY_EPS
    assert row.controller_radius is not None and row.controller_radius < 1.0
    assert row.observer_max_real is not None and row.observer_max_real > 0.0
    assert row.certified_continuous is False and row.certified_sampled is False
    assert row.stop_continuous is None and row.stop_sampled is None
    # Independent check: constant disturbance, g2 = 0, the observer's characteristic
    # polynomial s³ − μk_ox s² − μk_ov s − μk_od is Hurwitz iff μ > −k_od/(k_ox k_ov) (Routh).
    k_ox, k_ov, k_od = des.K_o
    threshold = -k_od / (k_ox * k_ov)
    assert row.mu1 is not None and row.mu1 < threshold < des.spectra.mu1


@pytest.mark.parametrize("controller", [Controller.LEADERLESS, Controller.LEADER_FOLLOWER])
def test_consensus_loop_is_never_uncertified_by_a_loss(controller: Controller) -> None:
    """docs/algorithm-notes.md: for every λ' in (0, λN] the consensus loop is stable,
    continuous and sampled (at any T_s the full design is stable at), and a loss never
    raises the top of the spectrum. Random fleets, T_s at 90 % of the largest stable one."""
    checked = 0
    for seed in range(8):
        n = 6 + seed % 5
        topo = random_topology(n, seed, extra=0.3)
        shape = list(PRESETS.values())[seed % len(PRESETS)]()
        des = design(topo, shape, controller=controller, g2=0.3 * (seed % 2))
        law = SampledLaw.build(des, 0.9 * max_stable_sample_period(des))
        for row in n_minus_1(des, topo, law):
            if row.verdict is Verdict.DISCONNECTS:
                continue
            checked += 1
            assert row.controller_max_real is not None and row.controller_radius is not None
            assert row.controller_max_real < STABILITY_EPS
            assert row.controller_radius < 1.0
            spec = without_vehicle(topo, row.vehicle - 1)[0].spectra()
            assert spec.lambdaN <= des.spectra.lambdaN + 1e-9
            assert spec.muN <= des.spectra.muN + 1e-9
    assert checked > 25


def test_json_shape_and_when_it_is_computed(monkeypatch: pytest.MonkeyPatch) -> None:
    # The T_s-limit search is not under test here, and is most of the report's cost.
    monkeypatch.setattr(dr, "max_stable_sample_period", lambda d: 0.0769)
    res = _resolved("paper-leaderless")
    assert dr.design_report(res, with_delay_margin=False)["n_minus_1"] is None  # launcher's
    rep = dr.design_report(res, with_delay_margin=False, with_n_minus_1=None)
    doc = json.loads(json.dumps(json_safe(rep)))
    rows = doc["n_minus_1"]
    assert [r["vehicle"] for r in rows] == [1, 2, 3, 4, 5]
    assert {
        "vehicle",
        "connected",
        "h_positive",
        "lambda2",
        "mu1",
        "cut_off",
        "certified_continuous",
        "certified_sampled",
        "controller_max_real",
        "observer_max_real",
        "controller_radius",
        "observer_radius",
        "stop_continuous",
        "stop_sampled",
        "verdict",
    } == set(rows[0])
    assert (rows[3]["verdict"], rows[3]["cut_off"], rows[3]["certified_sampled"]) == (
        "disconnects",
        [5],
        None,
    )
    assert rows[4]["verdict"] == "ok" and rows[4]["certified_sampled"] is True
    text = dr.render_design(rep)
    assert "N-1" in text and "disconnects (cuts off 5)" in text
    # Above the limit `design` skips it unless asked (--n-minus-1).
    monkeypatch.setattr(dr, "N_MINUS_1_AUTO_LIMIT", 4)
    skipped = dr.design_report(res, with_delay_margin=False, with_n_minus_1=None)
    assert skipped["n_minus_1"] is None
    assert "--n-minus-1" in dr.render_design(skipped)
    forced = dr.design_report(res, with_delay_margin=False, with_n_minus_1=True)
    assert len(forced["n_minus_1"]) == 5


def test_cli_flag() -> None:
    from rallypoint.cli.main import build_parser

    args = build_parser().parse_args(["design", "x.toml", "--n-minus-1"])
    assert args.n_minus_1 is True
    assert build_parser().parse_args(["design", "x.toml"]).n_minus_1 is False


def test_reduced_spectrum_is_the_graph_without_the_vehicle() -> None:
    # Removing vertex j: L' = L_{−j} − diag(a_·j), checked against the dense formula.
    topo = random_topology(9, 3)
    reduced, keep = without_vehicle(topo, 4)
    lap = topo.laplacian.toarray()
    expect = lap[np.ix_(keep, keep)] - np.diag(topo.adjacency.toarray()[keep, 4])
    np.testing.assert_allclose(reduced.laplacian.toarray(), expect, atol=1e-15)
