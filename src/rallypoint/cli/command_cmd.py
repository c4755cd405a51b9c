"""`rallypoint command --fleet NAME --rally-point X`: move the leader's rally point live."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path
from typing import Any

from rallypoint.cli.common import positive_float
from rallypoint.fleet.runs import RunLookupError, find_run
from rallypoint.runtime.session import SessionError, ZenohNode, ZenohSettings
from rallypoint.runtime.tls import CredentialError, explain_failure
from rallypoint.runtime.tls_args import add_credential_arguments, hand_credentials
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import CommandMsg

__all__ = ["MAX_RALLY_POINT", "add_parser", "rally_point", "run"]

#: Largest |x0| accepted. Positions are float64 and every vehicle computes gain × (x̂ − x0):
#: 1e308 overflows to inf and the fleet's states turn to NaN; at 1e6 positions still
#: resolve to ~1e-10, far below the stationary-consensus tolerances ([criteria] spread
#: 0.05 by default), and no product of the control law comes near overflow.
MAX_RALLY_POINT = 1e6


def rally_point(text: str) -> float:
    """argparse type: a finite number with |x| <= :data:`MAX_RALLY_POINT`."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(val) and abs(val) <= MAX_RALLY_POINT):
        raise argparse.ArgumentTypeError(
            f"expected a finite number with |x0| <= {MAX_RALLY_POINT:.0f}, got {text!r}"
        )
    return val


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "command",
        help="send a live command to a running fleet (move the rally point)",
        description="Publish a rally-point command on <prefix>/leader/command. The fleet's "
        "Zenoh endpoint is found from runs/*/run.json unless --connect is given.",
    )
    p.add_argument(
        "--fleet",
        help="fleet name or run id (prefix) of the fleet; default: the newest running fleet",
    )
    p.add_argument(
        "--rally-point",
        type=rally_point,
        required=True,
        help=f"new rally point x0: finite, |x0| <= {MAX_RALLY_POINT:.0f}",
    )
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint of the fleet")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="where to look for run.json")
    p.add_argument(
        "--timeout", type=positive_float, default=10.0, help="seconds to wait for the leader"
    )
    add_credential_arguments(p, "operator")
    p.set_defaults(run=run)


def _endpoints(fleet: str, runs: Path) -> tuple[list[str], Path | None]:
    """The run's endpoints, and its operator bundle if it is a secure run."""
    for info in sorted(runs.glob("*/run.json"), key=lambda p: p.stat().st_mtime, reverse=True):
        try:
            data = json.loads(info.read_text())
        except (OSError, ValueError):
            continue
        if data.get("fleet") == fleet:
            bundle = info.parent / str(data["operator"]) if data.get("operator") else None
            return [str(e) for e in data.get("connect", [])], bundle
    return [], None


def _which_fleet(ref: str | None, runs: Path, connect_given: bool) -> str | None:
    """The fleet to command: ``ref`` as a fleet name, else as a run id (prefix); without
    ``ref`` the newest running fleet under ``runs`` (None, said in one line, if none)."""
    if ref is not None and (connect_given or _endpoints(ref, runs)[0]):
        return ref
    try:
        rec = find_run(runs, ref, running=ref is None)
    except RunLookupError as exc:
        if ref is not None:
            return ref  # not a run id either: the endpoint error below names it
        print(f"rallypoint command: {exc}; start one with `rallypoint up`", file=sys.stderr)
        return None
    if rec.fleet is None:
        return ref
    if ref is None:
        print(f"rallypoint command: fleet {rec.fleet} (run {rec.run_id})", file=sys.stderr)
    return rec.fleet


async def _send(keys: Keys, settings: ZenohSettings, x0: float, timeout: float) -> bool:
    async with ZenohNode(settings) as node:
        watcher = node.alive_watcher(keys.alive("leader"))
        if not await watcher.wait_for([keys.alive("leader")], timeout):
            return False
        pub = node.publisher(keys.command)
        pub.put(encode(CommandMsg(x0=x0)))
        await asyncio.sleep(0.2)  # let it leave before the session closes
    return True


def run(args: argparse.Namespace) -> int:
    """Send the command; exit 0 if the leader was there to hear it, 1 if not (or no fleet
    is running), 2 bad input."""
    fleet = _which_fleet(args.fleet, args.runs, bool(args.connect))
    if fleet is None:
        return 1
    args.fleet = fleet
    try:
        keys = Keys(args.fleet)
    except ValueError as exc:
        print(f"rallypoint command: error: --fleet: {exc}", file=sys.stderr)
        return 2
    found, bundle = _endpoints(args.fleet, args.runs)
    connect = args.connect or found
    if bundle is not None and not (args.bundle or args.cert or args.credentials):
        args.bundle = str(bundle)
    if not connect:
        print(
            f"rallypoint command: error: --connect: no endpoint given and no run of fleet "
            f"{args.fleet!r} found under {args.runs}/",
            file=sys.stderr,
        )
        return 2
    try:
        creds = hand_credentials(args, "operator", connect)
    except CredentialError as exc:
        print(f"rallypoint command: error: {exc}", file=sys.stderr)
        return 2
    if creds is None:
        settings = ZenohSettings(mode="peer", connect=tuple(connect), listen=("tcp/127.0.0.1:0",))
    else:  # a client of the fleet's router, or an error: never a session with zero peers
        extra = creds.client_extra(args.timeout)
        settings = ZenohSettings(mode="client", connect=tuple(connect), extra=extra)
    try:
        sent = asyncio.run(_send(keys, settings, args.rally_point, args.timeout))
    except SessionError:
        code, why = explain_failure(connect, creds)
        print(f"rallypoint command: error: cannot join the fleet: {why}", file=sys.stderr)
        return code
    if not sent:
        print(f"rallypoint command: fleet {args.fleet!r} has no leader alive", file=sys.stderr)
        return 1
    print(f"rally point of fleet {args.fleet} set to {args.rally_point:g}")
    return 0
