"""What ``up`` is asked (:class:`LaunchOptions`, the CLI's flags) and what it ends with."""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rallypoint.runtime.tls import Credentials
from rallypoint.wire.keys import ROLES

__all__ = ["FleetNameTakenError", "LaunchOptions", "LaunchResult", "program_argv"]


class FleetNameTakenError(RuntimeError):
    """Another launcher already runs a fleet of this name on the same network."""


@dataclass
class LaunchOptions:
    """How `up` runs (CLI flags)."""

    runs_root: Path = Path("runs")
    fleet: str | None = None
    #: "mesh": peers meshed by gossip; "router": the launcher routes, children are clients;
    #: "auto": mesh up to MESH_MAX vehicles (every link costs every process), router above
    topology: str = "auto"
    spawn: frozenset[str] = frozenset(ROLES)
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
