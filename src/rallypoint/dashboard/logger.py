"""The batching Rerun logger: rows in, one ``send_columns`` per entity per flush out.

``rr.log`` costs tens of microseconds per call; ``send_columns`` moves millions of scalars
per second. So every source (the live dashboard, the reference writer) hands whole rows —
step indices and (rows, N) arrays — to :class:`DashboardLogger`, which buffers them and, on
:meth:`DashboardLogger.flush`, sends each entity's buffered rows as one chunk on both
timelines (``step`` and ``sim_time``). The logger knows nothing of Zenoh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from rallypoint.dashboard import layout, road
from rallypoint.dashboard.layout import LayoutFacts

__all__ = ["JOIN_WINDOW", "DashboardLogger", "LoggerStats"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Truth rows kept for matching late estimates (observer error), in steps.
JOIN_WINDOW = 2000


@dataclass
class LoggerStats:
    """What the logger has sent to Rerun."""

    rows: int = 0
    values: int = 0
    calls: int = 0
    flushes: int = 0
    flush_s: float = 0.0
    flush_max_s: float = 0.0

    def as_dict(self) -> dict[str, float | int]:
        """JSON-able counters."""
        return {
            "rows": self.rows,
            "values": self.values,
            "send_columns_calls": self.calls,
            "flushes": self.flushes,
            "flush_s": self.flush_s,
            "flush_max_s": self.flush_max_s,
        }


@dataclass
class _Rows:
    """Buffered rows of one entity: step indices and one (rows, width) value block each."""

    ks: list[IntArray] = field(default_factory=list)
    blocks: list[NDArray[np.float64]] = field(default_factory=list)
    extra: list[NDArray[np.uint8]] = field(default_factory=list)  # per-row colours (links)

    def add(
        self, ks: IntArray, block: NDArray[np.float64], extra: NDArray[np.uint8] | None
    ) -> None:
        self.ks.append(ks)
        self.blocks.append(block)
        if extra is not None:
            self.extra.append(extra)

    def take(
        self,
    ) -> tuple[IntArray, NDArray[np.float64], NDArray[np.uint8] | None] | None:
        if not self.ks:
            return None
        ks = np.concatenate(self.ks)
        block = np.concatenate(self.blocks)
        extra = np.concatenate(self.extra) if self.extra else None
        self.ks.clear()
        self.blocks.clear()
        self.extra.clear()
        return ks, block, extra


def _rows(a: object, width: int) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    return arr.reshape(-1, width)


class DashboardLogger:
    """Buffer fleet rows and send them to a :class:`rerun.RecordingStream` in batches.

    Instance j of every per-vehicle entity is vehicle j + 1. Missing values are NaN.
    """

    def __init__(self, rec: rr.RecordingStream, facts: LayoutFacts, *, live: bool = True) -> None:
        self.rec = rec
        self.facts = facts
        self.live = live
        self.n = facts.n
        self.ts = facts.sample_period
        self.stats = LoggerStats()
        self._buf: dict[str, _Rows] = {}
        self._lanes = facts.lanes()
        self._labelled = facts.n <= layout.MAX_LABELLED
        self._label_y = self._lanes - layout.LABEL_LIFT * facts.lane_spacing
        self._edges = np.asarray(facts.edges, dtype=np.int64).reshape(-1, 2) - 1
        self._n_edges = int(self._edges.shape[0])
        self.link_colors = np.tile(np.array(layout.UNKNOWN, dtype=np.uint8), (self._n_edges, 1))
        self.vehicle_colors = layout.vehicle_colors(self.n)
        self.vehicle_labels = [str(i) for i in range(1, self.n + 1)]
        self._truth: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._est: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._singles: list[tuple[str, int, rr.ComponentColumnList]] = []
        self.newest_k = -1
        self._joined: list[int] = []  # steps that now have both truth and estimates
        # the stop point is marked every so many steps: dots that read as a dashed line
        span = facts.steps if facts.steps > 0 else round(60.0 / self.ts)
        self._stop_every = max(1, span // 120)
        self._band = (
            np.asarray(facts.stop_interval, dtype=np.float64).reshape(1, 2)
            if facts.stop_interval is not None
            else None
        )

    # --- set-up ---------------------------------------------------------------------------

    def start(self) -> None:
        """Log the static part of the layout (names, colours, lanes, graph, design)."""
        layout.log_static(self.rec, self.facts, live=self.live)
        road.log_road_static(self.rec, self.facts)
        # The numbers go on anchors above the points (labels are drawn centred on their
        # point and would cover it); the points keep theirs for hovering.
        self.rec.log(
            layout.ROAD_VEHICLES,
            rr.Points2D.from_fields(
                radii=rr.Radius.ui_points(7.0), show_labels=False, draw_order=10.0
            ),
            static=True,
        )
        if self._labelled:
            self.rec.log(
                layout.ROAD_LABELS,
                rr.Points2D.from_fields(
                    radii=rr.Radius.ui_points(0.0), show_labels=True, draw_order=12.0
                ),
                static=True,
            )
        self.rec.log(
            layout.ROAD_ESTIMATES,
            rr.Points2D.from_fields(radii=rr.Radius.ui_points(3.0), draw_order=11.0),
            static=True,
        )
        self.rec.log(
            layout.ROAD_LINKS,
            rr.LineStrips2D.from_fields(radii=rr.Radius.ui_points(1.5), draw_order=5.0),
            static=True,
        )
        if self.facts.has_leader:
            self.rec.log(
                layout.ROAD_RALLY,
                rr.LineStrips2D.from_fields(
                    radii=rr.Radius.ui_points(2.0), colors=[layout.RALLY_COLOR], draw_order=2.0
                ),
                static=True,
            )
        self._style_vehicles(0)

    # --- rows in ------------------------------------------------------------------------

    def _add(
        self,
        path: str,
        ks: IntArray,
        block: NDArray[np.float64],
        extra: NDArray[np.uint8] | None = None,
    ) -> None:
        self._buf.setdefault(path, _Rows()).add(ks, block, extra)

    def truth(self, ks: object, x: object, v: object, d: object) -> None:
        """True positions, speeds and disturbances of steps ``ks``: (rows, N) each."""
        k = np.asarray(ks, dtype=np.int64).reshape(-1)
        n = self.n
        X, V, D = _rows(x, n), _rows(v, n), _rows(d, n)
        self._add(layout.POS_TRUE, k, X)
        self._add(layout.VEL_TRUE, k, V)
        self._add(layout.DIST_TRUE, k, D)
        self._add(layout.SPREAD, k, (X.max(axis=1) - X.min(axis=1)).reshape(-1, 1))
        self._add(layout.MAX_SPEED, k, np.abs(V).max(axis=1).reshape(-1, 1))
        lanes = np.broadcast_to(self._lanes, X.shape)
        self._add(layout.ROAD_VEHICLES, k, np.stack([X, lanes], axis=-1).reshape(len(k), -1))
        if self._labelled:
            above = np.broadcast_to(self._label_y, X.shape)
            self._add(layout.ROAD_LABELS, k, np.stack([X, above], axis=-1).reshape(len(k), -1))
        if self._n_edges:
            a, b = self._edges[:, 0], self._edges[:, 1]
            strips = np.stack(
                [
                    np.stack([X[:, a], lanes[:, a]], axis=-1),
                    np.stack([X[:, b], lanes[:, b]], axis=-1),
                ],
                axis=2,
            )  # (rows, E, 2 ends, 2 coords)
            colors = np.tile(self.link_colors, (len(k), 1))
            self._add(layout.ROAD_LINKS, k, strips.reshape(len(k), -1), colors)
        if self.facts.predicted_stop is not None:
            marks = k[k % self._stop_every == 0]
            if marks.size:
                self._add(layout.STOP, marks, np.full((marks.size, 1), self.facts.predicted_stop))
                if self._band is not None:  # p05, p95: one two-instance row per mark
                    self._add(layout.STOP_BAND, marks, np.tile(self._band, (marks.size, 1)))
        est = self._est
        for j, kk in enumerate(k.tolist()):
            self._truth[kk] = (X[j], V[j], D[j])
            if kk in est:
                self._joined.append(kk)
        self.newest_k = max(self.newest_k, int(k.max(initial=-1)))
        self._join()

    def estimates(self, ks: object, xh: object, vh: object, dh: object) -> None:
        """Estimated positions, speeds and disturbances (C_d ẑ) of steps ``ks``."""
        k = np.asarray(ks, dtype=np.int64).reshape(-1)
        n = self.n
        X, V, D = _rows(xh, n), _rows(vh, n), _rows(dh, n)
        self._add(layout.POS_EST, k, X)
        self._add(layout.VEL_EST, k, V)
        self._add(layout.DIST_EST, k, D)
        lanes = np.broadcast_to(self._lanes, X.shape)
        self._add(layout.ROAD_ESTIMATES, k, np.stack([X, lanes], axis=-1).reshape(len(k), -1))
        truth = self._truth
        for j, kk in enumerate(k.tolist()):
            self._est[kk] = (X[j], V[j], D[j])
            if kk in truth:
                self._joined.append(kk)
        self._join()

    def controls(self, ks: object, u: object) -> None:
        """Control inputs of steps ``ks``: (rows, N)."""
        k = np.asarray(ks, dtype=np.int64).reshape(-1)
        self._add(layout.CONTROL, k, _rows(u, self.n))

    def reference(self, ks: object, x0: object) -> None:
        """The leader's rally point at steps ``ks``."""
        k = np.asarray(ks, dtype=np.int64).reshape(-1)
        x = np.asarray(x0, dtype=np.float64).reshape(-1)
        self._add(layout.RALLY, k, x.reshape(-1, 1))
        y1 = float(self._lanes[-1] + self._lanes[0]) if self.n else 1.0
        strips = np.stack(
            [np.stack([x, np.zeros_like(x)], -1), np.stack([x, np.full_like(x, y1)], -1)], 1
        )
        self._add(layout.ROAD_RALLY, k, strips.reshape(len(k), -1))

    def series(self, path: str, k: int, values: object) -> None:
        """One row of any scalar entity (network, dashboard health), at step ``k``."""
        vals = np.asarray(values, dtype=np.float64).reshape(1, -1)
        self._add(path, np.array([k], dtype=np.int64), vals)

    def _join(self) -> None:
        """Observer error ‖(x̂ − x, v̂ − v, d̂ − d)‖ for every step both sides have."""
        both, self._joined = sorted(set(self._joined)), []
        if both:
            err = np.empty((len(both), 1))
            for j, k in enumerate(both):
                xt, vt, dt = self._truth[k]
                xe, ve, de = self._est.pop(k)
                diff = np.concatenate([xe - xt, ve - vt, de - dt])
                sq = diff * diff
                # a law that shares no x, v, ẑ (docs/laws.md) estimates nothing: NaN, not 0
                err[j, 0] = float(np.sqrt(np.nansum(sq))) if np.isfinite(sq).any() else np.nan
            self._add(layout.OBSERVER_ERROR, np.asarray(both, dtype=np.int64), err)
        horizon = self.newest_k - JOIN_WINDOW
        if len(self._truth) > JOIN_WINDOW:
            for k in [k for k in self._truth if k < horizon]:
                del self._truth[k]
        if len(self._est) > JOIN_WINDOW:
            for k in [k for k in self._est if k < horizon]:
                del self._est[k]

    # --- state changes ------------------------------------------------------------------

    def _single(self, path: str, k: int, columns: rr.ComponentColumnList) -> None:
        self._singles.append((path, k, columns))

    def _style_vehicles(self, k: int) -> None:
        cols = rr.Points2D.columns(colors=self.vehicle_colors, labels=self.vehicle_labels)
        self._single(layout.ROAD_VEHICLES, k, cols.partition([self.n]))
        if self._labelled:
            # Light text reads on the label's grey box; a vehicle's colour there did not.
            lost = np.array(["LOST" in text for text in self.vehicle_labels])
            ink = np.where(lost[:, None], np.array(layout.BAD), np.array(layout.LABEL_INK))
            cols = rr.Points2D.columns(colors=ink.astype(np.uint8), labels=self.vehicle_labels)
            self._single(layout.ROAD_LABELS, k, cols.partition([self.n]))
        faint = self.vehicle_colors.copy()
        faint[:, 3] = 170
        self._single(
            layout.ROAD_ESTIMATES, k, rr.Points2D.columns(colors=faint).partition([self.n])
        )

    def vehicle_state(self, k: int, vehicle: int, state: str) -> None:
        """Mark vehicle ``vehicle`` (1-based) alive / done / lost on the road view."""
        j = vehicle - 1
        if not 0 <= j < self.n:
            return
        base = layout.vehicle_colors(self.n)[j]
        if state == layout.LOST:
            self.vehicle_colors[j] = np.array(layout.BAD, dtype=np.uint8)
            self.vehicle_labels[j] = f"{vehicle} LOST"
        else:
            self.vehicle_colors[j] = base
            self.vehicle_labels[j] = str(vehicle)
        self._style_vehicles(k)

    def process_state(self, k: int, role: str, index: int, state: str) -> None:
        """A process's liveliness at step ``k`` on the state timeline."""
        self._single(layout.process_path(role, index), k, rr.StateChange.columns(state=[state]))

    def event(self, k: int, text: str, level: str = "INFO") -> None:
        """A line in the events log at step ``k``."""
        self._single(layout.EVENTS, k, rr.TextLog.columns(text=[text], level=[level]))

    # --- rows out -----------------------------------------------------------------------

    def _indexes(self, ks: IntArray) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn(layout.STEP, sequence=ks),
            rr.TimeColumn(layout.SIM_TIME, duration=ks.astype(np.float64) * self.ts),
        ]

    def _send(self, path: str, ks: IntArray, columns: rr.ComponentColumnList) -> None:
        self.rec.send_columns(path, indexes=self._indexes(ks), columns=columns)
        self.stats.calls += 1
        self.stats.rows += len(ks)

    def flush(self) -> None:
        """Send every buffered row: one ``send_columns`` per entity."""
        t0 = time.perf_counter()
        for path, buf in self._buf.items():
            got = buf.take()
            if got is None:
                continue
            ks, block, extra = got
            rows, width = block.shape
            self.stats.values += block.size
            if path in (layout.ROAD_VEHICLES, layout.ROAD_ESTIMATES, layout.ROAD_LABELS):
                cols = rr.Points2D.columns(positions=block.reshape(-1, 2))
                self._send(path, ks, cols.partition([width // 2] * rows))
            elif path in (layout.ROAD_LINKS, layout.ROAD_RALLY):
                per = width // 4
                strips = block.reshape(-1, 2, 2).astype(np.float32)
                if extra is not None:
                    cols = rr.LineStrips2D.columns(strips=strips, colors=extra)
                else:
                    cols = rr.LineStrips2D.columns(strips=strips)
                self._send(path, ks, cols.partition([per] * rows))
            elif path == layout.STOP:
                self._send(path, ks, rr.Scalars.columns(scalars=block.reshape(-1)))
            else:
                cols = rr.Scalars.columns(scalars=block.reshape(-1))
                self._send(path, ks, cols.partition([width] * rows) if width > 1 else cols)
        singles, self._singles = self._singles, []
        for path, k, columns in singles:
            self._send(path, np.array([k], dtype=np.int64), columns)
        dt = time.perf_counter() - t0
        self.stats.flushes += 1
        self.stats.flush_s += dt
        self.stats.flush_max_s = max(self.stats.flush_max_s, dt)
