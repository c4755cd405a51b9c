"""`rallypoint design` under random loss: the stop point's distribution per policy, and which
policy to pick (report/stop_report.py over model/stop_distribution.py)."""

from __future__ import annotations

import json

import pytest

from rallypoint.cli.main import main
from rallypoint.model.stop_distribution import impairment_of, stop_samples
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config

PAPER = config("paper-leaderless")


def _design(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    code = main(["design", PAPER, "--json", "--no-delay-margin", *args])
    assert code == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out)
    return out


@pytest.mark.slow
def test_design_gives_the_stop_distribution_under_loss_and_picks_a_policy(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rep = _design(capsys, "--loss", "0.3", "--stop-samples", "24")
    d = rep["predicted_stop_distribution"]
    assert isinstance(d, dict) and d["policy"] == "hold" and d["samples"] == 24
    # its samples are the lockstep runs of seeds 0..23 (model/stop_distribution.py)
    res = resolve(load_scenario(PAPER, {"network.loss": 0.3}))
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    stops = stop_samples(
        res.law, res.topology, res.initial, imp, 40.0, policy="hold", seeds=range(24)
    )
    assert d["mean"] == pytest.approx(float(stops.mean()), abs=1e-12)
    assert d["p05"] < d["mean"] < d["p95"] and d["std"] > 0
    # hold is biased under loss, aligned is not: aligned has the smaller rms error here
    dists = rep["stop_distributions"]
    assert isinstance(dists, dict)
    assert dists["hold"]["mean_error"] < -0.2 < dists["aligned"]["mean_error"]
    assert rep["recommended_policy"] == "aligned"
    ranking = rep["policy_ranking"]
    assert isinstance(ranking, list) and ranking[0]["policy"] == "aligned"


@pytest.mark.slow
def test_without_random_faults_design_says_nothing_new_and_the_numbers_stay(
    capsys: pytest.CaptureFixture[str],
) -> None:
    plain = _design(capsys)
    delayed = _design(capsys, "--delay", "20ms")  # a fixed delay: exact, not random
    assert plain["predicted_stop_distribution"] is None
    assert delayed["predicted_stop_distribution"] is None
    lossy = _design(capsys, "--loss", "0.1", "--stop-samples", "4")
    for key in ("gains", "spectra", "certification", "predicted_agreement", "sample_period"):
        assert lossy[key] == plain[key], key


@pytest.mark.parametrize(
    ("args", "what"),
    [
        (["--loss", "1.5"], "network.loss: expected a number in [0, 1)"),
        (["--delay", "-5ms"], "--delay: expected a duration >= 0"),
        (["--staleness", "never"], "--staleness: invalid choice"),
        (["--stop-samples", "-1"], "--stop-samples: expected an int >= 0"),
    ],
)
def test_bad_impairment_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], args: list[str], what: str
) -> None:
    try:
        code = main(["design", PAPER, *args])
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == 2 and what in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if "error" in line]) == 1


@pytest.mark.slow
def test_check_prints_the_runs_stop_distribution(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["check", PAPER, "--loss", "0.3", "--clock", "lockstep", "--json"])
    doc = json.loads(capsys.readouterr().out)
    d = doc["predicted_stop_distribution"]
    assert code == 0 and d["policy"] == "hold" and d["samples"] == 100
    assert d["mean_error"] < -0.2  # hold under 30 % loss stops short (the table above)
    main(["check", PAPER, "--clock", "lockstep", "--json"])
    assert json.loads(capsys.readouterr().out)["predicted_stop_distribution"] is None
