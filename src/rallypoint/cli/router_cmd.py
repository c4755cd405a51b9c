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


def run(args: argparse.Namespace) -> int:
    """Serve until stopped; exit 2 if the endpoint cannot be bound."""
    try:
        settings = ZenohSettings(
            mode="router",
            listen=tuple(args.listen or ["tcp/0.0.0.0:7447"]),
            connect=tuple(args.connect),
            multicast_scouting=False,
        )
        asyncio.run(_serve(settings))
    except SessionError as exc:
        print(f"rallypoint router: error: {exc}", file=sys.stderr)
        return 2
    return 0
