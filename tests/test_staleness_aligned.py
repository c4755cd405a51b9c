"""The ``aligned`` staleness policy's plumbing: scenario, CLI, brief, the vehicle's history."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rallypoint.fleet.network_plan import aligned_fields, history_size
from rallypoint.model.stationary_law import MARGIN_PERIODS, MAX_HISTORY, OwnHistory
from rallypoint.scenario import ConfigError, load_scenario
from rallypoint.scenario.schema import LinkImpairment, NetworkSpec

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"


def test_scenario_accepts_aligned_for_leaderless_and_conventional() -> None:
    for name in ("paper-leaderless", "paper-conventional"):
        scn = load_scenario(CONFIGS / f"{name}.toml", {"network.staleness": "aligned"})
        assert scn.network.staleness == "aligned"


def test_scenario_rejects_aligned_for_leader_follower() -> None:
    with pytest.raises(ConfigError) as err:
        load_scenario(CONFIGS / "paper-leader-follower.toml", {"network.staleness": "aligned"})
    assert err.value.key == "network.staleness"
    assert "leader_follower" in str(err.value) and "\n" not in str(err.value)


def test_up_with_aligned_leader_follower_is_a_one_line_exit_2(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "rallypoint.cli.main", "up"]
    cmd += [str(CONFIGS / "paper-leader-follower.toml"), "--staleness", "aligned"]
    cmd += ["--no-dashboard", "--runs", str(tmp_path / "runs")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "network.staleness" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_history_covers_the_configured_delay_and_jitter() -> None:
    ts = 0.01
    assert history_size(NetworkSpec(), ts) == 1 + MARGIN_PERIODS
    assert history_size(NetworkSpec(delay=0.05, jitter=0.02), ts) == 7 + 1 + MARGIN_PERIODS
    # A per-link override longer than the default counts; normal jitter is unbounded: 4σ.
    link = LinkImpairment(src=1, dst=2, delay=0.1, jitter=0.01, jitter_distribution="normal")
    assert history_size(NetworkSpec(links=(link,)), ts) == 14 + 1 + MARGIN_PERIODS
    assert history_size(NetworkSpec(delay=1e3), ts) == MAX_HISTORY


def test_own_history_pairs_by_stamp_and_counts_fallbacks() -> None:
    h = OwnHistory(4)
    for k in range(10):
        h.record(k, [float(k), 10.0 * k, 0.0])
    h.record(-1, [1e9, 1e9])  # the warm-up step is not a stamp
    # Neighbour estimates stamped 8 and 9: own estimates 8 and 9 (not the current 100).
    sx, sv = h.consensus_terms([(1.0, 2.0, 3.0, 8), (2.0, 1.0, 1.0, 9)], 100.0, 1000.0)
    assert (sx, sv) == (1.0 * (8 - 2) + 2.0 * (9 - 1), 1.0 * (80 - 3) + 2.0 * (90 - 1))
    assert h.fallbacks == 0
    # Stamp 5 has been overwritten (ring of 4): hold-last for that term, counted.
    sx, sv = h.consensus_terms([(1.0, 2.0, 3.0, 5)], 100.0, 1000.0)
    assert (sx, sv) == (98.0, 997.0) and h.fallbacks == 1


def test_lag_is_the_network_wide_worst_delay() -> None:
    ts = 0.01
    plain = NetworkSpec(delay=0.05, staleness="aligned")
    assert aligned_fields(plain, ts, "lockstep") == {
        "aligned_history": 5 + 1 + MARGIN_PERIODS,
        "aligned_lag": 5,
    }
    # Realtime: one more period for the real network and the sender's step.
    assert aligned_fields(plain, ts, "realtime")["aligned_lag"] == 6
    jittery = NetworkSpec(delay=0.05, jitter=0.02, staleness="aligned")
    assert aligned_fields(jittery, ts, "lockstep")["aligned_lag"] == 7
    # One slow link sets the lag of every vehicle (both ends of an edge must agree).
    slow = LinkImpairment(src=4, dst=5, delay=0.12)
    spec = NetworkSpec(delay=0.05, links=(slow,), staleness="aligned")
    assert aligned_fields(spec, ts, "lockstep")["aligned_lag"] == 12
    assert aligned_fields(NetworkSpec(delay=0.05), ts, "lockstep") == {
        "aligned_history": 0,
        "aligned_lag": 0,
    }


def test_aligned_leaves_every_edge_out_until_step_l_then_pairs_by_stamp() -> None:
    from rallypoint.model.law import Heard, Inputs
    from rallypoint.model.stationary_law import StationaryLaw, params_of, vehicles_of
    from rallypoint.scenario.resolve import resolve

    res = resolve(load_scenario(CONFIGS / "paper-leaderless.toml"))
    law = StationaryLaw(params_of(res.law, "aligned", aligned_lag=3, aligned_history=8))
    me = vehicles_of(res.topology, res.law, res.initial, leader=False)[0]
    _, state = law.initial(me)
    kern = law.kernel
    share = (1.5, -2.0, 0.0, 0.0)
    for k in range(3):  # before step L = 3 the consensus terms hold no edge at all
        est = state.est
        u, _, state = law.step(me, state, Inputs(k, 0.1, 0, [Heard(2, 1.0, share, 0)], None))
        assert u == kern.control(est[1], est[2:], 0.0, 0.0)
    own0 = state.own
    assert own0 is not None
    est = state.est
    lagged = (0.5, 0.25, 0.0, 0.0)  # neighbour 2's share stamped 0 = k − L
    heard = [Heard(2, 1.0, share, 0, lagged, 0)]
    u, _, state = law.step(me, state, Inputs(3, 0.1, 0, heard, None))
    x0, v0 = res.initial.observer[0][:2]  # own estimate stamped 0, paired with it
    assert u == kern.control(est[1], est[2:], 1.0 * (x0 - 0.5), 1.0 * (v0 - 0.25))
    assert law.counters(state) == {"predicted_uses": 0, "aligned_fallbacks": 0}


def test_briefs_carry_the_history_only_for_aligned() -> None:
    from rallypoint.fleet.assemble import build_briefs
    from rallypoint.runtime.briefs import RunInfo
    from rallypoint.scenario.resolve import resolve

    for policy, expect in (("hold", 0), ("aligned", 5 + 1 + MARGIN_PERIODS)):
        scn = load_scenario(
            CONFIGS / "paper-leaderless.toml",
            {"network.staleness": policy, "network.delay": "50ms"},
        )
        res = resolve(scn)
        run = RunInfo("f", 5, 0.01, 100, "lockstep", 1.0, {}, False)
        _, vehicles, _ = build_briefs(res, run)
        assert {v.aligned_history for v in vehicles} == {expect}
        assert {v.aligned_lag for v in vehicles} == {5 if policy == "aligned" else 0}
        assert {v.staleness for v in vehicles} == {policy}


@pytest.mark.slow
def test_design_reports_margins_and_delayed_stop_points_per_policy() -> None:
    from rallypoint.report.design_report import design_report, render_design
    from rallypoint.scenario.resolve import resolve

    scn = load_scenario(CONFIGS / "paper-leaderless.toml", {"network.delay": "50ms"})
    rep = design_report(resolve(scn))
    margins = rep["delay_margins"]
    assert set(margins) == {"hold", "predict", "aligned"}
    assert rep["delay_margin_periods"] == margins["hold"] == 41
    assert margins["aligned"] is not None and margins["aligned"] < margins["hold"]
    assert rep["configured_delay_periods"] == 5 and rep["configured_delay_is_fixed"]
    stops = rep["predicted_agreement_delayed"]
    assert stops["aligned"] == pytest.approx(rep["predicted_agreement"], abs=1e-9)
    assert stops["hold"] == pytest.approx(36.25146, abs=1e-5)  # the delayed reference's
    text = render_design(rep)
    assert f"aligned {margins['aligned']}" in text
    assert "5 periods (50 ms) on every link" in text and f"aligned {stops['aligned']:.6f}" in text
    # No delay configured: no delayed line; the leader-follower fleet: no delayed stop points.
    assert "on every link" not in render_design(
        design_report(
            resolve(load_scenario(CONFIGS / "paper-leaderless.toml")), with_delay_margin=False
        )
    )
    lf = design_report(
        resolve(load_scenario(CONFIGS / "paper-leader-follower.toml", {"network.delay": "50ms"})),
        with_delay_margin=False,
    )
    assert lf["predicted_agreement_delayed"] is None and lf["delay_margins"] is None


def test_mailbox_peek_is_take_without_counting() -> None:
    from rallypoint.runtime.mailbox import NewestMailbox

    box: NewestMailbox[str] = NewestMailbox(depth=4)
    for k in (1, 2, 4):
        box.put("j", k, f"v{k}", 0)
    hit = box.peek("j", 3)
    assert hit is not None and (hit.k, hit.value) == (2, "v2")
    assert box.peek("j", 0) is None
    assert box.counters("j").used == 0
    taken = box.take("j", 3, 0)
    assert taken is not None and taken.k == 2 and box.counters("j").used == 1
