"""`rallypoint sweep` against the model (issue 24): each random cell's predicted stop
distribution, each run judged against its 90 % interval, the calibration, the figure, why
a run did not converge, and the heatmaps' captions inside their figure.

The sweep loop runs with a fake runner here; a "lockstep" fake ends every run exactly where
the model says that seed ends (what a real lockstep fleet does: tests/test_sweep.py's real
2 × 2 sweep checks that), so the calibration is a number the test can compute on its own
from :func:`stop_distribution` and :func:`stop_samples`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.legend import Legend
from matplotlib.patches import Rectangle
from matplotlib.text import Text

from rallypoint.model.margins import delayed_radius
from rallypoint.model.stop_distribution import impairment_of, stop_distribution, stop_samples
from rallypoint.report.design_checks import settling_estimate
from rallypoint.report.heatmaps import HeatmapSpec, caption_artists, plot_heatmap
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from rallypoint.sweep.grid import RunSpec, SweepMeta
from rallypoint.sweep.loop import run_sweep
from rallypoint.sweep.margin import FixedMargin, Margin
from rallypoint.sweep.prediction import SweepModel, cell_overrides
from rallypoint.sweep.results import Calibration, RunOutcome, calibration
from rallypoint.sweep.run import UpRunner
from rallypoint.sweep.stop_figure import INTERVAL_GID, stop_figure
from tests.test_sweep import FakeRunner, fake_summary, read_csv

REPO = Path(__file__).resolve().parents[1]
LEADERLESS = str(REPO / "configs" / "paper-leaderless.toml")
T_S = 0.01
MARGINS = {"hold": 41, "predict": 36, "aligned": 26}


def sweep_meta(
    losses: list[float],
    delays: list[float],
    seeds: list[int],
    *,
    duration: float = 4.0,
    policies: list[str] | None = None,
) -> SweepMeta:
    return SweepMeta(
        scenario="paper-leaderless",
        config=LEADERLESS,
        clock="lockstep",
        duration=duration,
        losses=losses,
        delays_s=delays,
        seeds=seeds,
        jitter_s=0.0,
        jobs=2,
        sample_period=T_S,
        staleness="hold",
        policies=policies,
    )


def cell_res(meta: SweepMeta, spec: RunSpec) -> Resolved:
    """The cell's scenario built here the way `up` builds it (not through the model)."""
    return resolve(load_scenario(LEADERLESS, cell_overrides(meta, spec)))


def reference(meta: SweepMeta, spec: RunSpec, samples: int, seed: int) -> Any:
    res = cell_res(meta, spec)
    imp = impairment_of(res.scenario.network, res.topology, T_S)
    policy = spec.policy or meta.staleness
    dist = stop_distribution(
        res.law, res.topology, res.initial, imp, 4.0, policy=policy, samples=samples, seed=seed
    )
    return res, imp, dist


def test_the_overrides_are_the_up_command_lines() -> None:
    meta = sweep_meta([0.3], [0.05], [7], policies=["aligned"])
    (spec,) = meta.specs()
    argv = UpRunner(LEADERLESS, Path("/nowhere"), duration=4.0).command(spec, Path("/x"))
    o = cell_overrides(meta, spec)
    assert argv[argv.index("--loss") + 1] == "0.3" and o["network.loss"] == 0.3
    assert argv[argv.index("--delay") + 1] == "50ms" and o["network.delay"] == 0.05
    assert argv[argv.index("--seed") + 1] == "7" and o["seed"] == 7
    assert argv[argv.index("--staleness") + 1] == "aligned" == o["network.staleness"]
    assert argv[argv.index("--duration") + 1] == "4" and o["timing.duration"] == 4.0
    assert o["network.jitter"] == 0.0 and o["timing.clock"] == "lockstep"


@pytest.mark.slow
def test_each_random_cell_gets_the_stop_distribution_of_seeds_none_of_the_sweeps() -> None:
    meta = sweep_meta([0.0, 0.3], [0.0, 0.05], [1, 2], policies=["hold", "aligned"])
    model = SweepModel(LEADERLESS, meta, samples=40)
    assert model.predict() == 4 and not model.errors  # the 30 % cells, both policies
    assert model.first_seed == 3 and model.seconds > 0
    for spec in meta.specs():
        got = model.stop(spec)
        if spec.loss == 0.0:  # no loss, a fixed delay at most: nothing random
            assert got is None and model.distribution(model.key(spec)) is None
            continue
        assert got is not None
        _, imp, dist = reference(meta, spec, 40, seed=3)
        d = got.distribution
        assert (d.mean, d.std, d.p05, d.p95, d.predicted) == (
            dist.mean,
            dist.std,
            dist.p05,
            dist.p95,
            dist.predicted,
        )
        assert d.stops == dist.stops and d.samples == 40 and d.first_seed == 3
        assert d.std > 1e-3  # 30 % loss: really random
        # The run's own seed: where a lockstep run of it stops, in the same vectorised pass.
        res = cell_res(meta, spec)
        (own,) = stop_samples(
            res.law, res.topology, res.initial, imp, 4.0, policy=d.policy, seeds=[spec.seed]
        )
        assert got.same_seed == pytest.approx(float(own), abs=1e-12, rel=0)
    # Hold and aligned stop apart under 30 % loss and a 50 ms delay: two distributions.
    hold = model.distribution(("hold", 0.3, 0.05))
    aligned = model.distribution(("aligned", 0.3, 0.05))
    assert hold is not None and aligned is not None
    assert abs(hold.mean - aligned.mean) > 3 * max(hold.std, aligned.std)


def lockstep_runner(model: SweepModel, shift: dict[int, float] | None = None) -> FakeRunner:
    """Every run ends where the model says its seed ends (plus ``shift[seed]``)."""

    def outcome(spec: RunSpec) -> RunOutcome:
        s = fake_summary(spec)
        p = model.stop(spec)
        assert p is not None and p.same_seed is not None
        s["reached_agreement"] = p.same_seed + (shift or {}).get(spec.seed, 0.0)
        return RunOutcome(0, s, None, wall_s=1.0)

    return FakeRunner(outcome)


def test_runs_are_judged_against_their_interval_and_the_calibration_is_their_share(
    tmp_path: Path,
) -> None:
    seeds = list(range(1, 13))
    meta = sweep_meta([0.3], [0.0], seeds)
    model = SweepModel(LEADERLESS, meta, samples=60)
    margin = FixedMargin(Margin(41, T_S, by_policy=MARGINS))
    far = {3: 10.0, 8: -10.0}  # two runs that ended nowhere near the prediction
    res = run_sweep(
        meta, lockstep_runner(model, far), tmp_path, margin_source=margin, model=model, poll_s=0
    )
    # The same numbers from the model's own functions, without the sweep.
    spec = meta.specs()[0]
    cell, imp, dist = reference(meta, spec, 60, seed=13)
    stops = stop_samples(
        cell.law, cell.topology, cell.initial, imp, 4.0, policy="hold", seeds=seeds
    )
    reached = {s: float(x) + far.get(s, 0.0) for s, x in zip(seeds, stops, strict=True)}
    inside = {s: bool(dist.p05 <= x <= dist.p95) for s, x in reached.items()}
    assert not inside[3] and not inside[8]
    assert 0 < sum(inside.values()) < 12
    assert res.calibration == Calibration(12, sum(inside.values()))

    rows = read_csv(tmp_path / "sweep.csv")
    for r in rows:
        seed = int(r["seed"])
        assert float(r["predicted_stop_p05"]) == dist.p05
        assert float(r["predicted_stop_p95"]) == dist.p95
        assert float(r["predicted_stop_mean"]) == dist.mean
        assert float(r["predicted_stop_std"]) == dist.std
        assert r["stop_in_interval"] == ("true" if inside[seed] else "false")
        assert float(r["reached_agreement"]) == pytest.approx(reached[seed], abs=1e-12)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    cal = doc["calibration"]
    assert (cal["runs"], cal["inside"]) == (12, sum(inside.values()))
    assert cal["share"] == pytest.approx(sum(inside.values()) / 12)
    assert cal["by_policy"]["hold"]["inside"] == cal["inside"]
    assert doc["stop_prediction"]["samples"] == 60 and doc["stop_prediction"]["first_seed"] == 13
    (c,) = doc["cells"]
    assert c["stop_distribution"]["p05"] == dist.p05 and c["stop_distribution"]["samples"] == 60
    assert (c["stop_judged"], c["stop_inside"]) == (12, cal["inside"])

    # The figure: the cell's bar spans its interval, drawn as errors from the stop point.
    fig = stop_figure(meta, res.records, model)
    assert fig is not None
    (bar,) = [p for p in fig.findobj(Rectangle) if p.get_gid() == INTERVAL_GID]
    assert bar.get_y() == pytest.approx(dist.p05 - dist.predicted, abs=1e-12)
    assert bar.get_height() == pytest.approx(dist.p95 - dist.p05, abs=1e-12)
    titles = " ".join(t.get_text() for t in fig.findobj(Text))
    assert f"{cal['inside']} of 12 runs" in titles


def test_the_calibration_of_an_exact_lockstep_sweep_is_about_90_percent(tmp_path: Path) -> None:
    """Lockstep runs are draws of the very distribution predicted: over 2 cells × 20 seeds
    the share inside must be consistent with 90 % (the binomial bound, 4 σ, and the
    interval's own sampling error from 100 samples)."""
    meta = sweep_meta([0.1, 0.3], [0.0], list(range(1, 21)))
    model = SweepModel(LEADERLESS, meta, samples=100)
    margin = FixedMargin(Margin(41, T_S, by_policy=MARGINS))
    res = run_sweep(
        meta, lockstep_runner(model), tmp_path, margin_source=margin, model=model, poll_s=0
    )
    cal = res.calibration
    assert cal is not None and cal.runs == 40 and cal.share is not None
    assert abs(cal.inside - 0.9 * 40) <= 4 * math.sqrt(40 * 0.9 * 0.1 + 40**2 * 0.03**2)
    assert cal.line().startswith(f"{cal.inside} of 40 runs")


def test_a_run_that_did_not_converge_says_why(tmp_path: Path) -> None:
    """4 s is shorter than settling (22 s without delay, longer under 50 ms): not settled in
    time, with design's estimate (its time constant the delayed loop's); 500 ms is beyond
    hold's margin of 41 periods: diverged; given 40 s, the undelayed fleet should have
    settled: a run that did not stays "not converged"."""

    def unconverged(spec: RunSpec) -> RunOutcome:
        s = fake_summary(spec)
        s["converged"] = False
        return RunOutcome(1, s, None, wall_s=1.0)

    margin = FixedMargin(Margin(41, T_S, by_policy=MARGINS))
    meta = sweep_meta([0.0], [0.0, 0.05, 0.5], [1])
    model = SweepModel(LEADERLESS, meta)
    res = run_sweep(
        meta, FakeRunner(unconverged), tmp_path, margin_source=margin, model=model, poll_s=0
    )
    by_delay = {r.delay_s: r for r in res.records}
    base = cell_res(meta, meta.specs()[0])
    est = settling_estimate(base)
    assert est is not None
    assert by_delay[0.0].status == "not settled in time"
    assert by_delay[0.0].settling_estimate_s == pytest.approx(est["settling_s"], rel=1e-12)
    radius = delayed_radius(base.design, base.topology, T_S, 5, "hold")
    want = est["time_constants"] * T_S / -math.log(radius) + base.scenario.criteria.settle_window
    assert want > est["settling_s"] + 5.0  # the delay slows it down: not design's 22 s
    assert by_delay[0.05].status == "not settled in time"
    assert by_delay[0.05].settling_estimate_s == pytest.approx(want, rel=1e-12)
    assert f"≈ {want:.3g} s > duration 4 s" in str(by_delay[0.05].status_reason)
    assert by_delay[0.5].status == "diverged"
    assert "50 periods > 41" in str(by_delay[0.5].status_reason)
    rows = {float(r["delay_s"]): r for r in read_csv(tmp_path / "sweep.csv")}
    assert rows[0.5]["status"] == "diverged" and rows[0.05]["status"] == "not settled in time"
    cells = {c.delay_s: c for c in res.cells}
    assert (cells[0.05].not_settled_in_time, cells[0.5].diverged) == (1, 1)

    long = sweep_meta([0.0], [0.0], [1], duration=40.0)
    res = run_sweep(
        long,
        FakeRunner(unconverged),
        tmp_path / "long",
        margin_source=margin,
        model=SweepModel(LEADERLESS, long),
        poll_s=0,
    )
    (rec,) = res.records
    assert rec.status == "not converged" and rec.status_reason is None
    assert rec.settling_estimate_s == pytest.approx(est["settling_s"], rel=1e-12)


def test_beyond_the_margin_a_run_is_not_judged_against_an_interval(tmp_path: Path) -> None:
    meta = sweep_meta([0.3], [0.3], [1, 2], policies=["aligned"])  # 30 periods > 26
    model = SweepModel(LEADERLESS, meta, samples=20)
    margin = FixedMargin(Margin(41, T_S, by_policy=MARGINS))
    res = run_sweep(
        meta, lockstep_runner(model), tmp_path, margin_source=margin, model=model, poll_s=0
    )
    assert all(r.stop_in_interval is None for r in res.records)
    assert all(r.predicted_stop_p05 is not None for r in res.records)  # still reported
    assert res.calibration == Calibration(0, 0)
    assert calibration(res.records).line() == "no run had a predicted interval"


def test_no_prediction_without_samples_or_without_a_stop_point(tmp_path: Path) -> None:
    meta = sweep_meta([0.3], [0.0], [1])
    off = SweepModel(LEADERLESS, meta, samples=0)
    assert off.predict() == 0 and off.stop(meta.specs()[0]) is None
    lf = SweepMeta(**{**meta.__dict__, "config": str(REPO / "configs/paper-leader-follower.toml")})
    leader = SweepModel(lf.config, lf, samples=10)
    assert leader.predict() == 0 and not leader.errors  # a rally point, not a stop point
    with pytest.raises(ValueError, match="samples"):
        SweepModel(LEADERLESS, meta, samples=-1)
    assert stop_figure(meta, [], off) is None


# ---------------------------------------------------------------- heatmap captions


def _inside_figure(fig: Any) -> list[str]:
    """Every text of ``fig`` (titles, labels, captions, legends) that is not inside it."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    out = []
    for artist in [*fig.findobj(Text), *fig.findobj(Legend)]:
        if isinstance(artist, Text) and (not artist.get_visible() or not artist.get_text()):
            continue
        bb = artist.get_window_extent(renderer)
        if bb.x0 < -0.5 or bb.x1 > w + 0.5 or bb.y0 < -0.5 or bb.y1 > h + 0.5:
            label = artist.get_text() if isinstance(artist, Text) else "legend"
            out.append(f"{label!r}: x {bb.x0:.0f}..{bb.x1:.0f} of {w:.0f}")
    return out


@pytest.mark.parametrize(
    ("losses", "delays", "margin_s"),
    [
        ([0.0, 0.3], [0.0, 0.05], 0.03),  # the margin's line and its legend
        ([0.0, 0.3], [0.0, 0.05], 0.26),  # above the grid: the sentence
        ([0.0, 0.3], [0.02, 0.05], 0.01),  # below it
        ([0.3], [0.05], 0.26),  # one cell
    ],
)
def test_the_margin_caption_stays_inside_a_small_heatmap(
    losses: list[float], delays: list[float], margin_s: float
) -> None:
    values = np.ones((len(delays), len(losses)))
    spec = HeatmapSpec("aligned: fraction", "converged fraction", values, lambda v, i, j: "1/1")
    fig = plot_heatmap(
        spec,
        losses,
        delays,
        margin_s=margin_s,
        margin_periods=round(margin_s / T_S),
        subtitle="paper-leaderless, lockstep, 8 s, 1 seed per cell",
        margin_policy="aligned",
    )
    (caption,) = caption_artists(fig)
    assert "predicted delay margin (aligned)" in (
        caption.get_texts()[0].get_text() if isinstance(caption, Legend) else caption.get_text()
    )
    assert _inside_figure(fig) == []
