"""The example laws of examples/laws/: each ``step`` as a plain function, the parameter
checks, and the closed loop of their scenarios simulated here in numpy (no transport).

The simulation is the sampled loop of docs/algorithm.md §6 with the plant integrated
exactly (a double integrator with u and a constant d held over the period), the reading
ζ[k] = H y[k] computed from the true state, and every vehicle's law called as the runtime
calls it: ``initial``, then ``step`` for k = 0 … steps − 1 with the neighbours' shares
stamped k.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rallypoint.model.law import FleetFacts, Heard, Inputs, Law, Vehicle
from rallypoint.plugin.law_loader import LawRefError, build_law

LAWS = Path(__file__).resolve().parent.parent / "examples" / "laws"
PD_TOML = LAWS / "pd-consensus.toml"
PID_TOML = LAWS / "integral-consensus.toml"
PAPER_TOML = LAWS.parent.parent / "configs" / "paper-leaderless.toml"


def scenario(path: Path) -> dict[str, Any]:
    with path.open("rb") as f:
        return tomllib.load(f)


def law_of(path: Path, **params: Any) -> Any:
    """The scenario's law, built as the loader builds it (its ``[law]`` table, or params);
    Any, so that a test may read its gains and hooks."""
    doc = scenario(path)
    target, name = doc["controller"].split(":")
    return build_law(f"{path.parent / target}:{name}", params or doc["law"])


def vehicle(i: int = 1, ts: float = 0.01) -> Vehicle:
    return Vehicle(id=i, neighbours=((2, 1.0),), b=1.0, sample_period=ts, g1=1.0, g2=0.0)


def inputs(k: int, reading: float | None, age: int = 0, heard: tuple[Heard, ...] = ()) -> Inputs:
    return Inputs(k=k, reading=reading, reading_age=age, heard=heard, reference=None)


# ------------------------------------------------------------------ the scenario files


@pytest.mark.parametrize("path", [PD_TOML, PID_TOML])
def test_the_scenarios_are_the_paper_fleet_with_a_law_table(path: Path) -> None:
    doc, paper = scenario(path), scenario(PAPER_TOML)
    target, name = doc["controller"].split(":")
    assert (path.parent / target).is_file() and name.isidentifier()
    assert "design" not in doc and isinstance(doc["law"], dict)
    for section in ("vehicle", "graph", "disturbance", "initial"):
        assert doc[section] == paper[section], section
    assert doc["timing"]["sample_period"] == paper["timing"]["sample_period"]
    law = law_of(path)
    assert isinstance(law, Law) and law.shares


def test_the_integral_scenario_adds_ki_to_the_pd_gains() -> None:
    pd, pid = scenario(PD_TOML)["law"], scenario(PID_TOML)["law"]
    assert {k: v for k, v in pid.items() if k != "ki"} == pd


# ------------------------------------------------------------------ step by hand


def test_pd_step_by_hand() -> None:
    law = law_of(PD_TOML, kp=4.0, kd=6.0)
    me = vehicle()
    share, state = law.initial(me)
    assert share == (0.0, 0.0)
    # no reading yet: nothing to do, nothing learned
    u, share, state2 = law.step(me, state, inputs(0, None))
    assert (u, share, state2) == (0.0, (0.0, 0.0), state)
    # the first reading: no rate yet, u = -kp·ζ
    u, share, state = law.step(me, state, inputs(0, 2.0))
    assert u == pytest.approx(-8.0) and share == (2.0, 0.0)
    # the next: rate (1.5 - 2.0) / 0.01 = -50, u = -4·1.5 + 6·50 = 294
    u, share, state = law.step(me, state, inputs(1, 1.5))
    assert u == pytest.approx(294.0) and share == pytest.approx((1.5, -50.0))
    # the same reading again (one period old): the rate is held, so is u
    u, share, state = law.step(me, state, inputs(2, 1.5, age=1))
    assert u == pytest.approx(294.0) and share == pytest.approx((1.5, -50.0))
    # a new one three periods after the last: rate (1.0 - 1.5) / 0.03, u = -4 + 100 = 96
    u, share, state = law.step(me, state, inputs(4, 1.0))
    assert u == pytest.approx(96.0) and share == pytest.approx((1.0, -50.0 / 3))


def test_pid_step_by_hand() -> None:
    law = law_of(PID_TOML, kp=4.0, kd=6.0, ki=1.0)
    me = vehicle(ts=0.01)
    share, state = law.initial(me)
    assert share == (0.0, 0.0)
    u, share, state2 = law.step(me, state, inputs(0, None))
    assert (u, share, state2) == (0.0, (0.0, 0.0), state)
    # I = 0.01·2 = 0.02; u = -4·2 - 0 - 0.02
    u, share, state = law.step(me, state, inputs(0, 2.0))
    assert u == pytest.approx(-8.02) and share == pytest.approx((2.0, 0.02))
    # I = 0.02 + 0.015 = 0.035; rate -50; u = -6 + 300 - 0.035
    u, share, state = law.step(me, state, inputs(1, 1.5))
    assert u == pytest.approx(293.965) and share == pytest.approx((1.5, 0.035))
    # a held reading is still integrated (it is the best the vehicle knows): I = 0.05
    u, share, state = law.step(me, state, inputs(2, 1.5, age=1))
    assert u == pytest.approx(-6.0 + 300.0 - 0.05) and share == pytest.approx((1.5, 0.05))


@pytest.mark.parametrize(("path", "params"), [(PD_TOML, {}), (PID_TOML, {})])
def test_the_neighbours_shares_do_not_change_u(path: Path, params: dict[str, Any]) -> None:
    """Both laws act on the reading alone: a neighbour missing from ``heard`` (never heard,
    gone, or lost this step) changes nothing."""
    law = law_of(path)
    me = Vehicle(id=1, neighbours=((2, 1.0), (3, 1.0)), b=0.0, sample_period=0.01, g1=1, g2=0)
    heard = (Heard(2, 1.0, (5.0, 1.0), 0), Heard(3, 1.0, (-7.0, 2.0), 3))
    runs = []
    for neighbours in (heard, heard[:1], ()):
        _, state = law.initial(me)
        out = []
        for k, z in enumerate((3.0, 2.5, 2.0)):
            u, share, state = law.step(me, state, inputs(k, z, heard=neighbours))
            out.append((u, share))
        runs.append(out)
    assert runs[0] == runs[1] == runs[2]


# ------------------------------------------------------------------ parameters


@pytest.mark.parametrize("path", [PD_TOML, PID_TOML])
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"kp": None}, "kp: missing"),
        ({"kd": -1.0}, "kd: expected a number > 0, got -1.0"),
        ({"kp": 0}, "kp: expected a number > 0, got 0"),
        ({"kd": "6"}, "kd: expected a number > 0, got '6'"),
        ({"kp": True}, "kp: expected a number > 0, got True"),
        ({"kd": math.nan}, "kd: expected a number > 0, got nan"),
        ({"kp": math.inf}, "kp: expected a number > 0, got inf"),
        ({"kq": 1.0}, "unknown parameter 'kq'"),
    ],
)
def test_bad_parameters_are_rejected_by_name(
    path: Path, change: dict[str, Any], message: str
) -> None:
    params = dict(scenario(path)["law"])
    for key, value in change.items():
        if value is None:
            del params[key]
        else:
            params[key] = value
    with pytest.raises(LawRefError) as caught:
        law_of(path, **params)
    assert caught.value.key == "law"
    assert message in caught.value.got
    assert isinstance(caught.value.__cause__, ValueError)


def test_the_integral_law_needs_ki() -> None:
    with pytest.raises(LawRefError, match="ki: missing"):
        law_of(PID_TOML, kp=4.0, kd=6.0)
    # integer gains are numbers
    assert law_of(PID_TOML, kp=4, kd=6, ki=1).ki == 1.0


# ------------------------------------------------------------------ the closed loop


class Fleet:
    """A scenario's fleet as numbers: H = L + B, the initial state, the disturbances."""

    def __init__(self, path: Path) -> None:
        doc = scenario(path)
        self.edges = [
            (int(e[0]), int(e[1]), float(e[2]) if len(e) > 2 else 1.0)
            for e in doc["graph"]["edges"]
        ]
        self.absolute = tuple(doc["graph"]["absolute"])
        self.x0 = np.array(doc["initial"]["x"], dtype=float)
        self.v0 = np.array(doc["initial"]["v"], dtype=float)
        self.d = np.array(doc["disturbance"]["values"], dtype=float)
        self.n = len(self.x0)
        self.g1, self.g2 = doc["vehicle"]["g1"], doc["vehicle"]["g2"]
        self.ts = doc["timing"]["sample_period"]
        self.duration = doc["timing"]["duration"]
        L = np.zeros((self.n, self.n))
        for i, j, a in self.edges:
            L[i - 1, j - 1] -= a
            L[j - 1, i - 1] -= a
            L[i - 1, i - 1] += a
            L[j - 1, j - 1] += a
        self.b = np.array([1.0 if i + 1 in self.absolute else 0.0 for i in range(self.n)])
        self.H = L + np.diag(self.b)

    def vehicles(self) -> list[Vehicle]:
        out = []
        for i in range(1, self.n + 1):
            nb = tuple((q if p == i else p, a) for p, q, a in self.edges if i in (p, q))
            out.append(
                Vehicle(i, nb, float(self.b[i - 1]), self.ts, self.g1, self.g2, estimate0=())
            )
        return out

    def facts(self, **changes: Any) -> FleetFacts:
        base: dict[str, Any] = {
            "n": self.n,
            "edges": tuple(self.edges),
            "absolute": self.absolute,
            "g1": self.g1,
            "g2": self.g2,
            "sample_period": self.ts,
            "duration": self.duration,
            "x": tuple(self.x0),
            "v": tuple(self.v0),
            "z": tuple((float(c),) for c in self.d),
            "S_d": ((0.0,),),
            "C_d": (1.0,),
        }
        return FleetFacts(**(base | changes))


def closed_loop(path: Path) -> dict[str, Any]:
    """The scenario's fleet under its law for its duration: the last state and the first time
    after which the default criteria (spread < 0.05, max |v| < 1e-3) held to the end."""
    fleet, law = Fleet(path), law_of(path)
    ts, H, d = fleet.ts, fleet.H, fleet.d
    cars = fleet.vehicles()
    x, v = fleet.x0.copy(), fleet.v0.copy()
    shares, states = zip(*(law.initial(car) for car in cars), strict=True)
    shares, states = list(shares), list(states)
    steps = round(fleet.duration / ts)
    inside_since, peak = None, 0.0
    for k in range(steps):
        reading = H @ (fleet.g1 * x + fleet.g2 * v)
        u = np.zeros(fleet.n)
        new_shares = list(shares)
        for i, car in enumerate(cars):
            heard = tuple(Heard(j, a, shares[j - 1], 0) for j, a in car.neighbours)
            u[i], new_shares[i], states[i] = law.step(
                car, states[i], Inputs(k, float(reading[i]), 0, heard, None)
            )
        shares = new_shares
        acc = u + d
        x, v = x + ts * v + ts * ts / 2 * acc, v + ts * acc
        peak = max(peak, float(np.abs(x).max()))
        inside = float(np.ptp(x)) < 0.05 and float(np.abs(v).max()) < 1e-3
        if not inside:
            inside_since = None
        elif inside_since is None:
            inside_since = (k + 1) * ts
    return {
        "x": x,
        "v": v,
        "spread": float(np.ptp(x)),
        "speed": float(np.abs(v).max()),
        "settled_at": inside_since,
        "peak": peak,
        "states": states,
        "fleet": fleet,
        "law": law,
    }


@pytest.fixture(scope="module")
def pd_run() -> dict[str, Any]:
    return closed_loop(PD_TOML)


@pytest.fixture(scope="module")
def pid_run() -> dict[str, Any]:
    return closed_loop(PID_TOML)


def test_pd_comes_to_rest_apart_where_its_springs_balance_the_pushes(pd_run: dict) -> None:
    fleet, law = pd_run["fleet"], pd_run["law"]
    # bounded, and at rest ...
    assert pd_run["peak"] < 100.0
    assert pd_run["speed"] < 1e-3
    # ... but not at one point: kp·H x = d, x = H⁻¹d / kp (2.66 … 6.36, spread 3.70)
    rest = np.linalg.solve(fleet.H, fleet.d) / law.kp
    np.testing.assert_allclose(pd_run["x"], rest, atol=1e-6)
    assert pd_run["spread"] == pytest.approx(3.7045, abs=1e-3)
    assert pd_run["spread"] > 0.05
    assert pd_run["settled_at"] is None


def test_pid_rejects_the_disturbances_and_gathers_at_zero(pid_run: dict) -> None:
    fleet = pid_run["fleet"]
    assert pid_run["peak"] < 100.0
    assert pid_run["spread"] < 0.05 and pid_run["speed"] < 1e-3
    assert pid_run["settled_at"] is not None and pid_run["settled_at"] < 0.6 * fleet.duration
    # where the absolute sensors read zero; ki·I has learned each vehicle's push d
    np.testing.assert_allclose(pid_run["x"], 0.0, atol=1e-5)
    law = pid_run["law"]
    integrals = np.array([state[3] for state in pid_run["states"]])
    np.testing.assert_allclose(law.ki * integrals, fleet.d, atol=1e-5)
    assert law.predict(fleet.facts()) == 0.0


def _spectral_radius(fleet: Fleet, kp: float, kd: float, ki: float | None) -> float:
    """The sampled loop per mode of H, built here independently of the laws: state
    (x, v, x[k−1]) for PD, plus the integral of the reading for PID (g1 = 1, g2 = 0)."""
    ts, rho = fleet.ts, 0.0
    for mu in np.linalg.eigvalsh(fleet.H):
        if ki is None:
            A = np.array([[1, ts, 0], [0, 1, 0], [1, 0, 0]], dtype=float)
            B = np.array([ts * ts / 2, ts, 0])
            K = np.array([-kp * mu - kd * mu / ts, 0, kd * mu / ts])
        else:
            A = np.array([[1, ts, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [ts * mu, 0, 0, 1]])
            B = np.array([ts * ts / 2, ts, 0, 0])
            K = np.array([-kp * mu - kd * mu / ts - ki * ts * mu, 0, kd * mu / ts, -ki])
        rho = max(rho, float(np.abs(np.linalg.eigvals(A + np.outer(B, K))).max()))
    return rho


def test_both_sampled_loops_are_stable_and_design_says_so() -> None:
    fleet = Fleet(PID_TOML)
    pd, pid = scenario(PD_TOML)["law"], scenario(PID_TOML)["law"]
    rho_pd = _spectral_radius(fleet, pd["kp"], pd["kd"], None)
    rho_pid = _spectral_radius(fleet, pid["kp"], pid["kd"], pid["ki"])
    assert rho_pd == pytest.approx(0.99322, abs=1e-5)  # time constant 1.47 s
    assert rho_pid == pytest.approx(0.99663, abs=1e-5)  # 2.96 s
    facts = law_of(PID_TOML).design(fleet.facts())
    assert facts["sampled spectral radius (< 1: stable)"] == pytest.approx(rho_pid, rel=1e-12)
    assert facts["mu_1 (smallest eigenvalue of H)"] == pytest.approx(0.24996, abs=1e-5)
    assert facts["ki limit, continuous (kp*kd*mu_1)"] == pytest.approx(24 * 0.24996361, rel=1e-6)
    assert facts["slowest time constant [s]"] == pytest.approx(2.959, abs=1e-3)
    # past the continuous limit the sampled loop is unstable too, and nothing is predicted
    greedy = law_of(PID_TOML, kp=4.0, kd=6.0, ki=6.5)
    assert greedy.design(fleet.facts())["sampled spectral radius (< 1: stable)"] > 1.0
    assert greedy.predict(fleet.facts()) is None


def test_pid_predict_is_honest_about_what_it_rejects() -> None:
    fleet, law = Fleet(PID_TOML), law_of(PID_TOML)
    assert law.predict(fleet.facts(rally_point=25.0)) == 25.0
    ramp = fleet.facts(S_d=((0.0, 1.0), (0.0, 0.0)), C_d=(1.0, 0.0))
    assert law.predict(ramp) is None
    assert law.predict(fleet.facts(absolute=())) is None
    assert not hasattr(law_of(PD_TOML), "predict")  # the PD law: "no prediction"


def test_the_pd_loop_is_stable_up_to_about_65_ms() -> None:
    """docs/laws.md: 'the sampled loop here up to T_s ≈ 65 ms' (the derivative term on the
    fastest mode of H goes first; the integrator does not move the limit)."""
    fleet = Fleet(PD_TOML)
    for ki in (None, 1.0):
        fleet.ts = 0.064
        assert _spectral_radius(fleet, 4.0, 6.0, ki) < 1.0
        fleet.ts = 0.066
        assert _spectral_radius(fleet, 4.0, 6.0, ki) > 1.0


# ------------------------------------------------------------------ docs/laws.md


def test_docs_show_the_pd_law_as_it_is_and_its_rest_point() -> None:
    doc = (LAWS.parent.parent / "docs" / "laws.md").read_text(encoding="utf-8")
    block = doc.split("```python\n", 1)[1].split("```", 1)[0]
    assert block.startswith("class PDConsensus:")
    assert block in (LAWS / "pd_consensus.py").read_text(encoding="utf-8")
    fleet = Fleet(PD_TOML)
    rest = np.linalg.solve(fleet.H, fleet.d) / scenario(PD_TOML)["law"]["kp"]
    assert "(" + ", ".join(f"{x:.2f}" for x in rest) + ")" in doc
    assert f"spread {np.ptp(rest):.2f}" in doc
