"""The dashboard process: everything the fleet publishes, into one Rerun recording.

It joins the fleet as a :class:`~rallypoint.runtime.participant.Participant` with role
``dashboard``; the vehicles, the physics and the leader wait for its alive token before
they declare ready, and its data subscription on ``<prefix>/**`` exists *before* that token
(so no sample of the run is published before the dashboard can hear it).

What it does with what it hears (the inbox, decoding, rows, downsampling when behind) is
:class:`~rallypoint.dashboard.ingest.DashboardIngest`; this module adds the process: the
sink, the fleet membership and the tick loop. On SIGINT (how the launcher stops it) or
the launcher's disappearance it stops receiving, drains the inbox, flushes and closes the
recording, and writes its counters to ``dashboard.json``; a StopMsg is only an event (the
fleet takes a moment to stop, and that is recorded too).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rerun as rr
import zenoh

from rallypoint.dashboard import layout
from rallypoint.dashboard.from_trajectory import APPLICATION_ID
from rallypoint.dashboard.ingest import DashboardIngest
from rallypoint.dashboard.logger import DashboardLogger
from rallypoint.dashboard.sinks import SinkError, SinkInfo, open_sink
from rallypoint.runtime.bridge import zenoh_callback
from rallypoint.runtime.briefs import DashboardBrief
from rallypoint.runtime.clock import percentile
from rallypoint.runtime.participant import Participant
from rallypoint.runtime.session import ZenohNode, ZenohSettings
from rallypoint.wire.keys import Role

__all__ = ["TICK_S", "DashboardNode"]


TICK_S = 0.1
"""Wall seconds between drains of the inbox (decode, assemble rows)."""


class _DashboardSession(ZenohNode):
    """A ZenohNode that runs a hook just before its first liveliness token is declared.

    The Participant declares the ``alive`` token while entering; the dashboard's data
    subscription must exist before it, so the hook declares it.
    """

    def __init__(self, settings: ZenohSettings, before_token: Callable[[ZenohNode], None]) -> None:
        super().__init__(settings)
        self._before_token: Callable[[ZenohNode], None] | None = before_token

    def token(self, key: str) -> zenoh.LivelinessToken:
        hook, self._before_token = self._before_token, None
        if hook is not None:
            hook(self)
        return super().token(key)


class _Undeclare:
    """Owns a raw zenoh subscriber (its stubs leave undeclare untyped)."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def undeclare(self) -> None:
        self._sub.undeclare()


def _count_value(counter: itertools.count[int]) -> int:
    """How many times ``next`` was called on an ``itertools.count()`` (its repr: count(N))."""
    return int(repr(counter)[len("count(") : -1])


def _pcts_ms(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
    ms = sorted(v * 1e3 for v in values)
    return {"p50_ms": percentile(ms, 0.50), "p99_ms": percentile(ms, 0.99), "max_ms": ms[-1]}


class DashboardNode(DashboardIngest):
    """The dashboard process (``agents/dashboard.py``)."""

    def __init__(
        self,
        spec: DashboardBrief,
        on_stop: Callable[[str], None] | None = None,
        *,
        tick_s: float = TICK_S,
    ) -> None:
        super().__init__(spec, tick_s=tick_s)
        self.on_stop = on_stop
        self.rec: rr.RecordingStream | None = None
        self.sink: SinkInfo | None = None
        self._sub: _Undeclare | None = None
        self._t_ready = 0.0
        self._cpu_ready = 0.0
        self._closed = False
        self._parent = os.getppid()
        self._serving_on = False  # serving a finished run after the launcher went

    # --- the data subscription ------------------------------------------------------

    def _declare(self, node: ZenohNode) -> None:
        sub = node.session.declare_subscriber(self.keys.everything, zenoh_callback(self._on_zenoh))
        self._sub = node.own(_Undeclare(sub))

    # --- the run ---------------------------------------------------------------------------

    async def run_async(self) -> int:
        """Run until stopped (SIGINT, StopMsg, launcher gone); returns an exit code."""
        spec = self.spec
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=spec.recording)
        self.rec = rec
        path = Path(spec.rrd_path) if spec.rrd_path else None
        try:
            self.sink = open_sink(
                rec,
                spec.sink,
                path=path,
                blueprint=layout.blueprint(self.facts),
                url=spec.url,
                web_port=spec.web_port,
                grpc_port=spec.grpc_port,
            )
        except SinkError as exc:
            print(f"rallypoint dashboard: error: {exc}", file=sys.stderr, flush=True)
            self._write_report(error=str(exc))
            return 2
        rec.send_recording_name(spec.recording)
        self.logger = DashboardLogger(rec, self.facts)
        self.logger.start()
        self.logger.flush()
        if self.sink.viewer_url:
            print(f"rallypoint dashboard: web viewer at {self.sink.viewer_url}", flush=True)
        if path is not None:
            print(f"rallypoint dashboard: recording to {path}", flush=True)
        part = Participant(self.run, Role.DASHBOARD.value, 0, self._participant_stop)
        part.node = _DashboardSession(self.run.zenoh_settings(), self._declare)
        try:
            async with part:
                part.node.alive_watcher(
                    self.keys.alive_all, on_alive=self._on_alive, on_lost=self._on_lost
                )
                await part.ready([], timeout=60.0)
                self._t_ready = time.monotonic()
                self._cpu_ready = time.process_time()
                try:
                    while True:
                        await asyncio.sleep(self.tick_s)
                        self.tick()
                        # `up` died without stopping us: never serve on as an orphan.
                        orphan = self._serving_on and os.getppid() != self._parent
                        if orphan and self.on_stop is not None:
                            self.on_stop("parent gone")
                except asyncio.CancelledError:
                    pass
                finally:
                    self.finish()
        finally:
            self.finish()
        return 0

    def _participant_stop(self, reason: str) -> None:
        """A StopMsg does not stop the dashboard: the fleet takes a moment to stop and it
        records that too (the StopMsg is an event); the launcher then stops it by pid,
        and a dashboard started by hand stops when the launcher goes — unless it serves
        a run that is over: then it keeps serving until stopped (docs/dashboard.md)."""
        if reason != "launcher lost" or self.on_stop is None:
            return
        self._drain(len(self.inbox))  # the run's last truth may still be waiting
        if self.run_complete and self.spec.sink == "serve":
            # A viewer may trail the stream by tens of seconds: it must still see the end.
            self._say("run over, launcher gone: still serving the recording until stopped")
            self.tick()
            self._serving_on = True
            return
        self.on_stop(reason)

    def finish(self) -> None:
        """Stop receiving, log everything still waiting, close the recording, write the report."""
        if self._closed:
            return
        self._closed = True
        if self._sub is not None:
            with contextlib.suppress(Exception):
                self._sub.undeclare()
        if self.logger is not None:
            self.tick(final=True)
            self.logger.event(max(self.newest_k, 0), "dashboard stopped: recording closed")
            self.logger.flush()
        if self.rec is not None:
            with contextlib.suppress(Exception):
                self.rec.flush(timeout_sec=10.0)
            with contextlib.suppress(Exception):
                self.rec.disconnect()
        self._write_report()

    # --- the report ---------------------------------------------------------------------

    def report(self, error: str | None = None) -> dict[str, Any]:
        """The dashboard's own counters (``dashboard.json``; ``summary.json["dashboard"]``)."""
        wall = time.monotonic() - self._t_ready if self._t_ready else 0.0
        cpu = time.process_time() - self._cpu_ready if self._t_ready else 0.0
        stats = self.logger.stats.as_dict() if self.logger else {}
        c = self.counts.as_dict()
        c["ignored_sensor"] = _count_value(self._ignored)
        return {
            "sink": self.spec.sink,
            "recording": self.spec.rrd_path or None,
            "recording_name": self.spec.recording,
            "viewer_url": self.sink.viewer_url if self.sink else None,
            "grpc_url": self.sink.grpc_url if self.sink else None,
            "error": error,
            "samples": c,
            "backlog_max": self.backlog_max,
            "lag_max_ms": self.lag_max_s * 1e3,
            "rows_completed_late": self.est_rows.corrections + self.ctl_rows.corrections,
            "downsample_max": self.factor_max,
            "downsample_changes": self.factor_changes,
            "events": self.events[-50:],
            "ticks": len(self.tick_s_values),
            "tick": _pcts_ms(list(self.tick_s_values)),
            "logger": stats,
            "wall_s": wall,
            "cpu_s": cpu,
            "cpu_share": cpu / wall if wall > 0 else None,
            "values_per_s": stats.get("values", 0) / wall if wall > 0 else None,
            "rerun_sdk": rr.__version__,
            "pid": os.getpid(),
        }

    def _write_report(self, error: str | None = None) -> None:
        if not self.spec.report_path:
            return
        out = Path(self.spec.report_path)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.report(error), indent=1, default=float))
        tmp.replace(out)
