"""Parsers for the scenario sections other than ``[graph]``.

Each ``parse_<section>(top, ...)`` reads one section of the top-level :class:`Table`,
fills every default and returns its frozen spec; randomness is drawn here, once.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.link_faults import FAULT_FIELDS
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.schema import (
    CANCELLATIONS,
    CLOCKS,
    DISTURBANCE_SHAPES,
    JITTER_DISTRIBUTIONS,
    LEADER_PROFILES,
    RERUN_SINKS,
    SECURITY_MODES,
    STALENESS,
    ZENOH_MODES,
    CriteriaSpec,
    DesignSpec,
    DisturbanceSpec,
    GraphSpec,
    InitialSpec,
    LeaderSpec,
    LinkImpairment,
    Matrix,
    NetworkSpec,
    Outage,
    RerunSpec,
    SecuritySpec,
    TimingSpec,
    VehicleSpec,
    ZenohSpec,
    disturbance_matrices,
)
from rallypoint.scenario.validate import (
    Table,
    check_symmetric,
    describe,
    to_duration,
    to_list,
    to_matrix,
    to_numbers,
    vehicle_id,
)

__all__ = [
    "parse_criteria",
    "parse_design",
    "parse_disturbance",
    "parse_initial",
    "parse_leader",
    "parse_network",
    "parse_rerun",
    "parse_security",
    "parse_timing",
    "parse_vehicle",
    "parse_zenoh",
]

FloatArray = NDArray[np.float64]
_IMPAIR = FAULT_FIELDS
_LEADER_KEY_PROFILE = {
    "x0": "constant",
    "low": "square",
    "high": "square",
    "half_period": "square",
    "start": "square",
    "steps": "steps",
}
_FLEET_NAME = re.compile(r"^[A-Za-z0-9_.-]*$")


def parse_vehicle(top: Table) -> VehicleSpec:
    """``[vehicle]``: output gains ``g1 != 0`` and ``g2``."""
    t = top.sub("vehicle", ("g1", "g2"))
    spec = VehicleSpec(g1=t.number("g1", 1.0, ne=0.0), g2=t.number("g2", 0.0))
    t.done()
    return spec


def parse_criteria(top: Table) -> CriteriaSpec:
    """``[criteria]``: the end-of-run tolerances for stationary consensus."""
    t = top.sub("criteria", ("spread", "speed", "stop_error", "settle_window"))
    spec = CriteriaSpec(
        spread=t.number("spread", 0.05, gt=0),
        speed=t.number("speed", 1e-3, gt=0),
        stop_error=t.number("stop_error", 0.05, gt=0),
        settle_window=t.number("settle_window", 1.0, ge=0),
    )
    t.done()
    return spec


def _value_state(shape: str, c: float) -> tuple[float, ...]:
    # `values` names the one number per vehicle a user thinks in: offset or amplitude.
    return {
        "constant": (c,),
        "ramp": (c, 0.0),
        "sinusoid": (0.0, c),
        "constant_sinusoid": (c, 0.0, 0.0),
    }[shape]


def _uniform(scale: float, shape: tuple[int, ...], rng: np.random.Generator) -> FloatArray:
    return rng.uniform(-scale, scale, size=shape)


def _to_rows(a: FloatArray) -> Matrix:
    return tuple(tuple(float(x) for x in row) for row in a)


def parse_disturbance(top: Table, n: int, seed: int) -> DisturbanceSpec:
    """``[disturbance]``: exosystem shape and every vehicle's ``z_i(0)`` (drawn if random)."""
    t = top.sub("disturbance", ("shape", "omega", "S_d", "C_d", "initial", "values", "random"))
    shape = t.choice("shape", DISTURBANCE_SHAPES, "constant")
    omega = None
    if shape in ("sinusoid", "constant_sinusoid"):
        if not t.has("omega"):
            raise t.fail("omega", f"a frequency omega > 0 (rad/s) for shape = {shape!r}", "nothing")
        omega = t.number("omega", gt=0)
    else:
        t.forbid("omega", "applies to shape = 'sinusoid' or 'constant_sinusoid' only")
    if shape == "custom":
        c_items = to_list(
            t.require("C_d", " for shape = 'custom'"),
            t.source,
            t.key("C_d"),
            "an array of nz >= 1 numbers",
        )
        if not c_items:
            raise t.fail("C_d", "an array of nz >= 1 numbers", "an empty array")
        nz = len(c_items)
        C_d = to_numbers(c_items, t.source, t.key("C_d"), nz, "nz = len(C_d)")
        S_d = to_matrix(
            t.require("S_d", " for shape = 'custom'"),
            t.source,
            t.key("S_d"),
            nz,
            nz,
            f"S_d is nz x nz, nz = len(C_d) = {nz}",
            f"nz = {nz}",
        )
    else:
        for k in ("S_d", "C_d"):
            t.forbid(k, f"shape = {shape!r} fixes S_d and C_d; use shape = 'custom'")
        S_d, C_d = disturbance_matrices(shape, omega)
        nz = len(C_d)
    given = [k for k in ("initial", "values", "random") if t.has(k)]
    if len(given) > 1:
        raise t.fail(
            given[1],
            "only one of 'initial', 'values', 'random'",
            f"both {given[0]!r} and {given[1]!r}",
        )
    if "initial" in given:
        initial = to_matrix(
            t.raw("initial"),
            t.source,
            t.key("initial"),
            n,
            nz,
            "one per vehicle",
            f"z_i(0): nz = {nz} for shape {shape!r}",
        )
    elif "values" in given:
        if shape == "custom":
            raise t.fail("values", "'initial' or 'random' for shape = 'custom'", "'values'")
        values = to_numbers(t.raw("values"), t.source, t.key("values"), n, "one per vehicle")
        initial = tuple(_value_state(shape, c) for c in values)
    elif "random" in given:
        rt = t.sub("random", ("scale", "seed"))
        rng = np.random.default_rng(rt.integer("seed", seed + 1, ge=0))
        initial = _to_rows(_uniform(rt.number("scale", gt=0), (n, nz), rng))
        rt.done()
    else:
        initial = tuple((0.0,) * nz for _ in range(n))
    t.done()
    return DisturbanceSpec(shape=shape, nz=nz, S_d=S_d, C_d=C_d, initial=initial, omega=omega)


def parse_initial(top: Table, n: int, nz: int, seed: int) -> InitialSpec:
    """``[initial]``: true ``x``, ``v`` (given or drawn) and observer initial states."""
    t = top.sub("initial", ("x", "v", "random", "observer", "observer_for"))
    if t.has("random"):
        for k in ("x", "v"):
            if t.has(k):
                raise t.fail(k, "either x/v or random, not both", describe(t.raw(k)))
        rt = t.sub("random", ("x_scale", "v_scale", "seed"))
        x_scale, v_scale = rt.number("x_scale", 0.0, ge=0), rt.number("v_scale", 0.0, ge=0)
        rng = np.random.default_rng(rt.integer("seed", seed + 2, ge=0))
        x = tuple(float(a) for a in _uniform(x_scale, (n,), rng))
        v = tuple(float(a) for a in _uniform(v_scale, (n,), rng))
        rt.done()
    else:
        x = to_numbers(t.raw("x", [0.0] * n), t.source, t.key("x"), n, "one per vehicle")
        v = to_numbers(t.raw("v", [0.0] * n), t.source, t.key("v"), n, "one per vehicle")
    width = 2 + nz
    row_what = f"x̂, v̂ and nz = {nz} entries of ẑ"
    if t.has("observer") and t.has("observer_for"):
        raise t.fail(
            "observer_for",
            "either 'observer' (every row) or 'observer_for' (some vehicles), not both",
            "both",
        )
    if t.has("observer"):
        observer = to_matrix(
            t.raw("observer"), t.source, t.key("observer"), n, width, "one per vehicle", row_what
        )
    else:
        rows = [(0.0,) * width for _ in range(n)]
        sparse = t.raw("observer_for", {})
        if not isinstance(sparse, Mapping):
            raise t.fail("observer_for", "a table of vehicle id -> row", describe(sparse))
        for id_text, row in sparse.items():
            key = f"{t.key('observer_for')}.{id_text}"
            if not id_text.isdigit() or not 1 <= int(id_text) <= n:
                raise ConfigError(
                    t.source, key, f"a vehicle id in 1..{n} as the key", repr(id_text)
                )
            rows[int(id_text) - 1] = to_numbers(row, t.source, key, width, row_what)
        observer = tuple(rows)
    t.done()
    return InitialSpec(x=x, v=v, observer=observer)


def _weight(t: Table, k: str, size: int, what: str) -> Matrix:
    value = t.raw(k, "identity")
    if isinstance(value, str):
        if value != "identity":
            raise t.fail(k, f"'identity' or a {size}x{size} matrix ({what})", describe(value))
        return tuple(tuple(1.0 if i == j else 0.0 for j in range(size)) for i in range(size))
    m = to_matrix(value, t.source, t.key(k), size, size, what, what)
    check_symmetric(m, t.source, t.key(k))
    return m


def parse_design(top: Table, controller: str, nz: int) -> DesignSpec:
    """``[design]``: LQR weights, ``alpha_v`` (leaderless only) and the cancellation mode."""
    t = top.sub("design", ("alpha_v", "Q_c", "r_c", "Q_o", "r_o", "cancellation"))
    alpha_v = None
    if controller == "leaderless":
        alpha_v = t.number("alpha_v", 1.0, gt=0)
    else:
        t.forbid("alpha_v", "alpha_v applies to leaderless only")
    size = 2 + nz
    spec = DesignSpec(
        Q_c=_weight(t, "Q_c", 2, "Q_c is 2x2"),
        r_c=t.number("r_c", 1.0, gt=0),
        Q_o=_weight(t, "Q_o", size, f"Q_o is (2+nz)x(2+nz) = {size}x{size}"),
        r_o=t.number("r_o", 1.0, gt=0),
        cancellation=t.choice("cancellation", CANCELLATIONS, "interval_mean"),
        alpha_v=alpha_v,
    )
    t.done()
    return spec


def parse_leader(top: Table, controller: str) -> LeaderSpec | None:
    """``[leader]``: required for leader-follower, rejected otherwise (then ``None``)."""
    if controller != "leader_follower":
        top.forbid("leader", "[leader] applies to controller = 'leader_follower' only")
        return None
    if not top.has("leader"):
        raise top.fail(
            "leader",
            "a [leader] table (the rally-point profile) for controller = 'leader_follower'",
            "nothing",
        )
    t = top.sub("leader", ("profile", *_LEADER_KEY_PROFILE))
    profile = t.choice("profile", LEADER_PROFILES)
    for k, needs in _LEADER_KEY_PROFILE.items():
        if needs != profile:
            t.forbid(k, f"applies to profile = {needs!r} only")
    if profile == "constant":
        spec = LeaderSpec("constant", x0=t.number("x0", 0.0))
    elif profile == "square":
        spec = LeaderSpec(
            "square",
            low=t.number("low"),
            high=t.number("high"),
            half_period=t.number("half_period", gt=0),
            start=t.number("start", 0.0, ge=0),
        )
    else:
        key = t.key("steps")
        items = to_list(t.require("steps"), t.source, key, "an array of [t, x0] pairs")
        if not items:
            raise t.fail("steps", "at least one [t, x0] pair", "an empty array")
        steps: list[tuple[float, float]] = []
        for idx, item in enumerate(items):
            time, x0 = to_numbers(item, t.source, f"{key}[{idx}]", 2, "[t, x0]")
            if idx == 0 and time != 0.0:
                raise ConfigError(
                    t.source, f"{key}[0][0]", "0 (the first step starts at t = 0)", f"{time:g}"
                )
            if steps and time <= steps[-1][0]:
                raise ConfigError(
                    t.source,
                    f"{key}[{idx}][0]",
                    f"a time > {steps[-1][0]:g} (strictly increasing)",
                    f"{time:g}",
                )
            steps.append((time, x0))
        spec = LeaderSpec("steps", steps=tuple(steps))
    t.done()
    return spec


def parse_timing(top: Table) -> TimingSpec:
    """``[timing]``: sample period, duration, clock."""
    t = top.sub("timing", ("sample_period", "duration", "clock", "time_scale", "record_every"))
    period = t.number("sample_period", 0.01, gt=0)
    duration = t.number("duration", 30.0, gt=0)
    if duration < period:
        raise t.fail("duration", f"at least one sample period (>= {period:g} s)", f"{duration:g}")
    spec = TimingSpec(
        sample_period=period,
        duration=duration,
        clock=t.choice("clock", CLOCKS, "realtime"),
        time_scale=t.number("time_scale", 1.0, gt=0),
        record_every=t.integer("record_every", 1, ge=1),
    )
    t.done()
    return spec


def _impairment(t: Table, base: LinkImpairment, src: int, dst: int) -> LinkImpairment:
    return LinkImpairment(
        src=src,
        dst=dst,
        loss=t.number("loss", base.loss, ge=0, lt=1),
        burst_length=t.number("burst_length", base.burst_length, ge=1),
        delay=to_duration(t.raw("delay", base.delay), t.source, t.key("delay")),
        jitter=to_duration(t.raw("jitter", base.jitter), t.source, t.key("jitter")),
        jitter_distribution=t.choice(
            "jitter_distribution", JITTER_DISTRIBUTIONS, base.jitter_distribution
        ),
        duplicate=t.number("duplicate", base.duplicate, ge=0, lt=1),
        reorder=t.number("reorder", base.reorder, ge=0, lt=1),
    )


def parse_network(top: Table, graph: GraphSpec, controller: str = "leaderless") -> NetworkSpec:
    """``[network]``: default impairment, ``[[network.link]]`` overrides, outages."""
    t = top.sub(
        "network", (*_IMPAIR, "staleness", "impair_sensor", "impair_control", "link", "outage")
    )
    base = _impairment(t, LinkImpairment(src=0, dst=0), 0, 0)
    edge_set = {(i, j) for i, j, _ in graph.edges}
    links: list[LinkImpairment] = []
    for idx, item in enumerate(
        to_list(t.raw("link", []), t.source, t.key("link"), "an array of [[network.link]] tables")
    ):
        lt = Table(item, t.source, f"{t.key('link')}[{idx}]", ("from", "to", *_IMPAIR))
        src = vehicle_id(lt.require("from"), t.source, lt.key("from"), graph.n)
        dst = vehicle_id(lt.require("to"), t.source, lt.key("to"), graph.n)
        if src == dst:
            raise lt.fail("to", "a vehicle other than 'from' (no self-links)", str(dst))
        if (min(src, dst), max(src, dst)) not in edge_set:
            raise lt.fail("to", "the other end of a graph edge", f"{src} -> {dst}, not an edge")
        if any((link.src, link.dst) == (src, dst) for link in links):
            raise lt.fail("from", "each directed link once", f"{src} -> {dst} again")
        links.append(_impairment(lt, base, src, dst))
        lt.done()
    outages: list[Outage] = []
    for idx, item in enumerate(
        to_list(
            t.raw("outage", []), t.source, t.key("outage"), "an array of [[network.outage]] tables"
        )
    ):
        ot = Table(item, t.source, f"{t.key('outage')}[{idx}]", ("vehicle", "link", "start", "end"))
        if ot.has("vehicle") == ot.has("link"):
            raise ot.fail(
                "vehicle",
                "exactly one of 'vehicle = id' or 'link = [from, to]'",
                "both" if ot.has("vehicle") else "neither",
            )
        start = ot.number("start", ge=0)
        end = ot.number("end")
        if end <= start:
            raise ot.fail("end", f"an end time after start = {start:g}", f"{end:g}")
        if ot.has("vehicle"):
            outage = Outage(
                start,
                end,
                vehicle=vehicle_id(ot.raw("vehicle"), t.source, ot.key("vehicle"), graph.n),
            )
        else:
            pair = to_list(ot.raw("link"), t.source, ot.key("link"), "[from, to] vehicle ids")
            if len(pair) != 2:
                raise ot.fail("link", "[from, to] vehicle ids", describe(pair))
            a, b = (
                vehicle_id(p, t.source, f"{ot.key('link')}[{i}]", graph.n)
                for i, p in enumerate(pair)
            )
            if a == b or (min(a, b), max(a, b)) not in edge_set:
                raise ot.fail("link", "[from, to] along a graph edge", f"[{a}, {b}]")
            outage = Outage(start, end, link=(a, b))
        outages.append(outage)
        ot.done()
    staleness = t.choice("staleness", STALENESS, "hold")
    if staleness == "aligned" and controller == "leader_follower":
        # aligned re-pairs the pairwise terms a_ij (x̂_i − x̂_j); the leader term has no
        # partner, and the leader pins the stop point at x_0 under any policy anyway.
        raise t.fail(
            "staleness",
            '"hold" or "predict" with controller = "leader_follower" ("aligned" re-pairs '
            "pairwise consensus terms: leaderless and conventional only)",
            '"aligned"',
        )
    spec = NetworkSpec(
        **base.faults(),
        staleness=staleness,
        impair_sensor=t.boolean("impair_sensor", False),
        impair_control=t.boolean("impair_control", False),
        links=tuple(links),
        outages=tuple(outages),
    )
    t.done()
    return spec


def parse_zenoh(top: Table, base_dir: Path) -> ZenohSpec:
    """``[zenoh]``; a relative ``config_file`` resolves against ``base_dir``."""
    t = top.sub(
        "zenoh",
        (
            "mode",
            "listen",
            "connect",
            "multicast_scouting",
            "gossip",
            "lease",
            "config_file",
            "fleet",
        ),
    )
    endpoints: dict[str, tuple[str, ...]] = {}
    for k in ("listen", "connect"):
        endpoints[k] = t.strings(k)
        for idx, endpoint in enumerate(endpoints[k]):
            proto, _, address = endpoint.partition("/")
            if not proto or not address:
                raise ConfigError(
                    t.source,
                    f"{t.key(k)}[{idx}]",
                    "an endpoint like 'tcp/127.0.0.1:7447'",
                    repr(endpoint),
                )
    config_file = t.string("config_file", "")
    if config_file:
        path = Path(config_file)
        path = path if path.is_absolute() else base_dir / path
        if not path.is_file():
            raise t.fail(
                "config_file",
                "an existing Zenoh json5 config file (relative to the scenario's directory)",
                str(path),
            )
        config_file = str(path.resolve())
    fleet = t.string("fleet", "")
    if not _FLEET_NAME.match(fleet):
        raise t.fail("fleet", "a key-prefix name of letters, digits, '_', '-', '.'", repr(fleet))
    spec = ZenohSpec(
        mode=t.choice("mode", ZENOH_MODES, "peer"),
        listen=endpoints["listen"],
        connect=endpoints["connect"],
        multicast_scouting=t.boolean("multicast_scouting", False),
        gossip=t.boolean("gossip", True),
        lease=t.number("lease", 1.0, gt=0),
        config_file=config_file,
        fleet=fleet,
    )
    t.done()
    return spec


def parse_rerun(top: Table) -> RerunSpec:
    """``[rerun]``: the dashboard's sink."""
    t = top.sub("rerun", ("sink", "url", "web_port", "grpc_port"))
    sink = t.choice("sink", RERUN_SINKS, "save")
    url = t.string("url", "")
    if sink == "connect" and not url:
        raise t.fail("url", "the viewer's URL for sink = 'connect'", "nothing")
    spec = RerunSpec(
        sink=sink,
        url=url,
        web_port=t.integer("web_port", 9090, ge=1, le=65535),
        grpc_port=t.integer("grpc_port", 9876, ge=1, le=65535),
    )
    t.done()
    return spec


def parse_security(top: Table) -> SecuritySpec:
    """``[security]``: ``mode`` (auto | none | mtls) and the clients' ``connect_timeout``."""
    t = top.sub("security", ("mode", "connect_timeout"))
    spec = SecuritySpec(
        mode=t.choice("mode", SECURITY_MODES, "auto"),
        connect_timeout=t.number("connect_timeout", 10.0, gt=0),
    )
    t.done()
    return spec
