"""Load a scenario TOML file (plus CLI overrides) into a resolved :class:`Scenario`, and back.

Only schema-level facts are checked here (types, ranges, sizes, finiteness, unknown keys);
graph connectivity, ``H ≻ 0`` and sampled-loop stability need the maths and are checked by
the model's resolve step, which raises the same :class:`ConfigError`.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.faults import parse_faults
from rallypoint.scenario.graph import parse_graph
from rallypoint.scenario.law_section import (
    DESIGN_WHY,
    build_user_law,
    parse_controller,
    parse_law,
)
from rallypoint.scenario.processes import parse_processes
from rallypoint.scenario.schema import Scenario
from rallypoint.scenario.sections import (
    parse_criteria,
    parse_design,
    parse_disturbance,
    parse_initial,
    parse_leader,
    parse_network,
    parse_rerun,
    parse_security,
    parse_timing,
    parse_vehicle,
    parse_zenoh,
)
from rallypoint.scenario.supervision import parse_supervision
from rallypoint.scenario.validate import Table, describe, to_integer

__all__ = ["load_scenario", "scenario_from_dict", "scenario_to_dict", "scenario_to_toml"]

_TOP = (
    "name",
    "description",
    "controller",
    "seed",
    "vehicle",
    "graph",
    "disturbance",
    "initial",
    "design",
    "leader",
    "timing",
    "criteria",
    "network",
    "zenoh",
    "rerun",
    "supervision",
    "faults",
    "security",
    "law",
    "processes",
)
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def load_scenario(path: str | Path, overrides: Mapping[str, object] | None = None) -> Scenario:
    """Read, validate and resolve a scenario TOML file.

    ``overrides`` maps dotted keys to values (``{"timing.sample_period": 0.02}``) and is
    applied before validation, so CLI flags get the same checks; the special key
    ``vehicles`` re-sizes generated graphs. Raises :class:`ConfigError`.
    """
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(source, "<file>", "an existing scenario file", "no such file") from None
    except OSError as exc:
        raise ConfigError(
            source, "<file>", "a readable scenario file", exc.strerror or type(exc).__name__
        ) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(source, "<toml>", "UTF-8 text", str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<toml>", "valid TOML", str(exc)) from None
    merged, vehicles = _apply_overrides(data, overrides or {}, source)
    try:
        return _build(merged, source, Path(path).parent, vehicles, Path(path).stem)
    except ConfigError as err:
        if overrides and err.key in overrides:
            got = f"{err.got} (from an override)" if err.got else "a value from an override"
            raise ConfigError(err.file, err.key, err.expected, got) from None
        raise


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate and resolve an already-parsed scenario (same schema as the TOML file).

    Relative paths (``zenoh.config_file``) resolve against ``source``'s directory, or the
    working directory when ``source`` is a placeholder such as ``<dict>``.
    """
    is_file = not source.startswith("<")
    base = Path(source).parent if is_file else Path.cwd()
    return _build(data, source, base, None, Path(source).stem if is_file else "scenario")


def _apply_overrides(
    data: Mapping[str, Any], overrides: Mapping[str, object], source: str
) -> tuple[dict[str, Any], int | None]:
    merged: dict[str, Any] = copy.deepcopy(dict(data))
    vehicles = None
    for dotted, value in overrides.items():
        if dotted == "vehicles":
            vehicles = to_integer(value, source, "vehicles", ge=2)
            continue
        parts = dotted.split(".")
        if not all(parts) or "[" in dotted:
            raise ConfigError(
                source,
                dotted,
                "a dotted key of table names such as "
                "'timing.sample_period' (array items cannot be overridden)",
            )
        node = merged
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(
                    source,
                    ".".join(parts[: depth + 1]),
                    f"a table to hold override {dotted!r}",
                    describe(child),
                )
            node = child
        node[parts[-1]] = value
    return merged, vehicles


def _build(
    data: Mapping[str, Any], source: str, base_dir: Path, vehicles: int | None, default_name: str
) -> Scenario:
    top = Table(data, source, "", _TOP)
    name = top.string("name", default_name)
    description = top.string("description", "")
    controller = parse_controller(top)
    law_ref, law_params = parse_law(top, controller, base_dir)
    user = law_ref is not None
    seed = top.integer("seed", 0, ge=0)
    vehicle = parse_vehicle(top)
    graph = parse_graph(top, controller, seed, vehicles)
    disturbance = parse_disturbance(top, graph.n, seed)
    initial = parse_initial(top, graph.n, disturbance.nz, seed)
    if user:  # a user law: no paper design; a leader if [leader] is given
        top.forbid("design", DESIGN_WHY)
        design = parse_design(top, "leader_follower", disturbance.nz)  # the defaults, unused
        leader = parse_leader(top, "leader_follower") if top.has("leader") else None
    else:
        design = parse_design(top, controller, disturbance.nz)
        leader = parse_leader(top, controller)
    timing = parse_timing(top)
    criteria = parse_criteria(top)
    network = parse_network(top, graph, controller)
    if user and network.staleness != "hold":
        raise ConfigError(
            source,
            "network.staleness",
            '"hold" with a user law (the "predict" and "aligned" policies belong to the '
            "built-in law)",
            repr(network.staleness),
        )
    zenoh = parse_zenoh(top, base_dir)
    rerun = parse_rerun(top)
    supervision = parse_supervision(top, timing.clock)
    faults = parse_faults(
        top,
        n=graph.n,
        has_leader=leader is not None,
        duration=timing.duration,
        clock=timing.clock,
    )
    security = parse_security(top)
    processes = parse_processes(top, graph.n)
    top.done()
    if law_ref is not None:  # load and build it now: a bad law fails before anything runs
        build_user_law(source, law_ref, law_params)
    return Scenario(
        source=source,
        name=name,
        description=description,
        controller=controller,
        seed=seed,
        n=graph.n,
        vehicle=vehicle,
        graph=graph,
        disturbance=disturbance,
        initial=initial,
        design=design,
        timing=timing,
        criteria=criteria,
        network=network,
        zenoh=zenoh,
        rerun=rerun,
        leader=leader,
        supervision=supervision,
        faults=faults,
        security=security,
        processes=processes,
        law_ref=law_ref,
        law_params=law_params,
    )


def _lists(value: Any) -> Any:
    # TOML (and JSON) have arrays, not tuples; None means "does not apply" and is dropped.
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The resolved scenario as plain data (lists, no ``None``), e.g. for a run's config file.

    Random draws appear as explicit values, so ``scenario_from_dict(scenario_to_dict(s),
    s.source) == s``. Generated graphs keep their generator parameters. A user law is
    written as its absolute reference (``controller = s.law_ref``, so the file re-loads from
    anywhere, e.g. a run directory) with its ``[law]`` table and no ``[design]``.
    """
    g = s.graph
    graph: dict[str, Any] = {"kind": g.kind}
    if g.kind == "edges":
        graph.update(n=g.n, edges=g.edges)
    elif g.kind == "grid":
        graph.update(rows=g.rows, cols=g.cols)
    else:
        graph.update(n=g.n, radius=g.radius, seed=g.seed)
    graph["absolute"] = g.absolute
    d = s.disturbance
    disturbance: dict[str, Any] = {"shape": d.shape, "omega": d.omega, "initial": d.initial}
    if d.shape == "custom":
        disturbance.update(S_d=d.S_d, C_d=d.C_d)
    network = asdict(s.network)
    network["link"] = [
        {"from": link.pop("src"), "to": link.pop("dst"), **link} for link in network.pop("links")
    ]
    network["outage"] = network.pop("outages")
    for key in ("link", "outage"):
        if not network[key]:
            del network[key]
    out: dict[str, Any] = {
        "name": s.name,
        "description": s.description,
        "controller": s.law_ref if s.law_ref is not None else s.controller,
        "seed": s.seed,
        "vehicle": asdict(s.vehicle),
        "graph": graph,
        "disturbance": disturbance,
        "initial": asdict(s.initial),
    }
    if s.law_ref is None:
        out["design"] = asdict(s.design)
    else:
        out["law"] = copy.deepcopy(s.law_params)
    if s.leader is not None:
        out["leader"] = {k: v for k, v in asdict(s.leader).items() if v not in (None, ())}
    out.update(
        timing=asdict(s.timing),
        criteria=asdict(s.criteria),
        network=network,
        zenoh=asdict(s.zenoh),
        rerun=asdict(s.rerun),
        supervision=asdict(s.supervision),
        security=asdict(s.security),
        processes=asdict(s.processes),
    )
    if s.faults:
        out["faults"] = [
            {"process": f.process, "action": f.action, "at": f.at, "for": f.hold} for f in s.faults
        ]
    result: dict[str, Any] = _lists(out)
    return result


def scenario_to_toml(s: Scenario) -> str:
    """The resolved scenario as TOML text that :func:`load_scenario` reads back unchanged."""
    lines: list[str] = []
    _emit_table(scenario_to_dict(s), "", None, lines)
    return "\n".join(lines).strip() + "\n"


def _emit_table(table: Mapping[str, Any], path: str, header: str | None, lines: list[str]) -> None:
    def is_table_array(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    if header is not None:
        lines.extend(["", header])
    for key, value in table.items():
        if not isinstance(value, dict) and not is_table_array(value):
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    for key, value in table.items():
        sub = f"{path}.{_toml_key(key)}" if path else _toml_key(key)
        if isinstance(value, dict):
            _emit_table(value, sub, f"[{sub}]", lines)
        elif is_table_array(value):
            for item in value:
                _emit_table(item, sub, f"[[{sub}]]", lines)


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        # A JSON string literal is a valid TOML basic string.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
