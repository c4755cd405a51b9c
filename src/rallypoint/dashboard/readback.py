"""Read a rallypoint recording back (``rerun.chunk.RrdReader``): entities, series, blueprint.

For tests and for comparing a run with its reference outside the viewer::

    from rallypoint.dashboard.readback import Recording
    rec = Recording("runs/<id>/recording.rrd")
    steps, x = rec.scalars("/vehicles/position/true")   # (K,), (K, N)

``RrdReader.store()`` needs the file's footer, which is written when the recording is
closed, so opening a store also proves the file is complete.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rerun.chunk import Chunk, RrdReader

from rallypoint.dashboard.layout import STEP

__all__ = ["Recording"]


def _column(chunk: Chunk, name: str) -> list[Any] | None:
    batch = chunk.to_record_batch()
    if name not in batch.schema.names:
        return None
    values: list[Any] = batch.column(name).to_pylist()
    return values


class Recording:
    """One ``.rrd`` file: its recording store and its blueprint store."""

    def __init__(self, path: str | Path, *, complete: bool = True) -> None:
        """Open ``path``; ``complete=False`` also reads a file without a footer (one that
        another tool streamed to disk, e.g. ``rerun --save``)."""
        self.path = Path(path)
        with warnings.catch_warnings():
            if not complete:
                warnings.simplefilter("ignore")
            self.reader = RrdReader(self.path)
        if complete:
            store = self.reader.store()  # raises if the file is incomplete (no footer)
            self.chunks: list[Chunk] = list(store.stream())
        else:
            self.chunks = list(self.reader.stream())

    @property
    def recording_id(self) -> str:
        """The recording's id (the run id for a live run)."""
        return str(self.reader.recordings()[0].recording_id)

    def entity_paths(self) -> set[str]:
        """Every entity path with data (static or temporal)."""
        return {c.entity_path for c in self.chunks if not c.entity_path.startswith("/__")}

    def _temporal(self, entity: str, component: str) -> list[tuple[int, Any]]:
        rows: list[tuple[int, Any]] = []
        for chunk in self.chunks:
            if chunk.entity_path != entity or chunk.is_static:
                continue
            values = _column(chunk, component)
            steps = _column(chunk, STEP)
            if values is None or steps is None:
                continue
            rows += [(int(k), v) for k, v in zip(steps, values, strict=True) if v is not None]
        rows.sort(key=lambda r: r[0])
        return rows

    def static(self, entity: str, component: str) -> Any:
        """A static component's value (the last logged), e.g. ``Points2D:labels``; or None."""
        found: Any = None
        for chunk in self.chunks:
            if chunk.entity_path == entity and chunk.is_static:
                values = _column(chunk, component)
                if values:
                    found = values[-1]
        return found

    def points(self, entity: str) -> list[tuple[int, NDArray[np.float64]]]:
        """A points entity's position rows: (step, (instances, 2) positions)."""
        rows = self._temporal(entity, "Points2D:positions")
        return [(k, np.asarray(v, dtype=np.float64).reshape(-1, 2)) for k, v in rows]

    def scalars(self, entity: str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """A scalar entity's rows in step order: steps (K,) and values (K, instances)."""
        rows = self._temporal(entity, "Scalars:scalars")
        steps = np.array([k for k, _ in rows], dtype=np.int64)
        if not rows:
            return steps, np.zeros((0, 0))
        return steps, np.array([v for _, v in rows], dtype=np.float64)

    def states(self, entity: str) -> list[tuple[int, str]]:
        """A state-timeline entity's changes: (step, state)."""
        return [(k, v[0]) for k, v in self._temporal(entity, "StateChange:state") if v]

    def texts(self, entity: str) -> list[str]:
        """A text-log entity's lines."""
        return [
            v[0] if isinstance(v, list) else v for _, v in self._temporal(entity, "TextLog:text")
        ]

    def labels(self, entity: str) -> list[tuple[int, list[str]]]:
        """A points entity's label rows: (step, labels)."""
        return self._temporal(entity, "Points2D:labels")

    def blueprint_views(self) -> list[dict[str, str]]:
        """The views of the default blueprint: class, name and origin of each."""
        entries = self.reader.blueprints()
        if not entries:
            return []
        views: list[dict[str, str]] = []
        for chunk in self.reader.store(store=entries[0]).stream():
            if not chunk.entity_path.startswith("/view/") or chunk.entity_path.endswith(
                "ViewContents"
            ):
                continue
            view: dict[str, str] = {}
            for key, col in (
                ("class", "ViewBlueprint:class_identifier"),
                ("name", "ViewBlueprint:display_name"),
                ("origin", "ViewBlueprint:space_origin"),
            ):
                got = _column(chunk, col)
                if got:
                    value = got[-1]
                    view[key] = str(value[0] if isinstance(value, list) else value)
            if view:
                views.append(view)
        return views
