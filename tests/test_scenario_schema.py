"""Scenario schema: shipped configs, resolved values, generators, overrides, bad input."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rallypoint.scenario import (
    ConfigError,
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from rallypoint.scenario.resolve import profile_of

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHIPPED = sorted(CONFIGS.glob("*.toml"))

PAPER_EDGES = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5]]
PAPER_X = [-10.0, 15.0, 10.0, -30.0, 20.0]
PAPER_V = [20.0, -15.0, 15.0, 20.0, -30.0]

MINIMAL = """
controller = "leaderless"
[graph]
edges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5]]
absolute = [1, 2]
"""


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def generated(kind: str, **graph: Any) -> Scenario:
    return scenario_from_dict({"controller": "leaderless", "graph": {"kind": kind, **graph}})


# --- shipped configs -------------------------------------------------------------------


def test_all_five_shipped_configs_are_present_and_load() -> None:
    names = {p.stem for p in SHIPPED}
    assert names == {
        "paper-leaderless",
        "paper-leader-follower",
        "paper-conventional",
        "ring-20",
        "grid-100",
    }
    for path in SHIPPED:
        scn = load_scenario(path)
        assert scn.name == path.stem
        assert len(scn.initial.x) == len(scn.initial.v) == scn.n
        assert len(scn.disturbance.initial) == scn.n
        assert all(len(row) == 2 + scn.disturbance.nz for row in scn.initial.observer)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_configs_begin_with_a_comment_block_saying_how_to_run(path: Path) -> None:
    lines = path.read_text(encoding="utf-8").splitlines()
    header = []
    for line in lines:
        if not line.startswith("#"):
            break
        header.append(line)
    assert len(header) >= 3
    assert any("rallypoint" in line and path.name in line for line in header)


def test_paper_leaderless_is_the_worked_example_exactly() -> None:
    scn = load_scenario(CONFIGS / "paper-leaderless.toml")
    assert scn.controller == "leaderless"
    assert scn.n == 5
    assert scn.graph.kind == "edges"
    assert scn.graph.edges == ((1, 2, 1.0), (1, 3, 1.0), (2, 4, 1.0), (3, 4, 1.0), (4, 5, 1.0))
    assert scn.graph.absolute == (1, 2)
    assert (scn.vehicle.g1, scn.vehicle.g2) == (1.0, 0.0)
    assert scn.design.alpha_v == 1.0
    assert scn.design.Q_c == ((1.0, 0.0), (0.0, 1.0))
    assert scn.design.r_c == 1.0
    assert scn.design.Q_o == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert scn.design.r_o == 1.0
    assert scn.disturbance.shape == "constant"
    assert scn.disturbance.nz == 1
    assert scn.disturbance.S_d == ((0.0,),)
    assert scn.disturbance.C_d == (1.0,)
    assert scn.disturbance.initial == ((2.0,), (5.0,), (3.0,), (9.0,), (4.0,))
    assert scn.initial.x == tuple(PAPER_X)
    assert scn.initial.v == tuple(PAPER_V)
    assert scn.initial.observer == ((0.0, 0.0, 0.0),) * 5
    assert scn.timing.sample_period == 0.01
    assert scn.timing.clock == "realtime"
    assert scn.leader is None


def test_paper_leader_follower_and_conventional_resolve_as_documented() -> None:
    lf = load_scenario(CONFIGS / "paper-leader-follower.toml")
    assert lf.controller == "leader_follower"
    assert lf.design.alpha_v is None
    assert lf.disturbance.shape == "sinusoid"
    assert lf.disturbance.S_d == ((0.0, 0.5), (-0.5, 0.0))
    # values are amplitudes of a_i sin(wt): z_i(0) = [0, a_i].
    assert lf.disturbance.initial == ((0.0, 7.0), (0.0, 5.5), (0.0, 6.0), (0.0, 2.0), (0.0, 4.0))
    assert lf.leader is not None and lf.leader.profile == "square"
    # low (-10) until start = 30 s, then high (+10) for a half period of 60 s
    assert profile_of(lf).value(0.0) == -10.0
    assert profile_of(lf).value(lf.leader.start or 0.0) == 10.0
    assert profile_of(lf).value((lf.leader.start or 0.0) + (lf.leader.half_period or 0.0)) == -10.0
    conv = load_scenario(CONFIGS / "paper-conventional.toml")
    assert conv.controller == "conventional"
    assert conv.graph.absolute == ()
    assert conv.design.alpha_v is None
    assert conv.timing.duration == 20.0
    assert conv.disturbance.initial == ((2.0,), (5.0,), (3.0,), (9.0,), (4.0,))


def test_large_configs_materialise_their_random_data() -> None:
    ring = load_scenario(CONFIGS / "ring-20.toml")
    assert (ring.n, len(ring.graph.edges), ring.vehicle.g2) == (20, 20, 0.5)
    assert ring.graph.absolute == (1, 6, 11, 16)
    assert ring.disturbance.nz == 3
    assert ring.disturbance.C_d == (1.0, 1.0, 0.0)
    assert ring.timing.sample_period == 0.02
    assert all(abs(z) <= 3.0 for row in ring.disturbance.initial for z in row)
    assert len(set(ring.initial.x)) == 20
    assert all(abs(x) <= 20.0 for x in ring.initial.x)
    assert all(abs(v) <= 5.0 for v in ring.initial.v)
    assert load_scenario(CONFIGS / "ring-20.toml") == ring  # seeded: the same fleet every time
    grid = load_scenario(CONFIGS / "grid-100.toml")
    assert (grid.n, len(grid.graph.edges), grid.vehicle.g2) == (100, 180, 0.2)
    assert grid.disturbance.shape == "ramp"
    assert grid.timing.sample_period == 0.02


# --- graph generators ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "n", "count"),
    [
        ("path", 7, 6),
        ("ring", 7, 7),
        ("star", 7, 6),
        ("complete", 7, 21),
        ("path", 2, 1),
        ("complete", 12, 66),
    ],
)
def test_generators_produce_the_right_edge_counts(kind: str, n: int, count: int) -> None:
    scn = generated(kind, n=n)
    edges = scn.graph.edges
    assert scn.n == n
    assert len(edges) == count
    assert len({(i, j) for i, j, _ in edges}) == count  # no duplicates
    assert all(1 <= i < j <= n and w == 1.0 for i, j, w in edges)


@pytest.mark.parametrize(("rows", "cols"), [(10, 10), (3, 4), (1, 5), (2, 1)])
def test_grid_has_2rc_minus_r_minus_c_edges(rows: int, cols: int) -> None:
    scn = generated("grid", rows=rows, cols=cols)
    assert scn.n == rows * cols
    assert len(scn.graph.edges) == 2 * rows * cols - rows - cols
    degree = [0] * (scn.n + 1)
    for i, j, _ in scn.graph.edges:
        degree[i] += 1
        degree[j] += 1
    assert max(degree) <= 4


def test_random_geometric_is_reproducible_per_seed() -> None:
    a = generated("random_geometric", n=30, radius=0.3, seed=4)
    b = generated("random_geometric", n=30, radius=0.3, seed=4)
    c = generated("random_geometric", n=30, radius=0.3, seed=5)
    assert a.graph.edges == b.graph.edges
    assert a.graph.edges != c.graph.edges
    assert 0 < len(a.graph.edges) < 30 * 29 // 2
    # radius 2 > the unit square's diagonal: every pair is linked.
    full = generated("random_geometric", n=10, radius=2.0, seed=1)
    assert len(full.graph.edges) == 45
    # default graph seed is the top-level seed
    top = scenario_from_dict(
        {
            "controller": "leaderless",
            "seed": 4,
            "graph": {"kind": "random_geometric", "n": 30, "radius": 0.3},
        }
    )
    assert top.graph.edges == a.graph.edges


def test_absolute_forms() -> None:
    assert generated("ring", n=12, absolute="all").graph.absolute == tuple(range(1, 13))
    assert generated("ring", n=12, absolute={"every": 5}).graph.absolute == (1, 6, 11)
    assert generated("ring", n=12, absolute=[9, 3]).graph.absolute == (3, 9)
    assert generated("ring", n=12).graph.absolute == (1,)


def test_explicit_edges_normalise_orientation_and_weights() -> None:
    scn = scenario_from_dict(
        {"controller": "leaderless", "graph": {"n": 6, "edges": [[2, 1], [2, 3, 0.5]]}}
    )
    assert scn.n == 6
    assert scn.graph.edges == ((1, 2, 1.0), (2, 3, 0.5))


# --- overrides -------------------------------------------------------------------------


def test_overrides_are_applied_before_validation() -> None:
    path = CONFIGS / "ring-20.toml"
    scn = load_scenario(
        path,
        {"timing.sample_period": 0.005, "vehicles": 30, "network.delay": "30ms", "seed": 7},
    )
    assert scn.timing.sample_period == 0.005
    assert scn.n == 30
    assert len(scn.graph.edges) == 30
    assert len(scn.initial.x) == 30 and len(scn.disturbance.initial) == 30
    assert scn.graph.absolute == (1, 6, 11, 16, 21, 26)
    assert scn.network.delay == pytest.approx(0.030)
    assert scn.seed == 7
    lf = load_scenario(CONFIGS / "paper-leader-follower.toml", {"rerun.sink": "none"})
    assert lf.rerun.sink == "none"


@pytest.mark.parametrize(
    ("config", "overrides", "key", "fragment"),
    [
        ("ring-20.toml", {"timing.sample_period": -0.01}, "timing.sample_period", "> 0"),
        ("ring-20.toml", {"network.loss": 1.0}, "network.loss", "in [0, 1)"),
        ("ring-20.toml", {"timing.sampel_period": 0.1}, "timing.sampel_period", "sample_period"),
        ("ring-20.toml", {"vehicles": 1}, "vehicles", ">= 2"),
        ("grid-100.toml", {"vehicles": 50}, "vehicles", "rows/graph.cols"),
        ("paper-leaderless.toml", {"vehicles": 6}, "vehicles", "fixes the vehicle count"),
        ("paper-leaderless.toml", {"timing.clock": "fast"}, "timing.clock", "'lockstep'"),
        ("paper-leaderless.toml", {"description.x": 1}, "description", "a table"),
    ],
)
def test_bad_overrides_are_reported_with_their_dotted_key(
    config: str, overrides: dict[str, object], key: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(CONFIGS / config, overrides)
    err = info.value
    assert err.key == key
    assert fragment in err.expected
    assert str(err).startswith(f"{CONFIGS / config}: {key}: expected ")


def test_explicit_arrays_then_mismatch_a_resized_fleet() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(
            CONFIGS / "paper-leaderless.toml",
            {"graph.n": 6, "graph.absolute": [1, 2]},
        )
    assert info.value.key == "disturbance.values"
    assert "6 numbers (one per vehicle)" in info.value.expected
    assert info.value.got == "5"


# --- bad input -------------------------------------------------------------------------

BAD = [
    # (id, file text, dotted key, fragment of expected)
    ("toml-syntax", MINIMAL + "\n[timing\n", "<toml>", "valid TOML"),
    ("unknown-top", 'controler = "x"\n' + MINIMAL, "controler", "did you mean 'controller'"),
    (
        "unknown-nested",
        MINIMAL + "[timing]\nsample_peroid = 0.1\n",
        "timing.sample_peroid",
        "did you mean 'timing.sample_period'",
    ),
    (
        "missing-controller",
        MINIMAL.replace('controller = "leaderless"', ""),
        "controller",
        "one of",
    ),
    (
        "bad-enum",
        MINIMAL.replace('"leaderless"', '"leaderles"'),
        "controller",
        "'leaderless', 'leader_follower', 'conventional'",
    ),
    ("bool-not-number", MINIMAL + "[vehicle]\ng2 = true\n", "vehicle.g2", "a number"),
    ("g1-zero", MINIMAL + "[vehicle]\ng1 = 0\n", "vehicle.g1", "other than 0"),
    ("nan", MINIMAL + "[design]\nr_c = nan\n", "design.r_c", "a finite number"),
    ("inf", MINIMAL + "[timing]\nduration = inf\n", "timing.duration", "a finite number"),
    ("negative-period", MINIMAL + "[timing]\nsample_period = -1\n", "timing.sample_period", "> 0"),
    ("loss-range", MINIMAL + "[network]\nloss = 1.5\n", "network.loss", "in [0, 1)"),
    ("r_c-zero", MINIMAL + "[design]\nr_c = 0\n", "design.r_c", "> 0"),
    (
        "initial-size",
        MINIMAL + "[initial]\nx = [1, 2, 3, 4]\n",
        "initial.x",
        "5 numbers (one per vehicle)",
    ),
    (
        "initial-item-type",
        MINIMAL + '[initial]\nx = [1, 2, "3", 4, 5]\n',
        "initial.x[2]",
        "a number",
    ),
    (
        "Q_c-shape",
        MINIMAL + "[design]\nQ_c = [[1, 0, 0], [0, 1, 0]]\n",
        "design.Q_c[0]",
        "2 numbers",
    ),
    (
        "Q_c-asymmetric",
        MINIMAL + "[design]\nQ_c = [[1, 0.5], [0, 1]]\n",
        "design.Q_c",
        "symmetric",
    ),
    (
        "Q_o-size",
        MINIMAL + "[design]\nQ_o = [[1, 0], [0, 1]]\n",
        "design.Q_o",
        "3 rows (Q_o is (2+nz)x(2+nz) = 3x3)",
    ),
    (
        "z-row-length",
        MINIMAL
        + '[disturbance]\nshape = "ramp"\ninitial = [[1, 0], [1, 0], [1], [1, 0], [1, 0]]\n',
        "disturbance.initial[2]",
        "2 numbers",
    ),
    (
        "id-out-of-range",
        MINIMAL.replace("absolute = [1, 2]", "absolute = [1, 6]"),
        "graph.absolute[1]",
        "1..5",
    ),
    (
        "edge-id-out-of-range",
        MINIMAL.replace("[4, 5]]", "[4, 5]]\nn = 4"),
        "graph.edges[4]",
        "vehicle ids in 1..4 (graph.n = 4)",
    ),
    (
        "self-loop",
        MINIMAL.replace("[4, 5]]", "[4, 5], [3, 3]]"),
        "graph.edges[5]",
        "no self-loops",
    ),
    (
        "duplicate-edge",
        MINIMAL.replace("[4, 5]]", "[4, 5], [2, 1]]"),
        "graph.edges[5]",
        "same as graph.edges[0]",
    ),
    (
        "bad-weight",
        MINIMAL.replace("[4, 5]]", "[4, 5, -1]]"),
        "graph.edges[4][2]",
        "> 0",
    ),
    (
        "alpha_v-leader-follower",
        MINIMAL.replace('"leaderless"', '"leader_follower"')
        + '[design]\nalpha_v = 1.0\n[leader]\nprofile = "constant"\n',
        "design.alpha_v",
        "leaderless only",
    ),
    (
        "leader-missing",
        MINIMAL.replace('"leaderless"', '"leader_follower"'),
        "leader",
        "[leader] table",
    ),
    (
        "leader-not-allowed",
        MINIMAL + '[leader]\nprofile = "constant"\n',
        "leader",
        "leader_follower",
    ),
    (
        "conventional-absolute",
        MINIMAL.replace('"leaderless"', '"conventional"'),
        "graph.absolute",
        "no absolute measurements",
    ),
    (
        "omega-missing",
        MINIMAL + '[disturbance]\nshape = "sinusoid"\nvalues = [1, 2, 3, 4, 5]\n',
        "disturbance.omega",
        "omega > 0",
    ),
    (
        "omega-not-applicable",
        MINIMAL + "[disturbance]\nomega = 0.5\n",
        "disturbance.omega",
        "'sinusoid' or 'constant_sinusoid' only",
    ),
    (
        "two-initial-forms",
        MINIMAL + "[disturbance]\nvalues = [1, 2, 3, 4, 5]\nrandom = { scale = 1.0 }\n",
        "disturbance.random",
        "only one of",
    ),
    (
        "custom-S_d-size",
        MINIMAL + '[disturbance]\nshape = "custom"\nC_d = [1, 0]\nS_d = [[0]]\n',
        "disturbance.S_d",
        "2 rows",
    ),
    (
        "steps-first-time",
        MINIMAL.replace('"leaderless"', '"leader_follower"')
        + '[leader]\nprofile = "steps"\nsteps = [[1.0, 2.0]]\n',
        "leader.steps[0][0]",
        "first step starts at t = 0",
    ),
    (
        "steps-not-increasing",
        MINIMAL.replace('"leaderless"', '"leader_follower"')
        + '[leader]\nprofile = "steps"\nsteps = [[0, 2.0], [5, 1.0], [5, 3.0]]\n',
        "leader.steps[2][0]",
        "strictly increasing",
    ),
    (
        "square-key-for-constant",
        MINIMAL.replace('"leaderless"', '"leader_follower"')
        + '[leader]\nprofile = "constant"\nlow = 1.0\n',
        "leader.low",
        "profile = 'square' only",
    ),
    (
        "bad-delay-unit",
        MINIMAL + '[network]\ndelay = "30 parsecs"\n',
        "network.delay",
        "a duration with a unit",
    ),
    (
        "link-not-an-edge",
        MINIMAL + "[[network.link]]\nfrom = 1\nto = 5\nloss = 0.2\n",
        "network.link[0].to",
        "graph edge",
    ),
    (
        "link-loss-range",
        MINIMAL + "[[network.link]]\nfrom = 1\nto = 2\nloss = -0.2\n",
        "network.link[0].loss",
        "in [0, 1)",
    ),
    (
        "link-staleness-not-per-link",
        MINIMAL + '[[network.link]]\nfrom = 1\nto = 2\nstaleness = "hold"\n',
        "network.link[0].staleness",
        "a known key",
    ),
    (
        "outage-both",
        MINIMAL + "[[network.outage]]\nvehicle = 3\nlink = [1, 2]\nstart = 1\nend = 2\n",
        "network.outage[0].vehicle",
        "exactly one of",
    ),
    (
        "outage-end-before-start",
        MINIMAL + "[[network.outage]]\nvehicle = 3\nstart = 5\nend = 2\n",
        "network.outage[0].end",
        "after start = 5",
    ),
    (
        "burst-length",
        MINIMAL + "[network]\nburst_length = 0.5\n",
        "network.burst_length",
        ">= 1",
    ),
    (
        "record-every-float",
        MINIMAL + "[timing]\nrecord_every = 2.0\n",
        "timing.record_every",
        "integer",
    ),
    (
        "ring-too-small",
        'controller = "leaderless"\n[graph]\nkind = "ring"\nn = 2\n',
        "graph.n",
        ">= 3",
    ),
    (
        "generator-n-missing",
        'controller = "leaderless"\n[graph]\nkind = "path"\n',
        "graph.n",
        "vehicle count",
    ),
    (
        "rows-for-ring",
        'controller = "leaderless"\n[graph]\nkind = "ring"\nn = 5\nrows = 2\n',
        "graph.rows",
        "kind = 'grid' only",
    ),
    (
        "radius-range",
        'controller = "leaderless"\n[graph]\nkind = "random_geometric"\nn = 5\nradius = 3\n',
        "graph.radius",
        "in (0, 2]",
    ),
    (
        "edges-with-generator",
        'controller = "leaderless"\n[graph]\nkind = "ring"\nn = 5\nedges = [[1, 2]]\n',
        "graph.edges",
        "generates the edges",
    ),
    ("no-graph", 'controller = "leaderless"\n', "graph.kind", "'edges = [[i, j], ...]'"),
    (
        "every-zero",
        MINIMAL.replace("absolute = [1, 2]", "absolute = { every = 0 }"),
        "graph.absolute.every",
        ">= 1",
    ),
    (
        "observer-row",
        MINIMAL + "[initial.observer_for]\n3 = [1, 2]\n",
        "initial.observer_for.3",
        "3 numbers",
    ),
    (
        "observer-id",
        MINIMAL + "[initial.observer_for]\n9 = [1, 2, 0]\n",
        "initial.observer_for.9",
        "1..5",
    ),
    (
        "zenoh-endpoint",
        MINIMAL + '[zenoh]\nlisten = ["127.0.0.1:7447"]\n',
        "zenoh.listen[0]",
        "tcp/",
    ),
    (
        "zenoh-config-missing",
        MINIMAL + '[zenoh]\nconfig_file = "nope.json5"\n',
        "zenoh.config_file",
        "existing Zenoh json5",
    ),
    ("rerun-connect-url", MINIMAL + '[rerun]\nsink = "connect"\n', "rerun.url", "viewer's URL"),
    ("rerun-port", MINIMAL + "[rerun]\nweb_port = 70000\n", "rerun.web_port", "in [1, 65535]"),
    ("section-not-table", "timing = 3\n" + MINIMAL, "timing", "a table"),
]


@pytest.mark.parametrize(("text", "key", "fragment"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_raises_config_error_naming_file_key_and_expectation(
    tmp_path: Path, text: str, key: str, fragment: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    err = info.value
    message = str(err)
    assert err.file == str(path)
    assert err.key == key
    assert fragment in err.expected
    assert message.startswith(f"{path}: {key}: expected ")
    assert fragment in message
    assert "\n" not in message


def test_toml_syntax_error_carries_line_and_column(tmp_path: Path) -> None:
    path = write(tmp_path, 'controller = "leaderless"\n[graph]\nedges = [[1, 2]]\nn = = 2\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == "<toml>"
    assert "(at line 4, column 5)" in str(info.value)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "absent.toml")
    assert info.value.key == "<file>"
    assert (
        str(info.value) == f"{tmp_path / 'absent.toml'}: <file>: expected an existing "
        "scenario file, got no such file"
    )
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path)
    assert info.value.key == "<file>"


def test_unknown_key_without_a_close_match_lists_the_known_keys(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "[timing]\nzzz = 1\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == "timing.zzz"
    assert "did you mean" not in str(info.value)
    assert "sample_period" in info.value.expected
    assert info.value.got == "an unknown key"


# --- defaults, forms and round trip ----------------------------------------------------


def test_defaults_are_filled_in(tmp_path: Path) -> None:
    scn = load_scenario(write(tmp_path, MINIMAL, "my-fleet.toml"))
    assert scn.name == "my-fleet"
    assert scn.description == ""
    assert scn.seed == 0
    assert scn.design.alpha_v == 1.0
    assert scn.design.cancellation == "interval_mean"
    assert scn.disturbance.initial == ((0.0,),) * 5
    assert scn.initial.x == (0.0,) * 5
    assert (scn.timing.sample_period, scn.timing.duration, scn.timing.steps) == (0.01, 30.0, 3000)
    assert scn.criteria.speed == 1e-3
    assert scn.network.impairment(1, 2).loss == 0.0
    assert scn.zenoh.lease == 1.0 and scn.zenoh.multicast_scouting is False
    assert (scn.rerun.sink, scn.rerun.web_port, scn.rerun.grpc_port) == ("save", 9090, 9876)


def test_network_links_outages_and_units(tmp_path: Path) -> None:
    text = MINIMAL + (
        '[network]\nloss = 0.1\ndelay = "20ms"\njitter = "250us"\n'
        "[[network.link]]\nfrom = 2\nto = 1\nloss = 0.3\ndelay = 0.5\n"
        "[[network.outage]]\nvehicle = 3\nstart = 10.0\nend = 12.0\n"
        "[[network.outage]]\nlink = [4, 5]\nstart = 1\nend = 2\n"
    )
    net = load_scenario(write(tmp_path, text)).network
    assert net.delay == pytest.approx(0.02)
    assert net.jitter == pytest.approx(250e-6)
    override = net.impairment(2, 1)
    assert (override.loss, override.delay, override.jitter) == (0.3, 0.5, net.jitter)
    assert net.impairment(1, 2).loss == 0.1  # the reverse direction keeps the defaults
    assert [(o.vehicle, o.link, o.start, o.end) for o in net.outages] == [
        (3, None, 10.0, 12.0),
        (None, (4, 5), 1.0, 2.0),
    ]


def test_disturbance_values_and_random_forms() -> None:
    base: dict[str, Any] = {"controller": "leaderless", "graph": {"kind": "path", "n": 3}}
    ramp = scenario_from_dict({**base, "disturbance": {"shape": "ramp", "values": [1, 2, 3]}})
    assert ramp.disturbance.initial == ((1.0, 0.0), (2.0, 0.0), (3.0, 0.0))
    cs = scenario_from_dict(
        {**base, "disturbance": {"shape": "constant_sinusoid", "omega": 2.0, "values": [1, 2, 3]}}
    )
    assert cs.disturbance.S_d == ((0.0, 0.0, 0.0), (0.0, 0.0, 2.0), (0.0, -2.0, 0.0))
    assert cs.disturbance.initial[1] == (2.0, 0.0, 0.0)
    r1 = scenario_from_dict({**base, "disturbance": {"random": {"scale": 5.0}}})
    r2 = scenario_from_dict({**base, "seed": 1, "disturbance": {"random": {"scale": 5.0}}})
    assert r1.disturbance.initial != r2.disturbance.initial
    assert all(-5.0 <= row[0] <= 5.0 for row in r1.disturbance.initial)


def test_observer_for_sparse_rows() -> None:
    data = tomllib.loads(MINIMAL + "[initial.observer_for]\n3 = [10, -15, 0]\n")
    scn = scenario_from_dict(data)
    assert scn.initial.observer[2] == (10.0, -15.0, 0.0)
    assert scn.initial.observer[0] == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_to_dict_and_to_toml_round_trip(path: Path, tmp_path: Path) -> None:
    scn = load_scenario(path)
    data = scenario_to_dict(scn)
    assert scenario_from_dict(data, scn.source) == scn
    out = write(tmp_path, scenario_to_toml(scn), path.name)
    again = load_scenario(out)
    assert again == replace(scn, source=str(out))


def test_round_trip_keeps_links_outages_leader_steps_and_custom_shape(tmp_path: Path) -> None:
    text = (
        MINIMAL.replace('"leaderless"', '"leader_follower"')
        + '[leader]\nprofile = "steps"\nsteps = [[0, 1.0], [4.5, -2.0]]\n'
        + '[disturbance]\nshape = "custom"\nS_d = [[0, 1], [-1, 0]]\nC_d = [1, 0]\n'
        + "random = { scale = 2.0, seed = 9 }\n"
        + '[[network.link]]\nfrom = 4\nto = 5\njitter = "3ms"\njitter_distribution = "normal"\n'
        + "[[network.outage]]\nlink = [1, 3]\nstart = 0\nend = 0.5\n"
        + '[zenoh]\nlisten = ["tcp/127.0.0.1:7447"]\nfleet = "demo-1"\n'
    )
    scn = load_scenario(write(tmp_path, text))
    assert scn.leader is not None and profile_of(scn).value(5.0) == -2.0
    assert scenario_from_dict(scenario_to_dict(scn), scn.source) == scn
    assert load_scenario(write(tmp_path, scenario_to_toml(scn), "again.toml")).network == (
        scn.network
    )


@settings(max_examples=40, deadline=None)
@given(
    period=st.floats(min_value=1e-4, max_value=1.0, allow_nan=False),
    loss=st.floats(min_value=0.0, max_value=0.999, allow_nan=False),
    n=st.integers(min_value=3, max_value=40),
)
def test_valid_overrides_always_round_trip(period: float, loss: float, n: int) -> None:
    scn = load_scenario(
        CONFIGS / "ring-20.toml",
        {"timing.sample_period": period, "network.loss": loss, "vehicles": n},
    )
    assert (scn.timing.sample_period, scn.network.loss, scn.n) == (period, loss, n)
    assert math.isclose(scn.network.impairment(1, 2).loss, loss)
    assert scenario_from_dict(scenario_to_dict(scn), scn.source) == scn


# --- leader-follower graphs: H ≻ 0, not connectivity (issue 11 item 7) ------------------

# Two components, {1, 2, 3} and {4, 5, 6}, each with one vehicle that hears the leader.
LF_TWO_COMPONENTS = """
controller = "leader_follower"
[graph]
edges = [[1, 2], [2, 3], [4, 5], [5, 6]]
absolute = [1, 5]
[disturbance]
values = [2.0, 5.0, 3.0, 9.0, 4.0, -1.0]
[initial]
x = [-10.0, 15.0, 10.0, -30.0, 20.0, 5.0]
[leader]
profile = "constant"
x0 = 7.5
[timing]
duration = 45.0
"""


def test_leader_follower_two_components_each_hearing_the_leader_reach_the_rally_point(
    tmp_path: Path,
) -> None:
    from rallypoint.model.reference import simulate_sampled
    from rallypoint.scenario.resolve import resolve

    res = resolve(load_scenario(write(tmp_path, LF_TWO_COMPONENTS)))
    assert len(res.topology.components()) == 2
    cert = res.design.certification
    assert cert.controller_max_real < 0 and cert.observer_max_real < 0
    assert cert.exhaustive and res.design.spectra.mu1 > 0
    assert res.design.spectra.lambda2 == 0.0  # two components: L has two zero eigenvalues
    sim = simulate_sampled(
        res.law, res.topology, res.initial, res.scenario.timing.duration, profile=res.profile
    )
    final_x = sim.trajectory.x[-1]
    assert final_x == pytest.approx([7.5] * 6, abs=0.05)
    assert abs(sim.trajectory.v[-1]).max() < 1e-3


def test_leader_follower_component_without_the_leader_is_rejected(tmp_path: Path) -> None:
    from rallypoint.scenario.resolve import resolve

    text = LF_TWO_COMPONENTS.replace("absolute = [1, 5]", "absolute = [1, 2]")
    with pytest.raises(ConfigError) as info:
        resolve(load_scenario(write(tmp_path, text)))
    err = info.value
    assert err.key == "graph.absolute"
    assert "{4, 5, 6}" in str(err) and "hears the leader" in str(err)


def test_leaderless_still_needs_a_connected_graph(tmp_path: Path) -> None:
    from rallypoint.scenario.resolve import resolve

    text = LF_TWO_COMPONENTS.replace('"leader_follower"', '"leaderless"').split("[leader]")[0]
    with pytest.raises(ConfigError) as info:
        resolve(load_scenario(write(tmp_path, text)))
    assert info.value.key == "graph.edges"
    assert "not connected" in str(info.value)


# --- the vehicle count: graph.n, or the largest id (issue 15 item 4) --------------------

PAPER_TEXT = (CONFIGS / "paper-leaderless.toml").read_text(encoding="utf-8")
PAPER_EDGES_LINE = "edges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5]]"


def paper_with(edges_line: str) -> str:
    assert PAPER_TEXT.count(PAPER_EDGES_LINE) == 1
    return PAPER_TEXT.replace(PAPER_EDGES_LINE, edges_line)


@pytest.mark.parametrize(
    ("edges_line", "key", "fragments"),
    [
        # An edge removed: vehicle 5 has none left, and the count dropped to 4.
        (
            "edges = [[1, 2], [1, 3], [2, 4], [3, 4]]",
            "graph.edges",
            ("an edge on vehicle 5", "give 5 vehicles", "set graph.n = 5", "vehicles 1..4 only"),
        ),
        # A typo'd id: the count rose to 9.
        (
            "edges = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 9]]",
            "graph.edges[4]",
            ("vehicle ids in 1..5", "give 5 vehicles", "[4, 9] (vehicle 9 is out of range)"),
        ),
        # graph.n given: it is the count, and the edges are checked against it.
        (
            "n = 5\nedges = [[1, 2], [1, 3], [2, 4], [9, 4], [4, 5]]",
            "graph.edges[3]",
            ("vehicle ids in 1..5 (graph.n = 5)", "[9, 4] (vehicle 9 is out of range)"),
        ),
    ],
    ids=["edge-removed", "id-too-large", "graph-n"],
)
def test_vehicle_count_errors_name_the_graph(
    tmp_path: Path, edges_line: str, key: str, fragments: tuple[str, ...]
) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, paper_with(edges_line)))
    assert info.value.key == key, str(info.value)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_graph_n_drives_the_vehicle_count(tmp_path: Path) -> None:
    # Vehicle 6 has no edge: with graph.n = 6 the arrays are sized 6 and the graph is
    # reported as disconnected by resolve (not as a size error of the disturbance).
    from rallypoint.scenario.resolve import resolve

    text = (
        paper_with("n = 6\n" + PAPER_EDGES_LINE)
        .replace("values = [2.0, 5.0, 3.0, 9.0, 4.0]", "values = [2.0, 5.0, 3.0, 9.0, 4.0, 1.0]")
        .replace("x = [-10.0, 15.0, 10.0, -30.0, 20.0]", "x = [-10.0, 15.0, 10.0, -30.0, 20.0, 0]")
        .replace("v = [20.0, -15.0, 15.0, 20.0, -30.0]", "v = [20.0, -15.0, 15.0, 20.0, -30.0, 0]")
    )
    scn = load_scenario(write(tmp_path, text))
    assert scn.n == 6 and len(scn.initial.x) == 6
    with pytest.raises(ConfigError) as info:
        resolve(scn)
    assert info.value.key == "graph.edges" and "{6}" in str(info.value)


def test_vehicle_id_errors_read_as_english(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, paper_with("edges = [[1, 2], [0, 3]]")))
    assert info.value.key == "graph.edges[1]"
    assert "an integer >= 1" in info.value.expected
    assert " in >=" not in str(info.value)


# --- durations: one parser, units required for strings (issue 15 item 4, issue 10 item 4) -


@pytest.mark.parametrize(
    ("value", "seconds"),
    [(0.03, 0.03), (0, 0.0), ("30ms", 0.03), ("0.5s", 0.5), ("250us", 250e-6), ("0", 0.0)],
)
def test_toml_durations_numbers_are_seconds_strings_need_a_unit(
    value: object, seconds: float
) -> None:
    scn = load_scenario(CONFIGS / "paper-leaderless.toml", {"network.jitter": value})
    assert scn.network.jitter == pytest.approx(seconds, rel=1e-12, abs=0)


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        ("30", "a duration with a unit, e.g. 10ms or 0.01s (or a number of seconds)"),
        ("-5ms", "a duration >= 0"),
        (-0.005, "a duration >= 0"),
        ("1e999s", "a finite duration"),
        (True, "a duration: a number of seconds or a string with a unit"),
    ],
)
def test_toml_duration_errors(value: object, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(CONFIGS / "paper-leaderless.toml", {"network.delay": value})
    assert info.value.key == "network.delay"
    assert fragment in info.value.expected


def test_one_duration_parser() -> None:
    from rallypoint.scenario import validate
    from rallypoint.scenario.durations import DurationError, parse_duration
    from rallypoint.sweep import grid as sweep_grid

    assert parse_duration("20ms") == pytest.approx(0.02)
    assert parse_duration("-0ms") == 0.0
    with pytest.raises(DurationError, match=r"with a unit, e\.g\. 10ms or 0\.01s, got '10'"):
        parse_duration("10")
    # The sweep grid and the scenario both go through it; neither keeps a regex of its own.
    assert not hasattr(sweep_grid, "_DURATION") and not hasattr(validate, "_DURATION")
    with pytest.raises(ValueError, match="with a unit"):
        sweep_grid.parse_delay("10")
