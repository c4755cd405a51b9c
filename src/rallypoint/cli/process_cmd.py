"""`rallypoint vehicle|physics|leader ...`: start one fleet process by hand (other hosts)."""

from __future__ import annotations

import argparse
from typing import Any

from rallypoint.fleet.programs import add_arguments, run_role
from rallypoint.wire.keys import ROLES

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Register one sub-command per role."""
    for role in ROLES:
        p = sub.add_parser(
            role,
            help=f"run one {role} process (normally started by `rallypoint up`)",
            description=f"Run one {role} process from a brief file (--brief) or from the "
            "scenario (--config with --fleet, and --id for a vehicle).",
        )
        add_arguments(p, role)
        p.set_defaults(run=lambda args, role=role: _run(role, args))


def _run(role: str, args: argparse.Namespace) -> int:
    return run_role(role, args)
