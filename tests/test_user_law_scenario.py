"""A scenario whose ``controller`` names a user law: loading, errors, design, simulate, check.

Every law here is a small class written from the protocol (rallypoint.model.law) into
``tmp_path``, outside the repository; the CLI runs in-process (``main([...])``).
"""

from __future__ import annotations

import json
import math
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import pytest

from rallypoint.cli.main import main
from rallypoint.model.design import Controller
from rallypoint.scenario import (
    ConfigError,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from rallypoint.scenario.resolve import conventional_variant, fleet_facts, resolve

LAWS = '''
"""Test laws: a PD on the relative reading, and ways to get a law wrong."""


class PD:
    """u = -kp * zeta - kd * (zeta - zeta_prev) / T_s; shares its reading (no x, no v)."""

    shares = ("r",)

    def __init__(self, params):
        unknown = set(params) - {"kp", "kd"}
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)}")
        self.kp = float(params.get("kp", 1.0))
        self.kd = float(params.get("kd", 3.0))

    def initial(self, vehicle):
        return (0.0,), None

    def step(self, vehicle, state, inputs):
        z = inputs.reading if inputs.reading is not None else 0.0
        prev = z if state is None else state
        u = -self.kp * z - self.kd * (z - prev) / vehicle.sample_period
        return u, (z,), z


class PDPredict(PD):
    """The PD with hooks: it stops at the rally point, or at 0 (b_1 = 1, no disturbance)."""

    def predict(self, fleet):
        return 0.0 if fleet.rally_point is None else fleet.rally_point

    def design(self, fleet):
        return {"kp": self.kp, "kd": self.kd, "vehicles": fleet.n}


class NoStep:
    shares = ("r",)

    def __init__(self, params):
        pass

    def initial(self, vehicle):
        return (0.0,), None


class ListShares(PD):
    shares = ["r"]


class NeedsGain(PD):
    def __init__(self, params):
        if "gain" not in params:
            raise KeyError("gain")
        super().__init__({})


class BadPredict(PD):
    def predict(self, fleet):
        return float("nan")


class RaisingPredict(PD):
    def predict(self, fleet):
        raise ZeroDivisionError("no stop point here")


class BadDesign(PD):
    def design(self, fleet):
        return 42


class FailsAtStep(PD):
    def step(self, vehicle, state, inputs):
        if inputs.k == 3:
            raise RuntimeError("lost its way")
        return super().step(vehicle, state, inputs)
'''

FLEET = """
[graph]
kind = "path"
n = 4
absolute = [1]

[initial]
x = [1.0, 2.0, -1.0, 3.0]

[timing]
sample_period = 0.05
duration = 80.0
"""


def _scenario(tmp_path: Path, controller: str, extra: str = "", name: str = "fleet") -> Path:
    law_dir = tmp_path / "laws"
    law_dir.mkdir(exist_ok=True)
    (law_dir / "pd.py").write_text(LAWS)
    path = tmp_path / f"{name}.toml"
    extra = textwrap.dedent(extra)
    if extra and not extra.lstrip().startswith("["):  # top-level keys go before the tables
        path.write_text(f'controller = "{controller}"\n' + extra + FLEET)
    else:
        path.write_text(f'controller = "{controller}"\n' + FLEET + extra)
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# --- errors: one line, exit 2, the file and the key named ------------------------------------

BAD = [
    # (id, controller, extra scenario text, key, fragment of the message)
    ("missing-file", "laws/nope.py:PD", "", "controller", "no file"),
    ("missing-class", "laws/pd.py:Nope", "", "controller", "a class Nope"),
    ("no-step", "laws/pd.py:NoStep", "", "controller", "a method step"),
    ("shares-a-list", "laws/pd.py:ListShares", "", "controller", "tuple of names"),
    ("missing-module", "no_such_pkg_rallypoint.laws:PD", "", "controller", "no_such_pkg"),
    ("bad-syntax", "laws/pd.py:9PD", "", "controller", "'path/to/law.py:Name'"),
    ("rejected-param", "laws/pd.py:PD", "[law]\nbogus = 1\n", "law", "unknown parameters"),
    ("missing-param", "laws/pd.py:NeedsGain", "", "law", "KeyError: 'gain'"),
    ("predict-nan", "laws/pd.py:BadPredict", "", "controller", "BadPredict.predict(fleet)"),
    ("predict-raises", "laws/pd.py:RaisingPredict", "", "controller", "ZeroDivisionError"),
    ("law-with-builtin", "leaderless", "[law]\nkp = 1\n", "law", "no 'law' here"),
    (
        "design-with-user-law",
        "laws/pd.py:PD",
        "[design]\nr_c = 2.0\n",
        "design",
        "[design] applies to the built-in laws; a user law takes its parameters from [law]",
    ),
    (
        "staleness-predict",
        "laws/pd.py:PD",
        '[network]\nstaleness = "predict"\n',
        "network.staleness",
        '"hold" with a user law',
    ),
    (
        "staleness-aligned",
        "laws/pd.py:PD",
        '[network]\nstaleness = "aligned"\n',
        "network.staleness",
        "belong to the built-in law",
    ),
    ("law-not-a-table", "laws/pd.py:PD", "law = 3\n", "law", "a [law] table"),
    ("date-param", "laws/pd.py:PD", "[law]\nkp = 1979-05-27\n", "law.kp", "got date"),
    ("unknown-builtin", "leaderles", "", "controller", "or a law reference"),
]


def test_bad_cases_are_distinct() -> None:
    assert len({case[0] for case in BAD}) == len(BAD)


@pytest.mark.parametrize("command", ["design", "simulate"])
@pytest.mark.parametrize(
    ("name", "controller", "extra", "key", "fragment"), BAD, ids=[c[0] for c in BAD]
)
def test_a_bad_law_is_one_line_and_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    command: str,
    name: str,
    controller: str,
    extra: str,
    key: str,
    fragment: str,
) -> None:
    path = _scenario(tmp_path, controller, extra)
    argv = [command, str(path)]
    if command == "simulate":
        argv += ["--out", str(tmp_path / "out"), "--no-figures", "--no-rerun"]
    code, out, err = _run(argv, capsys)
    assert code == 2, (out, err)
    assert out == ""
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line, err
    assert line.startswith(f"rallypoint: error: {path}: {key}: expected "), line
    assert fragment in line, line
    assert not (tmp_path / "out").exists()  # nothing written


def test_a_file_that_raises_on_import(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _scenario(tmp_path, "laws/broken.py:PD")
    (tmp_path / "laws" / "broken.py").write_text("raise RuntimeError('boom at import')\n")
    code, _, err = _run(["design", str(path)], capsys)
    assert code == 2
    assert err.count("\n") == 1
    assert f"{path}: controller: expected {tmp_path / 'laws' / 'broken.py'} to import" in err
    assert "RuntimeError: boom at import" in err


def test_a_constructor_failing_otherwise_is_still_the_law_key(tmp_path: Path) -> None:
    path = _scenario(tmp_path, "laws/odd.py:Odd")
    (tmp_path / "laws" / "odd.py").write_text(
        "class Odd:\n    shares = ('r',)\n"
        "    def __init__(self, params):\n        raise RuntimeError('no way')\n"
        "    def initial(self, vehicle): ...\n    def step(self, vehicle, state, inputs): ...\n"
    )
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == "law" and "RuntimeError: no way" in str(info.value)


def test_a_bad_design_hook_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _scenario(tmp_path, "laws/pd.py:BadDesign")
    code, _, err = _run(["design", str(path)], capsys)
    assert code == 2
    assert f"{path}: controller: expected BadDesign.design(fleet) to return a mapping" in err
    assert err.count("\n") == 1


def test_staleness_override_with_a_user_law_names_the_override(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD")
    with pytest.raises(ConfigError) as info:
        load_scenario(path, {"network.staleness": "predict"})
    assert info.value.key == "network.staleness"
    assert "(from an override)" in str(info.value)


# --- loading and resolving -------------------------------------------------------------------


def test_the_reference_is_made_absolute_and_the_params_kept(tmp_path: Path) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD", "[law]\nkp = 2.0\nkd = 4\n")
    scn = load_scenario(path)
    assert scn.controller == "laws/pd.py:PD"  # as written
    assert scn.law_ref == f"{(tmp_path / 'laws' / 'pd.py').resolve()}:PD"
    assert scn.law_params == {"kp": 2.0, "kd": 4}
    assert scn.is_user_law
    builtin = scenario_from_dict({"controller": "leaderless", "graph": {"kind": "path", "n": 3}})
    assert builtin.law_ref is None and builtin.law_params == {} and not builtin.is_user_law


def test_a_module_reference_loads_from_the_python_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "site" / "rp_test_user_laws"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "pd.py").write_text(LAWS)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    try:
        path = _scenario(tmp_path, "rp_test_user_laws.pd:PD")
        scn = load_scenario(path)
        assert scn.law_ref == "rp_test_user_laws.pd:PD"  # a module reference is unchanged
        code, out, _ = _run(["design", str(path)], capsys)
        assert code == 0 and "user law PD" in out
    finally:
        for mod in [m for m in sys.modules if m.startswith("rp_test_user_laws")]:
            del sys.modules[mod]


def test_resolve_builds_the_plant_only_and_the_law(tmp_path: Path) -> None:
    res = resolve(load_scenario(_scenario(tmp_path, "laws/pd.py:PD", "[law]\nkp = 2.0\n")))
    d = res.design
    assert res.user_law is not None and type(res.user_law).__name__ == "PD"
    assert res.law_name == "PD"
    assert d.controller is Controller.LEADERLESS  # no [leader]
    assert (d.alpha_v, d.k_cx, d.k_cv) == (0.0, 0.0, 0.0)
    assert d.K_cd.shape == (1,) and not d.K_cd.any()
    assert d.K_o.shape == (3,) and not d.K_o.any()
    assert not res.law.K_cd.any()  # the plant's sampled law applies no gain either
    assert d.certification.modes_checked == 0
    assert math.isnan(d.certification.controller_max_real)
    assert d.spectra.lambda2 == pytest.approx(2 - math.sqrt(2))
    assert res.predicted_stop is None and res.predicted_stop_continuous is None
    facts = fleet_facts(res)
    assert facts.n == 4 and facts.absolute == (1,) and facts.params == {"kp": 2.0}
    assert facts.edges == ((1, 2, 1.0), (2, 3, 1.0), (3, 4, 1.0))
    assert facts.x == (1.0, 2.0, -1.0, 3.0) and facts.rally_point is None
    assert facts.sample_period == 0.05 and facts.duration == 80.0
    # the built-in baseline on the same fleet, for --compare conventional
    conv = resolve(conventional_variant(res.scenario))
    assert conv.user_law is None and conv.design.controller is Controller.CONVENTIONAL


def test_a_leader_makes_the_plant_leader_follower_and_reaches_predict(tmp_path: Path) -> None:
    extra = '[leader]\nprofile = "constant"\nx0 = 5.0\n'
    res = resolve(load_scenario(_scenario(tmp_path, "laws/pd.py:PDPredict", extra)))
    assert res.design.controller is Controller.LEADER_FOLLOWER
    assert res.profile is not None
    assert fleet_facts(res).rally_point == 5.0
    assert res.predicted_stop == 5.0  # the law's own predict, given the rally point


def test_scenario_to_dict_round_trips_a_user_law(tmp_path: Path) -> None:
    extra = """
    [leader]
    profile = "constant"
    x0 = 2.5

    [law]
    kp = 1.5
    kd = 3

    [law.extra]
    name = "x"
    "odd key" = [true, false]
    matrix = [[1.0, 2.0], [3.0, 4.0]]

    [[law.extra.items]]
    b = 2
    """
    (tmp_path / "laws").mkdir()
    (tmp_path / "laws" / "anything.py").write_text(
        "class Any:\n    shares = ('r',)\n    def __init__(self, params): self.params = params\n"
        "    def initial(self, vehicle): return (0.0,), None\n"
        "    def step(self, vehicle, state, inputs): return 0.0, (0.0,), None\n"
    )
    path = tmp_path / "fleet.toml"
    path.write_text('controller = "laws/anything.py:Any"\n' + FLEET + textwrap.dedent(extra))
    scn = load_scenario(path)
    data = scenario_to_dict(scn)
    assert data["controller"] == scn.law_ref  # absolute: a run directory re-loads it
    assert data["law"] == scn.law_params and "design" not in data
    run_dir = tmp_path / "runs" / "r1"
    run_dir.mkdir(parents=True)
    again = scenario_from_dict(data, str(run_dir / "config.toml"))
    assert again == replace(scn, controller=scn.law_ref, source=str(run_dir / "config.toml"))
    (run_dir / "config.toml").write_text(scenario_to_toml(scn))
    reread = load_scenario(run_dir / "config.toml")
    assert replace(reread, source=scn.source, name=scn.name) == replace(scn, controller=scn.law_ref)
    assert reread.law_params["extra"]["items"] == [{"b": 2}]
    # a built-in law's dict is unchanged: a [design], no [law]
    builtin = scenario_to_dict(resolve(conventional_variant(scn)).scenario)
    assert "design" in builtin and "law" not in builtin and builtin["controller"] == "conventional"


# --- design --------------------------------------------------------------------------------


def test_design_without_hooks_says_no_prediction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD", "[law]\nkp = 1.0\n")
    code, out, err = _run(["design", str(path)], capsys)
    assert code == 0, err
    assert err == ""
    assert "user law PD" in out
    assert str((tmp_path / "laws" / "pd.py").resolve()) in out
    assert "kp = 1" in out
    assert "no design hook: the scenario's [law] gives its gains" in out
    assert "predicted stop: no prediction" in out
    assert "not computed for a user law" in out
    code, out, _ = _run(["design", str(path), "--json"], capsys)
    assert code == 0
    rep = json.loads(out)
    assert rep["law"]["ref"].endswith("pd.py:PD") and rep["law"]["params"] == {"kp": 1.0}
    assert rep["law"]["design"] is None and rep["law"]["class"] == "PD"
    assert rep["predicted_stop"] is None and rep["predicted_agreement"] is None
    assert rep["controller"] == "laws/pd.py:PD"
    assert rep["certification"] is None and rep["delay_margins"] is None


def test_design_with_hooks_prints_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    extra = '[leader]\nprofile = "constant"\nx0 = 7.25\n[law]\nkd = 2.5\n'
    path = _scenario(tmp_path, "laws/pd.py:PDPredict", extra)
    code, out, _ = _run(["design", str(path)], capsys)
    assert code == 0
    assert "predicted stop: 7.250000 (the law's predict)" in out
    assert "kd = 2.5" in out and "vehicles = 4" in out
    assert "no design hook" not in out
    code, out, _ = _run(["design", str(path), "--json"], capsys)
    rep = json.loads(out)
    assert rep["law"]["design"] == {"kp": 1.0, "kd": 2.5, "vehicles": 4}
    assert rep["predicted_stop"] == 7.25


# --- simulate -------------------------------------------------------------------------------


@pytest.mark.slow
def test_simulate_a_user_law_without_prediction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD")
    out_dir = tmp_path / "out"
    code, out, err = _run(["simulate", str(path), "--out", str(out_dir), "--no-rerun"], capsys)
    assert code == 0, (out, err)
    assert "no prediction" in out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["controller"] == "laws/pd.py:PD"
    assert summary["law"] == "PD"
    assert summary["predicted_agreement"] is None
    assert summary["stop_error"] is None
    assert summary["predicted_agreement_continuous"] is None
    assert summary["converged"] is True  # spread and speed alone
    assert summary["steps"] == 1600
    assert abs(summary["reached_agreement"]) < 1e-3
    # the estimates are NaN (the law shares no x, v): the figures still render
    assert summary["figures"] == ["states.png", "disturbances.png", "convergence.png"]
    for name in summary["figures"]:
        assert (out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_a_user_law_with_predict(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PDPredict")
    out_dir = tmp_path / "out"
    argv = ["simulate", str(path), "--out", str(out_dir), "--no-rerun", "--no-figures", "--json"]
    code, out, _ = _run(argv, capsys)
    assert code == 0
    summary = json.loads(out)
    assert summary["law"] == "PDPredict"
    assert summary["predicted_agreement"] == 0.0
    assert summary["stop_error"] is not None and summary["stop_error"] < 1e-3


def test_simulate_a_law_that_fails_at_a_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:FailsAtStep")
    argv = ["simulate", str(path), "--out", str(tmp_path / "out"), "--no-rerun", "--no-figures"]
    code, _, err = _run(argv, capsys)
    assert code == 1
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "law FailsAtStep failed at step 3" in err and "lost its way" in err


def test_simulate_compare_conventional_with_a_user_law(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD")
    argv = ["simulate", str(path), "--out", str(tmp_path / "out"), "--no-rerun", "--no-figures"]
    code, out, _ = _run([*argv, "--compare", "conventional", "--json"], capsys)
    assert code == 0
    summary = json.loads(out)
    assert summary["law"] == "PD" and summary["compare"]["controller"] == "conventional"


# --- check ----------------------------------------------------------------------------------


def test_check_skips_the_paper_law_checks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario(tmp_path, "laws/pd.py:PD", '[supervision]\nvehicle = "continue"\n')
    code, out, err = _run(["check", str(path), "--runs", str(tmp_path / "runs")], capsys)
    assert code == 0, (out, err)
    assert "user law PD" in out
    for name in ("sample period", "delay", "duration", "continue"):
        (line,) = [ln for ln in out.splitlines() if ln[6:].startswith(f"{name}:")]
        assert line.startswith("ok ") and "not computed for a user law" in line, line
