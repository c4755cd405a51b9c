"""The dashboard's entity layout and its default blueprint: one layout for every source.

A live run (``rallypoint up``) and a reference run (``rallypoint simulate``) log the same
entity paths on the same two timelines, so their recordings open side by side. Per-vehicle
series are *multi-instance* entities — one entity per quantity whose rows hold all N
vehicles (instance j is vehicle j + 1) — which keeps a 100-vehicle fleet at a few dozen
``send_columns`` calls per flush instead of thousands (docs/dashboard.md).
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

__all__ = [
    "BAD",
    "CONTROL",
    "DASHBOARD_SERIES",
    "DASH_BACKLOG",
    "DASH_DOWNSAMPLE",
    "DASH_LAG",
    "DEADLINE_MISSES",
    "DESIGN",
    "DIST_EST",
    "DIST_TRUE",
    "DONE_COLOR",
    "EVENTS",
    "FLEET_SERIES",
    "GOOD",
    "GRAPH",
    "JITTER",
    "LABEL_INK",
    "LABEL_LIFT",
    "LATENCY",
    "LINK_AGE_P50",
    "LINK_AGE_P99",
    "LINK_LOSS",
    "LINK_LOSS_RECENT",
    "MAX_LABELLED",
    "MAX_SPEED",
    "NETWORK_SERIES",
    "OBSERVER_ERROR",
    "PHYSICS_MISSES",
    "POS_EST",
    "POS_TRUE",
    "PROCESSES",
    "RALLY",
    "RALLY_COLOR",
    "ROAD",
    "ROAD_BOTTOM_ROW",
    "ROAD_ESTIMATES",
    "ROAD_GRID",
    "ROAD_LABELS",
    "ROAD_LANES",
    "ROAD_LINKS",
    "ROAD_RALLY",
    "ROAD_RULER",
    "ROAD_STOP",
    "ROAD_STOP_BAND",
    "ROAD_STOP_LABEL",
    "ROAD_TOP_ROW",
    "ROAD_VEHICLES",
    "RULER_ROW",
    "SIM_TIME",
    "SPREAD",
    "STEP",
    "STOP",
    "STOP_BAND",
    "STOP_BAND_COLOR",
    "STOP_COLOR",
    "STOP_ROW",
    "UNKNOWN",
    "VEHICLE_SERIES",
    "VEL_EST",
    "VEL_TRUE",
    "WARN",
    "LayoutFacts",
    "blueprint",
    "design_markdown",
    "entity_paths",
    "log_static",
    "process_entities",
    "process_path",
    "stop_text",
    "vehicle_colors",
]

# --- timelines -------------------------------------------------------------------------

STEP = "step"
"""Sequence timeline: the sample index k."""
SIM_TIME = "sim_time"
"""Duration timeline: the sample time k·T_s (simulated seconds, not wall-clock)."""

# --- entity paths ----------------------------------------------------------------------

ROAD = "/road"
ROAD_VEHICLES = "/road/vehicles"  # Points2D at (x_i, lane_i), labelled, coloured by liveness
ROAD_ESTIMATES = "/road/estimates"  # Points2D at (x̂_i, lane_i): where each vehicle thinks it is
ROAD_LINKS = "/road/links"  # LineStrips2D, one per graph edge, coloured by link health
ROAD_RALLY = "/road/rally_point"  # LineStrips2D: the leader's x_0 (leader-follower)
ROAD_STOP = "/road/stop_point"  # LineStrips2D, static, dashed: the predicted stop point
ROAD_LANES = "/road/lanes"  # LineStrips2D, static: one faint line per lane
ROAD_LABELS = "/road/labels"  # Points2D ×N, invisible anchors above the vehicles: their numbers
ROAD_GRID = "/road/grid"  # LineStrips2D, static: a faint vertical line at every ruler value
ROAD_RULER = "/road/ruler"  # Points2D, static: the ruler's values under the last lane
ROAD_STOP_LABEL = "/road/stop_label"  # Points2D, static: the stop point's value under its line
ROAD_STOP_BAND = "/road/stop_interval"  # LineStrips2D, static: p05 and p95 of the stop point

POS_TRUE = "/vehicles/position/true"
POS_EST = "/vehicles/position/estimate"
VEL_TRUE = "/vehicles/velocity/true"
VEL_EST = "/vehicles/velocity/estimate"
DIST_TRUE = "/vehicles/disturbance/true"  # C_d z_i
DIST_EST = "/vehicles/disturbance/estimate"  # C_d ẑ_i
CONTROL = "/vehicles/control"  # u_i

RALLY = "/reference/rally_point"  # x_0[k] (leader-follower)
STOP = "/reference/stop_point"  # predicted stop point, drawn dashed
STOP_BAND = "/reference/stop_interval"  # Scalars ×2: p05, p95 of the stop under random faults

SPREAD = "/fleet/spread"  # max x - min x
MAX_SPEED = "/fleet/max_speed"  # max |v|
OBSERVER_ERROR = "/fleet/observer_error"  # ||(x̂ - x, v̂ - v, d̂ - d)||_2 over the fleet

LINK_LOSS = "/network/links/loss"  # loss fraction per directed link j->i since the start
LINK_LOSS_RECENT = "/network/links/loss_recent"  # ... since the receiver's previous health
LINK_AGE_P50 = "/network/links/age_p50_ms"  # age of information at use, median
LINK_AGE_P99 = "/network/links/age_p99_ms"  # ... 99th percentile
LATENCY = "/network/vehicles/latency_ms"  # estimate age when it reaches the dashboard
JITTER = "/network/vehicles/jitter_ms"  # loop wake-up lateness p99
DEADLINE_MISSES = "/network/vehicles/deadline_misses"  # cumulative late steps
PHYSICS_MISSES = "/network/physics/deadline_misses"

PROCESSES = "/processes"  # /processes/<role>/<i>: StateChange alive | done | lost
GRAPH = "/graph"  # GraphNodes + GraphEdges: the communication graph
DESIGN = "/design"  # TextDocument: the design facts

DASH_BACKLOG = "/dashboard/backlog"  # samples waiting to be logged
DASH_LAG = "/dashboard/lag_ms"  # how long the oldest waiting sample has waited
DASH_DOWNSAMPLE = "/dashboard/downsample"  # 1 = every step logged, m = every m-th step
EVENTS = "/dashboard/events"  # TextLog: start, stop, process lost, falling behind

VEHICLE_SERIES = (POS_TRUE, POS_EST, VEL_TRUE, VEL_EST, DIST_TRUE, DIST_EST, CONTROL)
FLEET_SERIES = (SPREAD, MAX_SPEED, OBSERVER_ERROR)
NETWORK_SERIES = (
    LINK_LOSS,
    LINK_LOSS_RECENT,
    LINK_AGE_P50,
    LINK_AGE_P99,
    LATENCY,
    JITTER,
    DEADLINE_MISSES,
)
DASHBOARD_SERIES = (DASH_BACKLOG, DASH_LAG, DASH_DOWNSAMPLE)

# process states shown in the state timeline, and their colours
ALIVE, DONE, LOST = "alive", "done", "lost"

# --- colours ---------------------------------------------------------------------------

_TAB10 = (
    0x1F77B4,
    0xFF7F0E,
    0x2CA02C,
    0xD62728,
    0x9467BD,
    0x8C564B,
    0xE377C2,
    0x7F7F7F,
    0xBCBD22,
    0x17BECF,
)
GOOD = (76, 175, 80, 255)
WARN = (255, 179, 0, 255)
BAD = (229, 57, 53, 255)
UNKNOWN = (150, 150, 150, 160)
DONE_COLOR = (120, 144, 156, 255)
STOP_COLOR = (255, 255, 255, 200)
STOP_BAND_COLOR = (100, 181, 246, 230)
RALLY_COLOR = (255, 213, 79, 255)
LABEL_INK = (235, 235, 235, 255)


def vehicle_colors(n: int) -> NDArray[np.uint8]:
    """One RGBA colour per vehicle, (n, 4) uint8: tab10 up to 10, evenly spaced hues above."""
    if n <= len(_TAB10):
        rgb = [((c >> 16) & 255, (c >> 8) & 255, c & 255) for c in _TAB10[:n]]
    else:
        rgb = []
        for j in range(n):
            light = (0.55, 0.68, 0.45)[j % 3]
            r, g, b = colorsys.hls_to_rgb(j / n, light, 0.75)
            rgb.append((round(r * 255), round(g * 255), round(b * 255)))
    out = np.full((n, 4), 255, dtype=np.uint8)
    out[:, :3] = np.asarray(rgb, dtype=np.uint8).reshape(n, 3)
    return out


# rows of the road view, in lane spacings: a label's anchor above its vehicle, the view's
# top edge above the first lane; below the last lane, the ruler's values, the stop point's
# value, the view's bottom edge
# (Rerun draws a label box just below its anchor: 0.9 keeps the box clear of the point.)
LABEL_LIFT = 0.9
ROAD_TOP_ROW = 1.35
RULER_ROW = 0.6
STOP_ROW = 1.2
ROAD_BOTTOM_ROW = 1.9
MAX_LABELLED = 30
"""Vehicles are numbered on the road up to this fleet size (beyond, labels are clutter)."""

# --- what the layout needs to know about a fleet ----------------------------------------


@dataclass(frozen=True)
class LayoutFacts:
    """Everything the layout needs, none of it the truth (no initial states, no amplitudes).

    ``edges`` are undirected 1-based pairs; ``x_range`` frames the road view (the launcher
    derives it from the scenario); ``design`` is a flat map of design facts shown as text;
    ``stop_interval`` (p05, p95) is the stop point's predicted 90 % interval under the
    scenario's random faults (None without them), drawn beside the stop point.
    """

    n: int
    sample_period: float
    edges: tuple[tuple[int, int], ...]
    controller: str = "leaderless"
    has_leader: bool = False
    absolute: tuple[int, ...] = ()
    C_d: tuple[float, ...] = (1.0,)
    time_scale: float = 1.0
    steps: int = 0
    predicted_stop: float | None = None
    x_range: tuple[float, float] | None = None
    title: str = "rallypoint"
    design: dict[str, Any] = field(default_factory=dict)
    stop_interval: tuple[float, float] | None = None

    @property
    def links(self) -> tuple[tuple[int, int], ...]:
        """Directed links ``(src, dst)`` in the order of the network series' instances."""
        both = {(i, j) for i, j in self.edges} | {(j, i) for i, j in self.edges}
        return tuple(sorted(both, key=lambda e: (e[1], e[0])))

    def x_extent(self) -> tuple[float, float]:
        """The road's drawn x range: ``x_range`` and 5 % either side."""
        lo, hi = self.x_range if self.x_range is not None else (-1.0, 1.0)
        pad = 0.05 * (hi - lo)
        return lo - pad, hi + pad

    def road_top(self) -> float:
        """The road view's upper edge: room above the first lane for its labels."""
        return float(self.lanes()[0]) - ROAD_TOP_ROW * self.lane_spacing if self.n else 0.0

    def road_bottom(self) -> float:
        """The road view's lower edge: below the last lane, the ruler and stop-point rows."""
        return float(self.lanes()[-1]) + ROAD_BOTTOM_ROW * self.lane_spacing if self.n else 1.0

    @property
    def lane_spacing(self) -> float:
        """Lane spacing on the road view, so the road is about 4:1 wide whatever N is."""
        lo, hi = self.x_range if self.x_range is not None else (0.0, 10.0 * self.n)
        return max((hi - lo) / (4.0 * max(self.n, 1)), 1e-6)

    def lanes(self) -> NDArray[np.float64]:
        """The y coordinate of every vehicle's lane on the road view (vehicle 1 on top)."""
        return np.arange(1, self.n + 1, dtype=np.float64) * self.lane_spacing


def entity_paths(facts: LayoutFacts, *, live: bool = True) -> list[str]:
    """Every entity path a recording of this fleet holds (``live`` = a run over Zenoh)."""
    paths = [
        ROAD_VEHICLES,
        ROAD_ESTIMATES,
        ROAD_LINKS,
        ROAD_LANES,
        ROAD_GRID,
        ROAD_RULER,
        *([ROAD_LABELS] if facts.n <= MAX_LABELLED else []),
        *VEHICLE_SERIES,
        *FLEET_SERIES,
        GRAPH,
        DESIGN,
        EVENTS,
    ]
    if facts.has_leader:
        paths += [RALLY, ROAD_RALLY]
    if facts.predicted_stop is not None:
        paths += [STOP, ROAD_STOP, ROAD_STOP_LABEL]
        if facts.stop_interval is not None:
            paths += [STOP_BAND, ROAD_STOP_BAND]
    if live:
        paths += [*NETWORK_SERIES, PHYSICS_MISSES, *DASHBOARD_SERIES]
        paths += [
            process_path("physics"),
            *(process_path("vehicle", i) for i in range(1, facts.n + 1)),
        ]
        if facts.has_leader:
            paths.append(process_path("leader"))
    return paths


def process_path(role: str, index: int = 0) -> str:
    """The state-timeline entity of one process."""
    return f"{PROCESSES}/{role}/{index}"


# --- static styling ----------------------------------------------------------------------


def _series(
    rec: rr.RecordingStream,
    path: str,
    names: Sequence[str],
    colors: NDArray[np.uint8],
    width: float,
) -> None:
    rec.log(path, rr.SeriesLines(names=list(names), colors=colors, widths=width), static=True)


def stop_text(facts: LayoutFacts) -> str:
    """The predicted stop point as the design table says it: its value; the rally point for
    the leader-follower law (the rally point line shows it); else "no prediction" (the
    conventional law never stops; a user law without ``predict`` makes none up)."""
    if facts.predicted_stop is not None:
        return f"{facts.predicted_stop:.6g}"
    if facts.has_leader and facts.controller == "leader_follower":
        return "the rally point x₀"
    return "no prediction"


def design_markdown(facts: LayoutFacts) -> str:
    """The design facts as a markdown document."""
    lines = [f"# {facts.title}", "", "| quantity | value |", "|---|---|"]
    base: dict[str, Any] = {
        "controller": facts.controller,
        "vehicles": facts.n,
        "edges": len(facts.edges),
        "absolute (b_i = 1)": ", ".join(map(str, facts.absolute)) or "none",
        "sample period": f"{facts.sample_period * 1e3:g} ms",
        "predicted stop point": stop_text(facts),
    }
    if facts.stop_interval is not None and "stop point, 90 % interval" not in facts.design:
        lo, hi = facts.stop_interval
        base["stop point, 90 % interval"] = f"[{lo:.6g}, {hi:.6g}]"
    for key, value in {**base, **facts.design}.items():
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        lines.append(f"| {key} | {shown} |")
    return "\n".join(lines)


def log_static(rec: rr.RecordingStream, facts: LayoutFacts, *, live: bool = True) -> None:
    """Series names and colours, the graph, the design (the road's statics: ``road``)."""
    n = facts.n
    colors = vehicle_colors(n)
    faint = colors.copy()
    faint[:, 3] = 150
    ids = [str(i) for i in range(1, n + 1)]
    _series(rec, POS_TRUE, [f"x{i}" for i in ids], colors, 2.0)
    _series(rec, POS_EST, [f"x̂{i}" for i in ids], faint, 1.0)
    _series(rec, VEL_TRUE, [f"v{i}" for i in ids], colors, 2.0)
    _series(rec, VEL_EST, [f"v̂{i}" for i in ids], faint, 1.0)
    _series(rec, DIST_TRUE, [f"d{i}" for i in ids], colors, 2.0)
    _series(rec, DIST_EST, [f"d̂{i}" for i in ids], faint, 1.0)
    _series(rec, CONTROL, [f"u{i}" for i in ids], colors, 1.5)
    one = np.array([[200, 200, 200, 255]], dtype=np.uint8)
    _series(rec, SPREAD, ["spread (max x − min x)"], one, 2.0)
    _series(rec, MAX_SPEED, ["max |v|"], np.array([[129, 199, 132, 255]], np.uint8), 2.0)
    _series(
        rec, OBSERVER_ERROR, ["‖observer error‖"], np.array([[240, 98, 146, 255]], np.uint8), 2.0
    )
    if facts.has_leader:
        rally = np.array([RALLY_COLOR], dtype=np.uint8)
        _series(rec, RALLY, ["rally point x₀"], rally, 2.5)
    if facts.predicted_stop is not None:
        rec.log(
            STOP,
            rr.SeriesPoints(
                names=["predicted stop point"],
                colors=[STOP_COLOR],
                markers="circle",
                marker_sizes=1.0,
            ),
            static=True,
        )
        if facts.stop_interval is not None:
            band = np.array([STOP_BAND_COLOR] * 2, dtype=np.uint8)
            _series(rec, STOP_BAND, ["stop point, 5 %", "stop point, 95 %"], band, 1.0)
    if live:
        links = [f"{s}→{d}" for s, d in facts.links]
        lc = vehicle_colors(max(len(links), 1))[: len(links)]
        _series(rec, LINK_LOSS, links, lc, 2.0)
        recent = lc.copy()
        recent[:, 3] = 110
        _series(rec, LINK_LOSS_RECENT, [f"{name} (recent)" for name in links], recent, 1.0)
        _series(rec, LINK_AGE_P50, links, lc, 1.5)
        _series(rec, LINK_AGE_P99, links, lc, 1.5)
        _series(rec, LATENCY, [f"latency {i}" for i in ids], colors, 1.5)
        _series(rec, JITTER, [f"jitter {i}" for i in ids], colors, 1.5)
        _series(rec, DEADLINE_MISSES, [f"misses {i}" for i in ids], colors, 1.5)
        _series(rec, PHYSICS_MISSES, ["physics"], one, 1.5)
        _series(rec, DASH_BACKLOG, ["backlog (samples)"], one, 1.5)
        _series(rec, DASH_LAG, ["lag (ms)"], np.array([[255, 183, 77, 255]], np.uint8), 1.5)
        _series(rec, DASH_DOWNSAMPLE, ["downsample factor"], np.array([BAD], np.uint8), 1.5)
        config = rr.StateConfiguration(
            values=[ALIVE, DONE, LOST],
            labels=["alive", "done", "LOST"],
            colors=[GOOD, DONE_COLOR, BAD],
        )
        for role, index in process_entities(facts):
            rec.log(process_path(role, index), config, static=True)
    rec.log(
        GRAPH,
        rr.GraphNodes(ids, labels=ids, colors=colors, show_labels=True),
        rr.GraphEdges([(str(i), str(j)) for i, j in facts.edges], graph_type="undirected"),
        static=True,
    )
    rec.log(
        DESIGN, rr.TextDocument(design_markdown(facts), media_type="text/markdown"), static=True
    )


def process_entities(facts: LayoutFacts) -> list[tuple[str, int]]:
    """The processes of a live run, as (role, index)."""
    out = [("physics", 0)] + [("vehicle", i) for i in range(1, facts.n + 1)]
    if facts.has_leader:
        out.append(("leader", 0))
    return out


# --- the blueprint ---------------------------------------------------------------------


def blueprint(facts: LayoutFacts, *, live: bool = True) -> rrb.Blueprint:
    """The default layout: road view on top, the story's series below, network in tabs."""
    # Legends cover data: one per-vehicle legend (the position plot: colour = vehicle, the
    # same in every plot), small fleets only; the others off (hover shows the series).
    legend = rrb.PlotLegend(rrb.Corner2D.RightBottom, visible=facts.n <= 10)
    hidden = rrb.PlotLegend(visible=False)
    bounds = None
    if facts.x_range is not None:
        bounds = rrb.VisualBounds2D(
            x_range=list(facts.x_extent()), y_range=[facts.road_top(), facts.road_bottom()]
        )
    road = rrb.Spatial2DView(
        origin=ROAD,
        name="Road: vehicles (•) and estimates (·) along x, links by health, stop point (┆)"
        + (" and its 90 % interval (│ │)" if facts.stop_interval is not None else ""),
        visual_bounds=bounds,
        background=(18, 20, 24, 255),
    )
    pos_contents = [f"{POS_TRUE}", f"{POS_EST}", STOP] + ([RALLY] if facts.has_leader else [])
    band = facts.stop_interval is not None and facts.predicted_stop is not None
    position = rrb.TimeSeriesView(
        origin="/",
        contents=pos_contents + ([STOP_BAND] if band else []),
        name="Position x (true ━, estimate ─, stop point ┈"
        + (", its 90 % interval ─)" if band else ")"),
        plot_legend=legend,
    )
    velocity = rrb.TimeSeriesView(
        origin="/vehicles/velocity", name="Velocity v (true ━, estimate ─)", plot_legend=hidden
    )
    disturbance = rrb.TimeSeriesView(
        origin="/vehicles/disturbance",
        name="Disturbance C_d z (true ━, estimate ─)",
        plot_legend=hidden,
    )
    control = rrb.TimeSeriesView(origin=CONTROL, name="Control u", plot_legend=hidden)
    always = rrb.PlotLegend(rrb.Corner2D.RightTop, visible=True)
    fleet = rrb.TimeSeriesView(
        origin="/fleet", name="Fleet: spread, max |v|, observer error", plot_legend=always
    )
    story = rrb.Horizontal(position, velocity, disturbance, column_shares=[2, 1, 1])
    tabs: list[rrb.Container | rrb.View] = []
    if live:
        tabs += [
            rrb.TimeSeriesView(
                origin="/network/links",
                contents=[LINK_LOSS, LINK_LOSS_RECENT],
                name="Link loss (since start ━, recent ─)",
                plot_legend=legend,
            ),
            rrb.TimeSeriesView(
                origin="/network/links",
                contents=[LINK_AGE_P50, LINK_AGE_P99],
                name="Link age of information (ms)",
                plot_legend=legend,
            ),
            rrb.TimeSeriesView(
                origin="/network/vehicles",
                contents=[LATENCY, JITTER],
                name="Latency & loop jitter (ms)",
                plot_legend=legend,
            ),
            rrb.TimeSeriesView(
                origin="/network",
                contents=[DEADLINE_MISSES, PHYSICS_MISSES],
                name="Deadline misses",
                plot_legend=legend,
            ),
            rrb.StateTimelineView(origin=PROCESSES, name="Processes"),
            rrb.TimeSeriesView(origin="/dashboard", name="Dashboard backlog", plot_legend=always),
        ]
    tabs += [
        rrb.GraphView(origin=GRAPH, name="Graph"),
        rrb.TextDocumentView(origin=DESIGN, name="Design"),
        rrb.TextLogView(origin=EVENTS, name="Events"),
    ]
    network = rrb.Tabs(*tabs, name="Network", active_tab=0)
    top = rrb.Horizontal(road, rrb.Vertical(fleet, control), column_shares=[3, 1])
    layout = rrb.Vertical(top, story, network, row_shares=[3, 3, 2])
    return rrb.Blueprint(
        layout,
        rrb.TimePanel(timeline=SIM_TIME, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
