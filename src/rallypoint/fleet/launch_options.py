"""What ``up`` is asked (:class:`LaunchOptions`, the CLI's flags) and what it ends with."""

from __future__ import annotations

import re
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rallypoint.model.errors import RallypointError
from rallypoint.runtime.tls import Credentials
from rallypoint.wire.keys import ROLES

__all__ = [
    "FleetNameTakenError",
    "LaunchOptions",
    "LaunchResult",
    "Spawn",
    "SpawnError",
    "pack_argv",
    "program_argv",
]


class FleetNameTakenError(RuntimeError, RallypointError):
    """Another launcher already runs a fleet of this name on the same network."""


class SpawnError(ValueError, RallypointError):
    """A ``--spawn`` list that names no process (the message says what was expected)."""


#: a single process ``--spawn`` may name (vehicle ids written canonically: ``vehicle-7``)
_ONE_VEHICLE = re.compile(r"vehicle-[1-9][0-9]*")
SPAWN_EXPECTED = (
    "a comma list of all, none, physics, leader, vehicle, dashboard or vehicle-<i>, each "
    "optionally prefixed by '-' to leave it out (e.g. all,-vehicle-3)"
)


@dataclass(frozen=True)
class Spawn:
    """Which processes ``up`` starts itself (``--spawn``); the others are started by hand
    and supervised by liveliness (docs/runtime.md, "Readiness").

    ``rules`` are read left to right, the last one that matches a process deciding:
    ``(True, item)`` starts it, ``(False, item)`` leaves it out, where ``item`` is ``all``,
    a role (``physics``, ``leader``, ``vehicle``, ``dashboard``) or one vehicle
    (``vehicle-3``). A process no rule matches is not started.
    """

    rules: tuple[tuple[bool, str], ...] = ((True, "all"),)

    @staticmethod
    def parse(text: str) -> Spawn:
        """``--spawn``'s text: ``all,-vehicle-3``, ``physics,vehicle-1,vehicle-2``, ``none``.

        A list that begins with a ``-item`` starts from ``all`` (``-vehicle-3`` is
        ``all,-vehicle-3``); ``none`` leaves out everything before it. SpawnError naming
        the bad item and what was expected otherwise."""
        items = [item.strip() for item in text.split(",") if item.strip()]
        if not items:
            raise SpawnError(f"expected {SPAWN_EXPECTED}, got {text!r}")
        rules: list[tuple[bool, str]] = []
        for item in items:
            keep = not item.startswith("-")
            name = item if keep else item[1:].strip()
            if item == "none":
                keep, name = False, "all"
            elif name not in ("all", *ROLES) and not _ONE_VEHICLE.fullmatch(name):
                raise SpawnError(f"expected {SPAWN_EXPECTED}, got {item!r}")
            if not rules and not keep:
                rules.append((True, "all"))
            rules.append((keep, name))
        return Spawn(tuple(rules))

    def __contains__(self, name: object) -> bool:
        """Whether ``up`` starts process ``name`` (``physics``, ``vehicle-3``; a bare role,
        e.g. ``vehicle``, asks about a process of that role no rule names singly)."""
        if not isinstance(name, str):
            return False
        role = name.split("-")[0]
        out = False
        for keep, item in self.rules:
            if item in ("all", name, role):
                out = keep
        return out

    def __bool__(self) -> bool:
        """Whether ``up`` starts any process at all."""
        named = [item for _, item in self.rules if "-" in item]
        return any(name in self for name in (*ROLES, *named))

    def unknown(self, n: int) -> list[str]:
        """The single vehicles named that a fleet of ``n`` does not have."""
        return [item for _, item in self.rules if "-" in item and not 1 <= int(item[8:]) <= n]

    def count(self, role: str, n: int = 1) -> int:
        """How many processes of ``role`` are started (of ``n``, for vehicles)."""
        if role != "vehicle":
            return int(role in self)
        return sum(f"vehicle-{i}" in self for i in range(1, n + 1))


@dataclass
class LaunchOptions:
    """How `up` runs (CLI flags)."""

    runs_root: Path = Path("runs")
    fleet: str | None = None
    #: "mesh": peers meshed by gossip; "router": the launcher routes, children are clients;
    #: "auto": mesh up to MESH_MAX vehicles (every link costs every process), router above
    topology: str = "auto"
    #: which processes to start (the others are started by hand: ``--spawn``)
    spawn: Spawn = field(default_factory=Spawn)
    listen: tuple[str, ...] = ()
    progress: bool = True
    ready_timeout: float = 60.0
    run_id: str | None = None
    out: TextIO = field(default_factory=lambda: sys.stderr)
    #: start the Rerun dashboard (unless the scenario's rerun.sink is "none")
    dashboard: bool = True
    #: override the scenario's [rerun] section: sink, url, web_port, grpc_port
    rerun: str | None = None
    rerun_url: str | None = None
    web_port: int | None = None
    grpc_port: int | None = None
    #: serve: leave the dashboard serving after the run (``Launcher.serving``; caller stops it)
    keep_serving: bool = False
    #: "mtls" | "none" | "auto" (docs/runtime.md, "Security"); None: the scenario's
    security: str | None = None
    #: the launcher's own certificate, for mtls through a router elsewhere
    credentials: Credentials | None = None


@dataclass
class LaunchResult:
    """What `up` ends with."""

    run_dir: Path
    summary: dict[str, Any]
    exit_code: int


#: util-linux's setpriv, to give a child its parent-death signal before its Python starts: a
#: launcher SIGKILLed during start-up then takes every child with it at once (programs.py
#: sets the same signal and checks its parent as its first act, with or without setpriv)
SETPRIV = shutil.which("setpriv") if sys.platform.startswith("linux") else None


def program_argv(role: str, brief: Path) -> list[str]:
    """How to start one process: the installed package's entry point, with the current
    interpreter (never a path into a source tree, so an installed rallypoint works too)."""
    argv = [sys.executable, "-m", "rallypoint.fleet.programs", role, "--brief", str(brief)]
    return [SETPRIV, "--pdeathsig", "TERM", "--", *argv] if SETPRIV else argv


def pack_argv(briefs: Sequence[Path]) -> list[str]:
    """How to start a pack process: several vehicles, one brief each, in one process
    (:mod:`rallypoint.fleet.pack`), with the same parent-death signal as any child."""
    argv = [sys.executable, "-m", "rallypoint.fleet.pack"]
    for brief in briefs:
        argv += ["--brief", str(brief)]
    return [SETPRIV, "--pdeathsig", "TERM", "--", *argv] if SETPRIV else argv
