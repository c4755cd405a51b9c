"""Runs on disk: which fleets are running, the newest run, a run by id prefix, its logs.

A run is the folder ``up`` writes (``runs/<run-id>/``). Its ``run.json`` names the fleet,
the Zenoh endpoints, the launcher's pid and start time; a run is *running* while that pid
is alive (and is a rallypoint process) and ``summary.json`` has not been written. A packed
run's ``run.json`` also maps each pack process to its vehicles (``"packs": {"vehicles-1-4":
[1, 2, 3, 4]}``), so a vehicle's log is found in its pack's.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rallypoint.model.errors import RallypointError
from rallypoint.scenario.schema import Scenario

__all__ = [
    "RunLookupError",
    "RunRecord",
    "describe_started",
    "find_run",
    "launcher_fields",
    "list_runs",
    "load_run",
    "pid_alive",
    "ps_rows",
    "running_runs",
]


def launcher_fields(scn: Scenario) -> dict[str, Any]:
    """What the launcher adds to run.json for :func:`running_runs`: its pid, start time,
    the scenario's name and clock."""
    return {
        "pid": os.getpid(),
        "started": time.time(),
        "scenario": scn.name,
        "clock": scn.timing.clock,
    }


class RunLookupError(LookupError, RallypointError):
    """No run matches, or several do; the message says which."""


def _cmdline(pid: int) -> list[str] | None:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` exists (a zombie counts as gone)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc: trust kill(0)
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _is_rallypoint(pid: int) -> bool:
    # A pid is reused after the launcher is gone: only a rallypoint process counts.
    argv = _cmdline(pid)
    return argv is None or any("rallypoint" in a for a in argv)


@dataclass
class RunRecord:
    """One run folder and what its files say."""

    run_id: str
    path: Path
    info: dict[str, Any] = field(default_factory=dict)
    finished: bool = False

    @property
    def fleet(self) -> str | None:
        """The fleet name (Zenoh key prefix rallypoint/<fleet>)."""
        fleet = self.info.get("fleet")
        return str(fleet) if fleet else None

    @property
    def pid(self) -> int | None:
        """The launcher's pid (runs started before run.json carried it: None)."""
        pid = self.info.get("pid")
        return int(pid) if isinstance(pid, int) else None

    @property
    def started(self) -> float:
        """Start time (seconds since the epoch): run.json's, else the folder's mtime."""
        t = self.info.get("started")
        if isinstance(t, int | float):
            return float(t)
        try:
            return self.path.stat().st_mtime
        except OSError:
            return 0.0

    @property
    def running(self) -> bool:
        """The launcher is alive and the run has no summary yet."""
        pid = self.pid
        return not self.finished and pid is not None and pid_alive(pid) and _is_rallypoint(pid)

    @property
    def scenario(self) -> str | None:
        """The scenario's name (run.json, else design.json)."""
        name = self.info.get("scenario")
        if name:
            return str(name)
        try:
            return str(json.loads((self.path / "design.json").read_text())["scenario"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    @property
    def packs(self) -> dict[str, list[int]]:
        """Pack process name -> its vehicles (run.json; empty for a process per vehicle)."""
        raw = self.info.get("packs")
        if not isinstance(raw, dict):
            return {}
        return {
            str(name): [int(i) for i in ids if isinstance(i, int)]
            for name, ids in raw.items()
            if isinstance(ids, list)
        }

    def log_name(self, process: str) -> str | None:
        """The log that holds ``process``'s lines: its own, or (``vehicle-3``, packed) its
        pack's (``vehicles-3-4``); None if the run has neither."""
        logs = self.logs
        if process in logs:
            return process
        role, _, index = process.partition("-")
        if role == "vehicle" and index.isdigit():
            for name, ids in self.packs.items():
                if int(index) in ids and name in logs:
                    return name
        return None

    @property
    def logs(self) -> dict[str, Path]:
        """Process name (``physics``, ``vehicle-3``) -> its log file, in spawn order."""
        folder = self.path / "logs"
        try:
            files = sorted(folder.glob("*.log"), key=lambda p: _log_order(p.stem))
        except OSError:
            return {}
        return {p.stem: p for p in files}

    def processes_alive(self) -> tuple[int, int]:
        """(alive, spawned) of this run's child processes, from /proc (0, 0 if unknown)."""
        logs = self.logs
        alive = sum(1 for _ in _children_of(self.path)) if logs else 0
        return alive, len(logs)


def _log_order(stem: str) -> tuple[int, int, str]:
    role, _, num = stem.partition("-")
    rank = {"dashboard": 0, "physics": 1, "leader": 2, "vehicle": 3, "vehicles": 3}.get(role, 4)
    first = num.split("-")[0].split("_")[0] if role == "vehicles" else num  # a pack's first
    return rank, int(first) if first.isdigit() else 0, stem


def _children_of(run_dir: Path) -> Iterator[int]:
    """Pids of live processes started with a ``--brief`` inside ``run_dir``."""
    want = run_dir.resolve()
    try:
        entries = os.listdir("/proc")
    except OSError:
        return
    for name in entries:
        if not name.isdigit():
            continue
        argv = _cmdline(int(name))
        if not argv or "--brief" not in argv:
            continue
        i = argv.index("--brief")
        if i + 1 >= len(argv):
            continue
        brief = Path(argv[i + 1])
        if not brief.is_absolute():
            try:
                brief = Path(os.readlink(f"/proc/{name}/cwd")) / brief
            except OSError:
                continue
        if brief.resolve().parent == want and pid_alive(int(name)):
            yield int(name)


def load_run(path: Path) -> RunRecord:
    """The record of one run folder (missing files read as empty)."""
    try:
        info = json.loads((path / "run.json").read_text())
    except (OSError, ValueError):
        info = {}
    if not isinstance(info, dict):
        info = {}
    return RunRecord(path.name, path, info, (path / "summary.json").exists())


def list_runs(root: Path) -> list[RunRecord]:
    """Every run folder under ``root`` (one holding run.json or logs/), newest first."""
    try:
        dirs = [p for p in root.iterdir() if p.is_dir()]
    except OSError:
        return []
    runs = [load_run(p) for p in dirs if (p / "run.json").exists() or (p / "logs").is_dir()]
    return sorted(runs, key=lambda r: r.started, reverse=True)


def running_runs(root: Path) -> list[RunRecord]:
    """The runs under ``root`` whose launcher is still running, newest first."""
    return [r for r in list_runs(root) if r.running]


def find_run(root: Path, ref: str | None = None, *, running: bool = False) -> RunRecord:
    """The run ``ref`` names (its id, a unique id prefix, or its fleet name), or the newest
    (running, if ``running``) run when ``ref`` is None. Raises RunLookupError."""
    runs = running_runs(root) if running else list_runs(root)
    what = "running fleet" if running else "run"
    if ref is None:
        if not runs:
            raise RunLookupError(f"no {what} under {root}/")
        return runs[0]
    exact = [r for r in runs if ref in (r.run_id, r.fleet)]
    if exact:
        return exact[0]
    hits = [r for r in runs if r.run_id.startswith(ref)]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise RunLookupError(f"no {what} {ref!r} under {root}/")
    names = ", ".join(r.run_id for r in hits[:5])
    raise RunLookupError(f"{ref!r} matches {len(hits)} runs under {root}/: {names}")


def describe_started(t: float) -> str:
    """Local start time, e.g. ``2026-12-15 08:30:01``."""
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def ps_rows(runs: list[RunRecord]) -> list[dict[str, Any]]:
    """One row per run for ``rallypoint ps`` (and its --json)."""
    rows = []
    for r in runs:
        alive, spawned = r.processes_alive()
        rows.append(
            {
                "run_id": r.run_id,
                "fleet": r.fleet,
                "scenario": r.scenario,
                "clock": r.info.get("clock"),
                "started": r.started,
                "pid": r.pid,
                "running": r.running,
                "processes_alive": alive,
                "processes": spawned,
                "packs": r.packs,
                "path": str(r.path),
            }
        )
    return rows
