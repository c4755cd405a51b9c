"""`rallypoint router --listen tcp/0.0.0.0:7447`: a Zenoh router for fleets on several hosts.

A Python session in router mode (there is no zenohd package here): processes on other
hosts connect to it (``--connect tcp/ROUTER:7447``, or ``RALLYPOINT_CONNECT``) instead of
meeting peer to peer.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from typing import Any

from rallypoint.runtime.session import SessionError, ZenohNode, ZenohSettings
from rallypoint.runtime.tls import CredentialError, require_tls
from rallypoint.runtime.tls_args import add_credential_arguments, given_credentials

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "router",
        help="run a Zenoh router (for fleets spread over several hosts)",
        description="Run a Zenoh session in router mode until Ctrl-C / SIGTERM.",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        help="endpoint to listen on (repeatable), default tcp/0.0.0.0:7447",
    )
    p.add_argument("--connect", action="append", default=[], help="other routers to join")
    add_credential_arguments(p, "router")
    p.add_argument("--config", help="mtls: the scenario whose graph the ACL is cut from")
    p.add_argument("--fleet", help="mtls: the fleet name (the ACL's key prefix)")
    p.set_defaults(run=run)


async def _serve(settings: ZenohSettings) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with ZenohNode(settings):
        print(f"rallypoint router: listening on {', '.join(settings.listen)}", flush=True)
        await stop.wait()
    print("rallypoint router: stopped", flush=True)


def _secure_extra(args: argparse.Namespace, listen: tuple[str, ...]) -> dict[str, Any]:
    """mtls: TLS only, client certificates required, the ACL from the scenario's graph."""
    creds = given_credentials(args, "router")
    if creds is None:
        if any(e.startswith("tls/") for e in listen):
            raise CredentialError("--listen tls/...: needs --cert/--key/--ca (rallypoint certs)")
        return {}
    require_tls(listen, "--listen")
    if not args.config or not args.fleet:
        raise CredentialError("mtls: --config SCENARIO and --fleet NAME give the router its ACL")
    from rallypoint.cli.common import load_resolved
    from rallypoint.fleet.acl import access_control
    from rallypoint.fleet.secure_launch import access_plan

    plan = access_plan(load_resolved(args.config, {}), args.fleet, launcher_is_router=False)
    return creds.router_extra(access_control(plan))


def run(args: argparse.Namespace) -> int:
    """Serve until stopped; exit 2 if the endpoint cannot be bound."""
    listen = tuple(args.listen or ["tcp/0.0.0.0:7447"])
    try:
        extra = _secure_extra(args, listen)
        settings = ZenohSettings(
            mode="router",
            listen=listen,
            connect=tuple(args.connect),
            multicast_scouting=False,
            extra=extra,
        )
        asyncio.run(_serve(settings))
    except (SessionError, CredentialError) as exc:
        print(f"rallypoint router: error: {exc}", file=sys.stderr)
        return 2
    return 0
