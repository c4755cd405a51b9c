"""`rallypoint certs SCENARIO --fleet NAME --out DIR`: every certificate of a fleet whose
router is not the launcher (containers, several hosts: docker/compose.yaml).

Writes ``ca.crt`` and ``<identity>.crt`` / ``<identity>.key`` (0600, in a 0700 folder) for
the router, the launcher, the physics, the leader (leader-follower), every vehicle, the
dashboard and the operator. The CA's private key is never written: every identity the
fleet will ever need is issued at once, so a stolen folder cannot mint a new one.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rallypoint.cli.common import load_resolved
from rallypoint.fleet.security import FleetCA, identity_names, write_credentials_dir

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "certs",
        help="issue a fleet's certificates for a router elsewhere (mtls; containers, hosts)",
        description="Create a CA, issue one certificate per process of the scenario (CN = "
        "physics, leader, vehicle-<i>, dashboard, operator, launcher, router), write them to "
        "DIR and forget the CA key.",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--fleet", required=True, help="fleet name (the router's ACL uses it)")
    p.add_argument("--out", type=Path, required=True, help="folder to write (0700)")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        help="a name or address the router is reached by (repeatable), e.g. router",
    )
    p.add_argument("--vehicles", type=int, help="fleet size N (generator graphs only)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Issue and write; exit 2 if the folder cannot be written."""
    res = load_resolved(args.config, {"vehicles": args.vehicles})
    ca = FleetCA(args.fleet)
    names = identity_names(res.topology.n, leader=res.profile is not None, dashboard=True)
    idents = [ca.issue(n) for n in [*names, "operator", "launcher"]]
    idents.append(ca.issue("router", args.host))
    ca.forget()
    try:
        write_credentials_dir(args.out, ca.ca_pem, idents)
    except OSError as exc:
        print(f"rallypoint certs: error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"rallypoint certs: {len(idents)} certificates for fleet {args.fleet} in {args.out}")
    return 0
