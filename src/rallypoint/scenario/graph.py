"""The ``[graph]`` section: explicit edge lists, edge-list generators, absolute set.

Generators are pure functions returning ``(i, j, 1.0)`` edges with 1-based ``i < j``.
Connectivity is not checked here (the model's resolve step reports it as ``graph.absolute``
or ``graph.edges``).
"""

from __future__ import annotations

from collections.abc import Mapping

from rallypoint.model import topology
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.schema import GRAPH_KINDS, Edge, GraphSpec
from rallypoint.scenario.validate import Table, describe, to_list, to_number, vehicle_id

__all__ = [
    "complete_edges",
    "grid_edges",
    "parse_graph",
    "path_edges",
    "random_geometric_edges",
    "ring_edges",
    "star_edges",
]

_GRAPH_KEYS = ("kind", "n", "edges", "rows", "cols", "radius", "seed", "absolute")


def _one_based(edges: list[tuple[int, int]]) -> tuple[Edge, ...]:
    # Schema convention: i < j.
    return tuple((min(i, j) + 1, max(i, j) + 1, 1.0) for i, j in edges)


def path_edges(n: int) -> tuple[Edge, ...]:
    """Path 1-2-...-n: n-1 edges."""
    return _one_based(topology.path_edges(n))


def ring_edges(n: int) -> tuple[Edge, ...]:
    """Ring 1-2-...-n-1 (n >= 3): n edges."""
    return _one_based(topology.ring_edges(n))


def star_edges(n: int) -> tuple[Edge, ...]:
    """Star with hub 1: n-1 edges."""
    return _one_based(topology.star_edges(n))


def complete_edges(n: int) -> tuple[Edge, ...]:
    """Every pair: n(n-1)/2 edges."""
    return _one_based(topology.complete_edges(n))


def grid_edges(rows: int, cols: int) -> tuple[Edge, ...]:
    """4-neighbour grid, row-major ids (row r, col c is ``r*cols + c + 1``): 2rc-r-c edges."""
    return _one_based(topology.grid_edges(rows, cols))


def random_geometric_edges(n: int, radius: float, seed: int) -> tuple[Edge, ...]:
    """Nodes uniform in the unit square, linked within ``radius`` (may be disconnected)."""
    return _one_based(topology.random_geometric_edges(n, radius, seed))


_GENERATORS = {
    "path": path_edges,
    "ring": ring_edges,
    "star": star_edges,
    "complete": complete_edges,
}


def parse_graph(top: Table, controller: str, seed: int, vehicles: int | None) -> GraphSpec:
    """The ``[graph]`` section, generators expanded; ``vehicles`` is the CLI re-size override."""
    t = top.sub("graph", _GRAPH_KEYS)
    if not t.has("kind") and not t.has("edges"):
        raise t.fail(
            "kind",
            "a graph: 'edges = [[i, j], ...]' or 'kind' = one of "
            + ", ".join(repr(k) for k in GRAPH_KINDS),
            "nothing",
        )
    kind = t.choice("kind", GRAPH_KINDS, "edges")
    for k in ("rows", "cols"):
        if kind != "grid":
            t.forbid(k, "applies to kind = 'grid' only")
    for k in ("radius", "seed"):
        if kind != "random_geometric":
            t.forbid(k, "applies to kind = 'random_geometric' only")
    if kind != "edges":
        t.forbid("edges", f"kind = {kind!r} generates the edges")
    rows = cols = graph_seed = None
    radius = None
    if kind == "edges":
        n, edges = _explicit_edges(t, top.data, vehicles)
    elif kind == "grid":
        if vehicles is not None:
            raise ConfigError(
                t.source,
                "vehicles",
                "no vehicle count for graph.kind = 'grid' (set graph.rows/graph.cols instead)",
                str(vehicles),
            )
        rows, cols = t.integer("rows", ge=1), t.integer("cols", ge=1)
        n = rows * cols
        if n < 2:
            raise t.fail("cols", "rows*cols >= 2 vehicles", f"{rows}x{cols}")
        if t.has("n") and t.raw("n") != n:
            raise t.fail("n", f"rows*cols = {n} (or leave n out)", describe(t.raw("n")))
        t.raw("n")
        edges = grid_edges(rows, cols)
    else:
        least = 3 if kind == "ring" else 2
        if vehicles is not None:
            t.raw("n")
            if vehicles < least:
                raise ConfigError(
                    t.source,
                    "vehicles",
                    f"an integer >= {least} for graph.kind = {kind!r}",
                    str(vehicles),
                )
            n = vehicles
        elif not t.has("n"):
            raise t.fail(
                "n", f"the vehicle count (an integer >= {least}) for kind = {kind!r}", "nothing"
            )
        else:
            n = t.integer("n", ge=2)
            if n < least:
                raise t.fail("n", f"an integer >= {least} for kind = {kind!r}", str(n))
        if kind == "random_geometric":
            radius = t.number("radius", gt=0, le=2)
            graph_seed = t.integer("seed", seed, ge=0)
            edges = random_geometric_edges(n, radius, graph_seed)
        else:
            edges = _GENERATORS[kind](n)
    absolute = _absolute(t, controller, n)
    t.done()
    return GraphSpec(
        kind=kind,
        n=n,
        edges=edges,
        absolute=absolute,
        rows=rows,
        cols=cols,
        radius=radius,
        seed=graph_seed,
    )


def _explicit_edges(
    t: Table, top: Mapping[str, object], vehicles: int | None
) -> tuple[int, tuple[Edge, ...]]:
    key = t.key("edges")
    items = to_list(
        t.require("edges", " for kind = 'edges'"),
        t.source,
        key,
        "an array of [i, j] or [i, j, weight] edges",
    )
    if not items:
        raise t.fail("edges", "at least one edge [i, j]", "an empty array")
    n_given = t.integer("n", ge=2) if t.has("n") else None
    edges: list[Edge] = []
    seen: dict[tuple[int, int], int] = {}
    for idx, item in enumerate(items):
        ekey = f"{key}[{idx}]"
        if not isinstance(item, list) or len(item) not in (2, 3):
            raise ConfigError(
                t.source, ekey, "[i, j] or [i, j, weight] with 1-based vehicle ids", describe(item)
            )
        i = vehicle_id(item[0], t.source, ekey, None)
        j = vehicle_id(item[1], t.source, ekey, None)
        if n_given is not None and max(i, j) > n_given:
            raise _out_of_range(t.source, ekey, (i, j), n_given, f"graph.n = {n_given}")
        weight = 1.0
        if len(item) == 3:
            weight = to_number(item[2], t.source, f"{ekey}[2]", gt=0)
        if i == j:
            raise ConfigError(
                t.source,
                ekey,
                "an edge between two different vehicles (no self-loops)",
                f"[{i}, {j}]",
            )
        pair = (min(i, j), max(i, j))
        if pair in seen:
            raise ConfigError(
                t.source,
                ekey,
                f"each edge once in either orientation (same as {key}[{seen[pair]}])",
                f"[{i}, {j}]",
            )
        seen[pair] = idx
        edges.append((*pair, weight))
    if n_given is not None:
        n = n_given
    else:
        n = max(e[1] for e in edges)
        _check_inferred_count(t, top, n, items)
    if vehicles is not None and vehicles != n:
        raise ConfigError(
            t.source,
            "vehicles",
            f"{n}: graph.kind = 'edges' fixes the vehicle count (edit graph.edges to change it)",
            str(vehicles),
        )
    return n, tuple(edges)


def _out_of_range(source: str, key: str, pair: tuple[int, int], n: int, why: str) -> ConfigError:
    bad = max(pair)
    return ConfigError(
        source,
        key,
        f"vehicle ids in 1..{n} ({why})",
        f"[{pair[0]}, {pair[1]}] (vehicle {bad} is out of range)",
    )


#: The per-vehicle arrays of a scenario, whose lengths are N (checked against an inferred N).
_PER_VEHICLE = (
    ("disturbance", "values"),
    ("disturbance", "initial"),
    ("initial", "x"),
    ("initial", "v"),
    ("initial", "observer"),
)


def _check_inferred_count(
    t: Table, top: Mapping[str, object], n: int, items: list[list[int]]
) -> None:
    """Without ``graph.n`` the vehicle count is the largest id in the edges. When the
    per-vehicle arrays written out agree on another count and the graph is the likelier
    culprit, say so instead of blaming the arrays (issue 15): an id beyond the arrays that
    leaves vehicles without edges (a typo such as [4, 9]), or an edge missing from the
    last vehicle while several arrays agree on one more (one array alone is as likely to
    hold one number too many, and gets its own size error).
    """
    sizes: dict[str, int] = {}
    for section, k in _PER_VEHICLE:
        table = top.get(section)
        value = table.get(k) if isinstance(table, Mapping) else None
        if isinstance(value, list):
            sizes[f"{section}.{k}"] = len(value)
    counts = set(sizes.values())
    if len(counts) != 1 or n in counts or 0 in counts:
        return
    m = counts.pop()
    used = {vid for item in items for vid in item[:2]}
    if m < n and used >= set(range(1, n + 1)):
        return
    if m > n and len(sizes) < 2:
        return
    names = list(sizes)
    arrays = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
    why = (
        f"{arrays} give {m} vehicles; without graph.n the vehicle count is the largest id "
        "in graph.edges"
    )
    if m < n:
        idx, (i, j) = next((k, (e[0], e[1])) for k, e in enumerate(items) if max(e[:2]) > m)
        raise _out_of_range(t.source, f"{t.key('edges')}[{idx}]", (i, j), m, why)
    missing = f"vehicle {m}" if m == n + 1 else f"vehicles {n + 1}..{m}"
    raise ConfigError(
        t.source,
        t.key("edges"),
        f"an edge on {missing} ({why}; set graph.n = {m} for a vehicle without edges)",
        f"edges on vehicles 1..{n} only",
    )


def _absolute(t: Table, controller: str, n: int) -> tuple[int, ...]:
    key = t.key("absolute")
    if controller == "conventional":
        value = t.raw("absolute", [])
        if value != []:
            raise t.fail(
                "absolute",
                "no absolute measurements for controller = 'conventional' (leave out or [])",
                describe(value),
            )
        return ()
    value = t.raw("absolute", [1])
    if value == "all":
        return tuple(range(1, n + 1))
    if isinstance(value, Mapping):
        every = Table(value, t.source, key, ("every",))
        step = every.integer("every", ge=1)
        return tuple(range(1, n + 1, step))
    items = to_list(value, t.source, key, "an array of vehicle ids, 'all', or {every = k}")
    ids: list[int] = []
    for idx, item in enumerate(items):
        vid = vehicle_id(item, t.source, f"{key}[{idx}]", n)
        if vid in ids:
            raise ConfigError(t.source, f"{key}[{idx}]", "each vehicle id once", str(vid))
        ids.append(vid)
    return tuple(sorted(ids))
