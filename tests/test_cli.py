"""End-to-end tests of `rallypoint design` and `rallypoint simulate`.

Nearly every command runs in this process, through ``rallypoint.cli.main.main(argv)``, with
its working directory a temporary directory (so nothing is written into the repository),
``--out`` there too, and stdout and stderr captured. The module-scoped ``runs`` fixture runs
each command once, when a test first reads it, and fails the reading test if the command
left process-wide state changed (cwd, os.environ, warning filters, numpy or matplotlib
settings, pyplot figures, ...).

A few tests (``process smoke tests`` below, listed in PROCESS_TESTS in tests/conftest.py)
run the real console script or ``python -m rallypoint.cli.main``, for what only a process
shows: the entry point, exit statuses, and warnings on a real stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import tomllib
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest
from matplotlib import image as mpimg

from rallypoint.cli.main import build_parser, main

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
LEADERLESS = CONFIGS / "paper-leaderless.toml"
LEADER_FOLLOWER = CONFIGS / "paper-leader-follower.toml"
CONVENTIONAL = CONFIGS / "paper-conventional.toml"

# docs/algorithm.md §7, the worked example.
LAMBDA = [0.0, 0.82991, 2.0, 2.68889, 4.48119]
MU = [0.24996, 1.10023, 2.54035, 3.22045, 4.889]
STOP_SAMPLED = 40.18578
STOP_CONTINUOUS = 40.16282
K_O = [-5.31946, -3.41159, -1.0]
LF_K_CV = -3.00019

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
RUN_FIGURES = ("states.png", "disturbances.png", "convergence.png")
TIMEOUT = 180.0


def _subcommands() -> list[str]:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return sorted(action.choices)
    raise AssertionError("the rallypoint parser has no sub-commands")


SUBCOMMANDS = _subcommands()


# ---------------------------------------------------------------- bad scenario files

BASE_TEXT = LEADERLESS.read_text(encoding="utf-8")


def edit(old: str, new: str) -> str:
    """paper-leaderless.toml with one exact piece of text replaced (it must be there)."""
    assert BASE_TEXT.count(old) == 1, f"{old!r} is not in paper-leaderless.toml exactly once"
    return BASE_TEXT.replace(old, new)


EDGES = "edges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5]]"
X0 = "x = [-10.0, 15.0, 10.0, -30.0, 20.0]"
V0 = "v = [20.0, -15.0, 15.0, 20.0, -30.0]"
Q_C = "Q_c = [[1.0, 0.0], [0.0, 1.0]]"
R_C_LINE = BASE_TEXT.splitlines().index("r_c = 1.0") + 1


@dataclass(frozen=True)
class Bad:
    """A broken scenario: its text (None: no file), the key the error must name, and
    fragments the one-line message must contain."""

    text: str | None
    key: str
    fragments: tuple[str, ...] = ()


BAD: dict[str, Bad] = {
    "toml_syntax": Bad(
        edit("r_c = 1.0", "r_c = = 1.0"), "<toml>", ("valid TOML", f"line {R_C_LINE}")
    ),
    "unknown_nested_key": Bad(
        edit(V0, "random = { x_scale = 1.0, x_scael = 2.0 }").replace(X0, ""),
        "initial.random.x_scael",
        ("did you mean 'initial.random.x_scale'?", "unknown key"),
    ),
    "unknown_link_key": Bad(
        BASE_TEXT + "\n[[network.link]]\nfrom = 1\nto = 2\nlos = 0.1\n",
        "network.link[0].los",
        ("did you mean 'network.link[0].loss'?",),
    ),
    "string_for_number": Bad(edit("r_c = 1.0", 'r_c = "one"'), "design.r_c", ("'one'",)),
    "bool_for_number": Bad(
        edit("sample_period = 0.01", "sample_period = true"),
        "timing.sample_period",
        ("a boolean",),
    ),
    "nan": Bad(edit("alpha_v = 1.0", "alpha_v = nan"), "design.alpha_v", ("finite", "nan")),
    "inf_in_array": Bad(
        edit(V0, "v = [20.0, -15.0, inf, 20.0, -30.0]"), "initial.v[2]", ("finite", "inf")
    ),
    "wrong_size": Bad(
        edit(X0, "x = [-10.0, 15.0, 10.0, -30.0]"), "initial.x", ("expected 5 numbers", "got 4")
    ),
    "disconnected_graph": Bad(
        edit(EDGES, "edges = [[1, 2], [1, 3], [2, 3], [4, 5]]"),
        "graph.edges",
        ("not connected", "{4, 5}"),
    ),
    "H_not_positive_definite": Bad(
        edit("absolute = [1, 2]", "absolute = []"),
        "graph.absolute",
        ("not positive definite", "no vehicle with an absolute measurement"),
    ),
    "unstable_sample_period": Bad(
        edit("sample_period = 0.01", "sample_period = 0.2"),
        "timing.sample_period",
        ("largest stable", "200 ms", "unstable"),
    ),
    "negative_r_c": Bad(edit("r_c = 1.0", "r_c = -1.0"), "design.r_c", ("> 0", "-1.0")),
    "bad_controller": Bad(
        edit('controller = "leaderless"', 'controller = "foo"'),
        "controller",
        ("'leaderless', 'leader_follower', 'conventional'", "'foo'"),
    ),
    "missing_file": Bad(None, "<file>", ("no such file",)),
    "Q_c_not_2x2": Bad(
        edit(Q_C, "Q_c = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"),
        "design.Q_c",
        ("2 rows", "got 3"),
    ),
    "edge_id_out_of_range": Bad(
        edit(EDGES, "n = 5\nedges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 6]]"),
        "graph.edges[4]",
        ("vehicle ids in 1..5 (graph.n = 5)", "got [4, 6] (vehicle 6 is out of range)"),
    ),
    # Found while writing these tests: extreme (finite) values used to end in a traceback.
    # (Q_c = 1e300 I also makes scipy warn first: the error must still be the only line.)
    "riccati_failure": Bad(
        edit(Q_C, "Q_c = [[1e300, 0.0], [0.0, 1e300]]"), "design", ("LinAlgError",)
    ),
    "solver_overflow": Bad(edit("g1 = 1.0", "g1 = 1e-300"), "design", ("ValueError",)),
    "stop_point_overflow": Bad(
        edit(X0, "x = [-1e308, 1e308, 10.0, -30.0, 20.0]"), "initial", ("overflows",)
    ),
}


# Every bad file goes through `simulate` (which must not write its output directory); these
# also through `design`. Both commands share the loader, so the rest would only add run time.
ALSO_DESIGN = (
    "toml_syntax",
    "missing_file",
    "unknown_nested_key",
    "H_not_positive_definite",
    "unstable_sample_period",
)
BAD_RUNS = [("simulate", name) for name in BAD] + [("design", name) for name in ALSO_DESIGN]


# ---------------------------------------------------------------- running the CLI


@dataclass(frozen=True)
class Run:
    args: tuple[str, ...]
    code: int
    stdout: str
    stderr: str
    #: process-wide state the run changed and did not put back (in-process runs only)
    leaks: tuple[str, ...] = ()

    def context(self) -> str:
        return f"rallypoint {' '.join(self.args)} -> {self.code}\n{self.stdout}\n{self.stderr}"


# What a subprocess would get: the figures' backend, and the help width of a piped stdout
# (argparse wraps to $COLUMNS, else the terminal: pin it so `-s` gives the same text).
RUN_ENV = {"MPLBACKEND": "Agg", "COLUMNS": "80"}
# One working directory per process: in-process runs take turns.
_CWD_LOCK = threading.Lock()


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    """``os.environ`` with ``values`` set, exactly as it was afterwards."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _state() -> dict[str, Any]:
    """The process-wide state a command could change and leave behind for the next."""
    legacy = np.random.get_state()
    state: dict[str, Any] = {
        "cwd": os.getcwd(),
        "os.environ": dict(os.environ),
        "sys.argv": list(sys.argv),
        "sys.path": list(sys.path),
        "sys.stdout/sys.stderr": (sys.stdout, sys.stderr),
        "warnings.filters": list(warnings.filters),
        "logging root": (logging.root.level, list(logging.root.handlers)),
        "signal handlers": {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)},
        "numpy error state": np.geterr(),
        "numpy print options": np.get_printoptions(),
        "numpy.random global state": (legacy[0], legacy[1].tobytes(), *legacy[2:]),
        "random global state": random.getstate(),
        # dict.items: RcParams.__getitem__ would resolve the backend (importing pyplot).
        "matplotlib.rcParams": dict(dict.items(matplotlib.rcParams)),
    }
    pyplot = sys.modules.get("matplotlib.pyplot")
    state["open pyplot figures"] = list(pyplot.get_fignums()) if pyplot else []
    return state


def _leaks(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    return [key for key in before if before[key] != after[key]]


def _exit_code(code: object) -> int:
    """The exit status the interpreter gives ``SystemExit(code)`` (it prints a str code)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def run_cli(cwd: Path, *args: str | Path, entry: Callable[[list[str]], int] = main) -> Run:
    """``rallypoint ARGS`` run in this process by ``main``, in ``cwd``, as a process would
    end: SystemExit becomes its code, an uncaught exception a traceback on stderr and 1.

    Warnings are not shown on stderr here: pytest's ``filterwarnings = error`` makes one
    an exception, so it ends the run with a traceback (the process tests below look at a
    real stderr). ``leaks`` names the process-wide state the run left changed.
    """
    argv = tuple(str(a) for a in args)
    out, err = io.StringIO(), io.StringIO()
    threads = set(threading.enumerate())
    with _CWD_LOCK:
        outer = (os.getcwd(), dict(os.environ))
        with (
            _environ(RUN_ENV),
            contextlib.chdir(cwd),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            before = _state()
            try:
                code = entry(list(argv))
            except SystemExit as exc:
                code = _exit_code(exc.code)
            except Exception:
                traceback.print_exc()
                code = 1
            after = _state()
        leaks = _leaks(before, after)
        if (os.getcwd(), dict(os.environ)) != outer:
            leaks.append("the runner's own cwd or os.environ")
    stray = [t.name for t in set(threading.enumerate()) - threads if not t.daemon and t.is_alive()]
    if stray:
        leaks.append(f"non-daemon threads {sorted(stray)}")
    return Run(argv, code, out.getvalue(), err.getvalue(), tuple(leaks))


def _plan() -> dict[str, tuple[str | Path, ...]]:
    """Every in-process CLI run of this module, by name (paths relative to the fixture's
    directory)."""
    plan: dict[str, tuple[str | Path, ...]] = {
        "simulate_compare": (
            "simulate",
            LEADERLESS,
            "--out",
            "compare",
            "--compare",
            "conventional",
        ),
        "design_json": ("design", LEADERLESS, "--json"),
        "simulate": ("simulate", LEADERLESS, "--out", "leaderless"),
        "simulate_conventional": ("simulate", CONVENTIONAL, "--out", "conventional", "--json"),
        "design_table": ("design", LEADERLESS),
        "design_lf_json": ("design", LEADER_FOLLOWER, "--json", "--no-delay-margin"),
        "simulate_default_out": ("simulate", LEADERLESS, "--duration", "1", "--no-figures"),
        "bad_flag": ("simulate", LEADERLESS, "--duration", "-1", "--out", "bad_flag"),
        "bad_override": ("simulate", LEADERLESS, "--sample-period", "0.2", "--out", "bad_ovr"),
        "help": ("--help",),
    }
    for command, name in BAD_RUNS:
        plan[f"bad:{command}:{name}"] = bad_args(command, name)
    for cmd in SUBCOMMANDS:
        plan[f"help:{cmd}"] = (cmd, "--help")
    return plan


def bad_args(command: str, name: str) -> tuple[str, ...]:
    """The command line of a bad scenario file (``bad/NAME.toml``, relative to the cwd)."""
    out = ("--out", f"out-{name}") if command == "simulate" else ()
    return (command, f"bad/{name}.toml", *out)


PLAN = _plan()


class Runs:
    """The module's in-process CLI runs, each run once, when first asked for; every read
    checks that the run put back the process-wide state it changed."""

    def __init__(self, cwd: Path) -> None:
        self.cwd = cwd
        self.done: dict[str, Run] = {}

    def __getitem__(self, name: str) -> Run:
        if name not in self.done:
            self.done[name] = run_cli(self.cwd, *PLAN[name])
        run = self.done[name]
        assert not run.leaks, f"left changed: {', '.join(run.leaks)}\n{run.context()}"
        return run


def write_bad_files(directory: Path) -> None:
    """Every bad scenario with a text, as ``directory/bad/NAME.toml``."""
    bad_dir = directory / "bad"
    bad_dir.mkdir()
    for name, bad in BAD.items():
        if bad.text is not None:
            (bad_dir / f"{name}.toml").write_text(bad.text, encoding="utf-8")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    """The CLI runs of the module, all in one temporary working directory."""
    cwd = tmp_path_factory.mktemp("cli")
    write_bad_files(cwd)
    return Runs(cwd)


def ok_json(run: Run, code: int = 0) -> Any:
    assert run.code == code, run.context()
    assert "Traceback" not in run.stderr, run.context()
    return json.loads(run.stdout)


def summary_of(runs: Runs, out: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((runs.cwd / out / "summary.json").read_text())
    return data


def assert_png(path: Path) -> None:
    assert path.is_file(), f"{path} was not written"
    assert path.read_bytes()[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    img = np.asarray(mpimg.imread(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4), img.shape
    assert img.shape[0] >= 200 and img.shape[1] >= 200, img.shape
    ink = float((img[:, :, :3].min(axis=2) < 0.9).mean())
    assert ink > 0.01, f"{path} is (almost) blank: {ink:.4f} of the pixels are not white"


def leader_final(config: Path) -> float:
    """The square-wave rally point at the end of the run, from the config itself."""
    data = tomllib.loads(config.read_text(encoding="utf-8"))
    lead, t_end = data["leader"], data["timing"]["duration"]
    assert lead["profile"] == "square"
    level = math.floor((t_end - lead.get("start", 0.0)) / lead["half_period"])
    return float(lead["high"] if level % 2 == 0 else lead["low"])


# ---------------------------------------------------------------- the in-process runner


def test_the_runner_sees_state_a_command_leaves_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Without this, a runner that never finds a leak would pass every test below.
    def leaky(argv: list[str]) -> int:
        monkeypatch.setenv("RALLYPOINT_TEST_LEAK", "1")  # monkeypatch puts it back
        monkeypatch.setattr(sys, "argv", ["leaked"])
        os.chdir(tmp_path)  # the runner's chdir puts it back, but the run moved it
        np.seterr(divide="ignore" if np.geterr()["divide"] != "ignore" else "warn")
        print("printed", file=sys.stderr)
        return 3

    saved = np.geterr()
    try:
        run = run_cli(tmp_path / "..", "design", entry=leaky)
    finally:
        np.seterr(**saved)
    assert run.code == 3 and run.stderr == "printed\n" and run.stdout == ""
    # The last: os.environ, seen again once the runner had put back its own changes.
    own = "the runner's own cwd or os.environ"
    assert run.leaks == ("cwd", "os.environ", "sys.argv", "numpy error state", own)


def test_the_runner_runs_where_and_ends_like_a_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MPLBACKEND", raising=False)
    monkeypatch.setenv("COLUMNS", "200")
    seen: list[tuple[str, str | None, str | None, list[str]]] = []

    def looks(argv: list[str]) -> int:
        seen.append((os.getcwd(), os.environ.get("MPLBACKEND"), os.environ.get("COLUMNS"), argv))
        return 0

    def fails(argv: list[str]) -> int:
        raise RuntimeError("boom")

    def exits(argv: list[str]) -> int:
        sys.exit("bye")

    def warns(argv: list[str]) -> int:
        warnings.warn("careful", UserWarning, stacklevel=1)
        return 0

    cwd, environ = os.getcwd(), dict(os.environ)
    run = run_cli(tmp_path, "design", Path("x.toml"), entry=looks)
    assert (run.code, run.args, run.leaks) == (0, ("design", "x.toml"), ())
    assert seen == [(str(tmp_path.resolve()), "Agg", "80", ["design", "x.toml"])]
    run = run_cli(tmp_path, entry=fails)
    assert run.code == 1 and "Traceback" in run.stderr and "RuntimeError: boom" in run.stderr
    assert run.leaks == ()
    run = run_cli(tmp_path, entry=exits)
    assert (run.code, run.stderr, run.leaks) == (1, "bye\n", ())
    # filterwarnings = error (pyproject.toml): a warning in process ends the run, where a
    # process would only print it; so no test here passes with a warning nobody saw.
    run = run_cli(tmp_path, entry=warns)
    assert run.code == 1 and "UserWarning: careful" in run.stderr, run.context()
    assert (os.getcwd(), dict(os.environ)) == (cwd, environ)


def test_main_runs_again_the_same_in_process(runs: Runs) -> None:
    # No parser or other state of one call reaches the next: each reruns identically.
    names = ("help:simulate", "bad_flag", "bad:design:toml_syntax", "help")
    first = [runs[name] for name in names]
    again = [run_cli(runs.cwd, *PLAN[name]) for name in reversed(names)]
    assert again[::-1] == first


# ---------------------------------------------------------------- design


@pytest.mark.slow
def test_design_json_worked_example(runs: Runs) -> None:
    rep = ok_json(runs["design_json"])
    g = rep["gains"]
    assert set(g) >= {"k_cx", "k_cv", "k_ox", "k_ov", "K_od"}
    assert g["k_cx"] == pytest.approx(-1.0, abs=1e-9)
    assert g["k_cv"] == pytest.approx(-1.0, abs=1e-9)
    assert [g["k_ox"], g["k_ov"], *g["K_od"]] == pytest.approx(K_O, abs=1e-5)
    assert rep["spectra"]["lambda"] == pytest.approx(LAMBDA, abs=1e-5)
    assert rep["spectra"]["mu"] == pytest.approx(MU, abs=1e-5)
    assert len(rep["spectra"]["lambda"]) == len(rep["spectra"]["mu"]) == 5
    assert rep["predicted_agreement"] == pytest.approx(STOP_SAMPLED, abs=1e-5)
    assert rep["predicted_agreement_continuous"] == pytest.approx(STOP_CONTINUOUS, abs=1e-5)
    assert rep["observer_free_agreement"] == pytest.approx(3.0, abs=1e-12)
    assert 0.05 < rep["max_stable_sample_period"] < 0.08
    dm = rep["delay_margin_periods"]
    assert isinstance(dm, int) and not isinstance(dm, bool)
    assert 10 <= dm <= 100
    assert rep["sample_period"] == 0.01
    assert rep["vehicles"] == 5 and rep["absolute"] == [1, 2]


@pytest.mark.slow
def test_design_table_is_readable_and_matches_json(runs: Runs) -> None:
    run = runs["design_table"]
    assert run.code == 0, run.context()
    assert run.stderr == ""
    with pytest.raises(json.JSONDecodeError):
        json.loads(run.stdout)
    text = run.stdout
    assert "paper-leaderless" in text and "leaderless" in text
    for gain in ("k_cx", "k_cv", "k_ox", "k_ov", "K_od", "alpha_v"):
        assert re.search(rf"\b{gain} = ", text), f"{gain} missing from\n{text}"
    got = {m[0]: float(m[1]) for m in re.findall(r"\b(k_\w\w) = (-?[\d.]+)", text)}
    assert got == pytest.approx({"k_cx": -1.0, "k_cv": -1.0, "k_ox": -5.31946, "k_ov": -3.41159})
    rep = ok_json(runs["design_json"])
    assert f"{rep['predicted_agreement']:.6f}" in text
    assert f"{rep['max_stable_sample_period'] * 1e3:.3f} ms" in text
    assert f"margin {rep['delay_margin_periods']} periods" in text


@pytest.mark.slow
def test_design_leader_follower(runs: Runs) -> None:
    rep = ok_json(runs["design_lf_json"])
    assert rep["controller"] == "leader_follower"
    assert rep["gains"]["k_cx"] == pytest.approx(-1.0, abs=1e-9)
    assert rep["gains"]["k_cv"] == pytest.approx(LF_K_CV, abs=1e-5)
    final = leader_final(LEADER_FOLLOWER)
    assert final == 10.0  # low on [0, 30), high on [30, 90); the run ends at 88
    assert rep["predicted_agreement"] == final
    assert rep["predicted_agreement_continuous"] is None
    assert rep["delay_margin_periods"] is None  # --no-delay-margin


# ---------------------------------------------------------------- simulate


@pytest.mark.slow
def test_simulate_leaderless_reaches_the_predicted_stop(runs: Runs) -> None:
    run = runs["simulate"]
    assert run.code == 0, run.context()
    assert "Traceback" not in run.stderr
    s = summary_of(runs, "leaderless")
    assert s["scenario"] == "paper-leaderless" and s["controller"] == "leaderless"
    assert len(s["final_x"]) == len(s["final_v"]) == 5
    assert s["reached_agreement"] == pytest.approx(STOP_SAMPLED, abs=1e-4)
    assert s["final_x"] == pytest.approx([STOP_SAMPLED] * 5, abs=0.05)
    assert max(abs(v) for v in s["final_v"]) < 1e-3
    assert s["predicted_agreement"] == pytest.approx(STOP_SAMPLED, abs=1e-5)
    assert s["predicted_agreement"] == ok_json(runs["design_json"])["predicted_agreement"]
    assert s["predicted_agreement_continuous"] == pytest.approx(STOP_CONTINUOUS, abs=1e-5)
    assert isinstance(s["settling_time"], float) and 0.0 < s["settling_time"] <= 40.0
    assert s["converged"] is True
    assert s["steps"] == 4000 and s["duration"] == 40.0
    assert s["figures"] == list(RUN_FIGURES)
    assert "compare" not in s
    assert "converged: yes" in run.stdout
    assert "leaderless/summary.json" in run.stdout


@pytest.mark.parametrize("figure", RUN_FIGURES)
@pytest.mark.slow
def test_simulate_writes_valid_pngs(runs: Runs, figure: str) -> None:
    assert runs["simulate"].code == 0
    assert_png(runs.cwd / "leaderless" / figure)


@pytest.mark.slow
def test_simulate_compare_conventional(runs: Runs) -> None:
    run = runs["simulate_compare"]
    assert run.code == 0, run.context()  # the leaderless run itself converges
    out = runs.cwd / "compare"
    for figure in (*RUN_FIGURES, "compare.png"):
        assert_png(out / figure)
    s = summary_of(runs, "compare")
    assert s["converged"] is True
    assert s["reached_agreement"] == pytest.approx(STOP_SAMPLED, abs=1e-4)
    c = s["compare"]
    assert c["controller"] == "conventional"
    assert c["converged"] is False
    assert c["final_max_speed"] > 10.0
    assert max(abs(v) for v in c["final_v"]) > 10.0
    assert c["predicted_agreement"] is None
    assert "compare.png" in s["figures"]
    assert "conventional: converged NO" in run.stdout


@pytest.mark.slow
def test_simulate_conventional_fails(runs: Runs) -> None:
    run = runs["simulate_conventional"]
    printed = ok_json(run, code=1)  # --json: the summary on stdout
    s = summary_of(runs, "conventional")
    assert printed == s
    assert s["converged"] is False
    assert s["settling_time"] is None and s["predicted_agreement"] is None
    assert s["final_max_speed"] > 10.0
    assert s["final_spread"] < 0.05  # the vehicles agree ... but keep moving
    assert_png(runs.cwd / "conventional" / "states.png")


def test_simulate_default_output_dir_is_under_cwd(runs: Runs) -> None:
    run = runs["simulate_default_out"]
    assert run.code == 1, run.context()  # one second is not enough to settle
    s = summary_of(runs, "runs/paper-leaderless-simulate")
    assert s["duration"] == 1.0 and s["steps"] == 100
    assert s["figures"] == [] and s["converged"] is False


# ---------------------------------------------------------------- --help


def test_top_level_help_lists_every_subcommand(runs: Runs) -> None:
    run = runs["help"]
    assert run.code == 0, run.context()
    assert {"design", "simulate", "up"} <= set(SUBCOMMANDS)
    for cmd in SUBCOMMANDS:
        assert cmd in run.stdout


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_subcommand_help(runs: Runs, cmd: str) -> None:
    run = runs[f"help:{cmd}"]
    assert run.code == 0, run.context()
    assert f"rallypoint {cmd}" in run.stdout
    assert "usage:" in run.stdout and "--help" in run.stdout
    assert "Traceback" not in run.stderr


# ---------------------------------------------------------------- bad input


def assert_one_line_error(run: Run, prefix: str = "rallypoint: error: ") -> str:
    assert run.code == 2, run.context()
    assert "Traceback" not in run.stdout + run.stderr, run.context()
    assert run.stdout == "", run.context()
    lines = run.stderr.splitlines()
    assert len(lines) == 1, run.context()
    assert run.stderr.endswith("\n")
    assert lines[0].startswith(prefix), run.context()
    return lines[0]


def test_bad_cases_are_distinct() -> None:
    texts = [b.text for b in BAD.values()]
    assert len(set(texts)) == len(texts) >= 12
    for bad in BAD.values():
        assert bad.text != BASE_TEXT


@pytest.mark.parametrize(("command", "name"), BAD_RUNS)
def test_bad_config(runs: Runs, command: str, name: str) -> None:
    bad = BAD[name]
    line = assert_one_line_error(runs[f"bad:{command}:{name}"])
    path = f"bad/{name}.toml"
    assert line.startswith(f"rallypoint: error: {path}: {bad.key}: expected "), line
    for fragment in bad.fragments:
        assert fragment in line, f"{fragment!r} not in {line!r}"
    if command == "simulate":
        out = runs.cwd / f"out-{name}"
        assert not out.exists() or not any(out.iterdir()), f"{out} was written"


@pytest.mark.slow
def test_unstable_sample_period_names_the_largest_stable_one(runs: Runs) -> None:
    line = runs["bad:design:unstable_sample_period"].stderr
    m = re.search(r"largest stable one \(([\d.]+) ms\)", line)
    assert m, line
    limit_ms = float(m[1])
    assert 50.0 < limit_ms < 80.0
    rep = ok_json(runs["design_json"])
    assert limit_ms == pytest.approx(rep["max_stable_sample_period"] * 1e3, abs=5e-4)


def test_bad_cli_flag(runs: Runs) -> None:
    line = assert_one_line_error(runs["bad_flag"], prefix="rallypoint simulate: error: ")
    assert "--duration" in line and "'-1'" in line
    assert not (runs.cwd / "bad_flag").exists()


def test_bad_override_names_the_key(runs: Runs) -> None:
    line = assert_one_line_error(runs["bad_override"])
    assert f"{LEADERLESS}: timing.sample_period: " in line
    assert "200 ms" in line and "largest stable" in line
    assert not (runs.cwd / "bad_ovr").exists()


# ---------------------------------------------------------------- bad flags, in process
# These run `main` in this process and stop at argument parsing or loading: no fleet, no
# subprocess. Where today's code would have gone further, the config does not exist, so a
# regression still cannot start a fleet.


def cli_error(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> str:
    """The one stderr line of a command that must exit 2 (argparse or ConfigError)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


@pytest.mark.parametrize("command", ["up", "sweep"])
def test_jitter_without_a_unit_is_an_error(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = cli_error(capsys, command, tmp_path / "missing.toml", "--jitter", "10")
    assert "--jitter: expected a duration with a unit, e.g. 10ms or 0.01s, got '10'" in line


@pytest.mark.parametrize("argv", [["--delay", "-5ms"], ["--delay=-5ms"], ["--jitter", "-1ms"]])
@pytest.mark.parametrize("command", ["up", "sweep"])
def test_negative_durations_say_they_must_be_at_least_zero(
    command: str, argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = cli_error(capsys, command, tmp_path / "missing.toml", *argv)
    flag = argv[0].split("=")[0]
    assert f"{flag}: expected a duration >= 0" in line, line
    assert "expected one argument" not in line


def test_up_durations_with_units_reach_the_scenario(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Parsed by the flag, checked again by the scenario: a missing file is the only error.
    line = cli_error(capsys, "up", tmp_path / "missing.toml", "--delay", "30ms", "--jitter", "0")
    assert "missing.toml: <file>: expected an existing scenario file" in line


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e308", "1000001", "-2e6", "x"])
def test_rally_point_must_be_finite_and_bounded(
    value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = cli_error(capsys, "command", "--fleet", "f", "--rally-point", value, "--runs", tmp_path)
    assert line.startswith("rallypoint command: error: argument --rally-point: expected a ")
    assert f"got {value!r}" in line
    if value != "x":
        assert "|x0| <= 1000000" in line


@pytest.mark.parametrize("value", ["-1e3", "1e6", "-1000000", "25"])
def test_rally_point_in_bounds_is_accepted(
    value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Accepted by the flag: the next error is that no fleet of that name has run here.
    line = cli_error(capsys, "command", "--fleet", "f", "--rally-point", value, "--runs", tmp_path)
    assert "--connect: no endpoint given" in line


LF_TWO_COMPONENTS = """
controller = "leader_follower"
[graph]
edges = [[1, 2], [1, 3], [4, 5]]  # {1, 2, 3} and {4, 5}
absolute = [2, 4]                 # one vehicle of each hears the leader
[disturbance]
values = [2.0, 5.0, 3.0, 9.0, 4.0]
[initial]
x = [-10.0, 15.0, 10.0, -30.0, 20.0]
[leader]
profile = "constant"
x0 = 7.5
[timing]
duration = 45.0
"""


def test_leader_follower_with_two_components_designs_and_simulates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "lf-two.toml"
    path.write_text(LF_TWO_COMPONENTS, encoding="utf-8")
    assert main(["design", str(path), "--json", "--no-delay-margin"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["certification"]["controller_max_real"] < 0
    assert rep["certification"]["observer_max_real"] < 0
    assert rep["spectra"]["mu1"] > 0
    out = tmp_path / "out"
    code = main(["simulate", str(path), "--out", str(out), "--no-figures", "--no-rerun"])
    assert code == 0, capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] is True
    assert s["final_x"] == pytest.approx([7.5] * 5, abs=0.05)


def test_leader_follower_component_without_the_leader_names_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = LF_TWO_COMPONENTS.replace("absolute = [2, 4]", "absolute = [2, 3]")
    path = tmp_path / "lf-cut.toml"
    path.write_text(text, encoding="utf-8")
    line = cli_error(capsys, "design", path)
    assert f"{path}: graph.absolute: expected " in line
    assert "the component {4, 5} has no vehicle that hears the leader" in line


# ---------------------------------------------------------------- process smoke tests
# Real processes, for what a call of main() cannot show: the console script and
# `python -m`, the exit status the interpreter gives, and warnings on a real stderr. Every
# test here is named in PROCESS_TESTS["test_cli.py"] in tests/conftest.py.


def run_process(cwd: Path, *args: str | Path, program: tuple[str, ...] | None = None) -> Run:
    """``rallypoint ARGS`` as a process (``python -m rallypoint.cli.main`` unless
    ``program``), showing every warning (PYTHONWARNINGS=default)."""
    env = {**os.environ, **RUN_ENV, "PYTHONWARNINGS": "default"}
    argv = tuple(str(a) for a in args)
    proc = subprocess.run(
        [*(program or (sys.executable, "-m", "rallypoint.cli.main")), *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )
    return Run(argv, proc.returncode, proc.stdout, proc.stderr)


def test_console_script_help_lists_every_subcommand(runs: Runs, tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("rallypoint")
    assert script.is_file(), f"{script}: the console script is not installed (make setup)"
    run = run_process(tmp_path, "--help", program=(str(script),))
    assert run.code == 0, run.context()
    assert run.stderr == "", run.context()
    assert run.stdout.startswith("usage: rallypoint "), run.context()
    for cmd in SUBCOMMANDS:
        assert cmd in run.stdout
    assert run.stdout == runs["help"].stdout  # what the in-process tests read


def test_process_bad_scenario_is_one_line_exit_2(runs: Runs, tmp_path: Path) -> None:
    write_bad_files(tmp_path)
    run = run_process(tmp_path, *bad_args("simulate", "unknown_nested_key"))
    line = assert_one_line_error(run)
    assert "initial.random.x_scael" in line and "did you mean" in line, line
    assert not (tmp_path / "out-unknown_nested_key").exists()
    assert run.stderr == runs["bad:simulate:unknown_nested_key"].stderr


def test_process_riccati_failure_prints_the_error_alone(runs: Runs, tmp_path: Path) -> None:
    # scipy warns before the design fails; with every warning shown, the error must still
    # be the one line on stderr (resolve() holds the warnings of a failed design back).
    write_bad_files(tmp_path)
    run = run_process(tmp_path, *bad_args("design", "riccati_failure"))
    line = assert_one_line_error(run)
    assert line.startswith("rallypoint: error: bad/riccati_failure.toml: design: expected ")
    assert "LinAlgError" in line and "Warning" not in run.stderr, run.context()


def test_process_simulate_writes_its_pngs(tmp_path: Path) -> None:
    # Short (it does not settle: exit 1): the full run's figures are checked in process.
    run = run_process(tmp_path, "simulate", LEADERLESS, "--duration", "2", "--out", "short")
    assert run.code == 1, run.context()
    assert "Traceback" not in run.stderr and "Warning" not in run.stderr, run.context()
    s = json.loads((tmp_path / "short" / "summary.json").read_text())
    assert s["figures"] == list(RUN_FIGURES) and s["steps"] == 200
    for figure in RUN_FIGURES:
        assert_png(tmp_path / "short" / figure)
    assert (tmp_path / "short" / "reference.rrd").stat().st_size > 0
