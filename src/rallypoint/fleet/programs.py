"""Entry point of the fleet's process programs.

``python -m rallypoint.fleet.programs ROLE ...`` is how the launcher starts every process;
``agents/<role>.py`` and ``rallypoint <role>`` call the same :func:`main`. A process is
started either from the brief the launcher wrote (``--brief``) or by hand from the scenario
(``--config``, ``--fleet``, ``--id``, endpoints) — e.g. on another host.
SIGINT/SIGTERM, a StopMsg or the launcher's disappearance end it gracefully: the task is
cancelled, so every Zenoh session is closed on the way out. Exit codes: 0 the run's work
is done or the launcher said stop; 1 a handler raised; 2 bad input; 75 the launcher was
lost; 130 a signal. A process the launcher spawned also dies with it: the kernel sends it
SIGTERM when its parent goes (``PR_SET_PDEATHSIG``), even during start-up, before Zenoh
could tell it.
"""

from __future__ import annotations

import os
import signal
import sys

__all__ = [
    "LAUNCHER_PID_ENV",
    "add_arguments",
    "brief_from_args",
    "exit_as_decided",
    "main",
    "run_role",
]

#: set by the launcher in its children's environment: the pid they must not outlive
LAUNCHER_PID_ENV = "RALLYPOINT_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1


def _die_with_launcher() -> bool:
    """Ask for SIGTERM when the launcher that spawned us dies; False if it already has.

    Done here in the child rather than in a ``preexec_fn`` (not safe in a launcher that
    runs Zenoh threads). The window between fork and this call is closed by checking the
    parent afterwards: if the launcher died in between, our parent is no longer it.
    """
    raw = os.environ.get(LAUNCHER_PID_ENV, "")
    if not raw.isdigit() or not sys.platform.startswith("linux"):
        return True  # started by hand: nobody to die with
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    return os.getppid() == int(raw)


# A spawned process dies with its launcher from here on, before the imports below (asyncio,
# numpy, zenoh, the nodes: seconds of start-up on a loaded host, during which a SIGKILLed
# launcher's child would otherwise go on importing and only then find its launcher gone).
# The launcher sets the same signal before Python even starts where it can (setpriv).
if __name__ == "__main__" and not _die_with_launcher():
    print("rallypoint: error: the launcher is gone; not starting", file=sys.stderr)
    sys.exit(1)

import argparse  # noqa: E402
import asyncio  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Coroutine, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from rallypoint.runtime.briefs import (  # noqa: E402
    Brief,
    BriefError,
    DashboardBrief,
    LeaderBrief,
    PhysicsBrief,
    RunInfo,
    VehicleBrief,
    read_brief,
)
from rallypoint.runtime.participant import exit_code_for  # noqa: E402
from rallypoint.runtime.session import (  # noqa: E402
    SessionError,
    env_connect,
    env_mode,
    use_fleet_zenoh_runtime,
)
from rallypoint.runtime.tls import CredentialError, credentials_in, explain_failure  # noqa: E402
from rallypoint.runtime.tls_args import add_credential_arguments, hand_credentials  # noqa: E402
from rallypoint.wire.keys import ROLES  # noqa: E402


def add_arguments(p: argparse.ArgumentParser, role: str) -> None:
    """The arguments every process program takes."""
    p.add_argument(
        "--brief",
        "--spec",
        dest="brief",
        help="brief file written by `rallypoint up` (runs/<id>/<process>.json)",
    )
    p.add_argument("--config", help="scenario TOML (when started by hand instead of --brief)")
    p.add_argument("--fleet", help="fleet name (key prefix rallypoint/<fleet>), with --config")
    if role == "vehicle":
        p.add_argument("--id", type=int, help="vehicle id (1-based), with --config")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on")
    p.add_argument(
        "--mode",
        choices=["peer", "client"],
        help="Zenoh mode (default: RALLYPOINT_MODE or the scenario's zenoh.mode)",
    )
    add_credential_arguments(p, role)
    p.add_argument("--clock", choices=["realtime", "lockstep"], help="override timing.clock")
    p.add_argument("--duration", type=float, help="override timing.duration [s]")
    p.add_argument("--dashboard", action="store_true", help="wait for the dashboard to be up")
    if role == "dashboard":
        p.add_argument(
            "--rerun",
            choices=["save", "spawn", "serve", "connect"],
            help="Rerun sink, with --config (default the scenario's rerun.sink)",
        )
        p.add_argument("--rerun-url", default="", help="viewer URL for --rerun connect")
        p.add_argument("--out", help="the .rrd to write, with --config (default <fleet>.rrd)")


def brief_from_args(role: str, args: argparse.Namespace) -> Brief:
    """Read ``--brief``, or cut this process's brief out of the scenario by hand."""
    if args.brief:
        brief = read_brief(args.brief)
        want: type[Brief] = {
            "vehicle": VehicleBrief,
            "physics": PhysicsBrief,
            "leader": LeaderBrief,
            "dashboard": DashboardBrief,
        }[role]
        if not isinstance(brief, want):
            raise BriefError(f"{args.brief}: kind: expected a {want.__name__}")
        return brief
    if not args.config or not args.fleet:
        raise BriefError("expected --brief FILE, or --config SCENARIO with --fleet NAME")
    # Imported here: a process started from a brief file needs no scenario code (and the
    # scenario package pulls in scipy, ~10 MB of resident memory per vehicle).
    from rallypoint.fleet.assemble import build_briefs, build_dashboard_brief
    from rallypoint.fleet.secure_launch import choose_mode
    from rallypoint.scenario.errors import ConfigError
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve

    overrides: dict[str, object] = {}
    if args.clock:
        overrides["timing.clock"] = args.clock
    if args.duration is not None:
        overrides["timing.duration"] = args.duration
    try:
        res = resolve(load_scenario(args.config, overrides))
    except ConfigError as exc:
        raise BriefError(str(exc)) from None
    t = res.scenario.timing
    zen = res.scenario.zenoh
    mode = args.mode or env_mode() or zen.mode
    connect = list(args.connect) or list(env_connect()) or list(zen.connect)
    listen = list(args.listen) or list(zen.listen)
    if not listen and mode == "peer":
        listen = ["tcp/127.0.0.1:0"]  # reachable for gossip, never on every interface
    identity = role if role != "vehicle" else f"vehicle-{args.id}"
    try:
        creds = hand_credentials(args, identity, connect)
    except CredentialError as exc:
        raise BriefError(str(exc)) from None
    if creds is None and choose_mode(res.scenario.security.mode, [*connect, *listen]) == "mtls":
        raise BriefError(
            f"--connect {' '.join(connect)}: this fleet is reachable from the network; "
            "give --cert/--key/--ca (or --credentials DIR), or set [security] mode = 'none'"
        )
    extra: dict[str, object] = {}
    if creds is not None:  # a secure fleet: a client of its router, or nothing at all
        mode, listen = "client", []
        extra = creds.client_extra(res.scenario.security.connect_timeout)
    run = RunInfo(
        seed=res.scenario.seed,
        fleet=args.fleet,
        n=res.topology.n,
        sample_period=t.sample_period,
        steps=t.steps,
        clock=t.clock,
        time_scale=t.time_scale,
        zenoh={
            "mode": mode,
            "listen": listen,
            "connect": connect,
            "multicast_scouting": zen.multicast_scouting,
            "gossip": zen.gossip,
            "lease_s": zen.lease,
            "config_file": zen.config_file or None,
            "extra": extra,
        },
        has_leader=res.profile is not None,
        dashboard=bool(args.dashboard),
    )
    if role == "dashboard":
        scn_rerun = res.scenario.rerun
        out = args.out or f"{args.fleet}.rrd"
        return build_dashboard_brief(
            res,
            run,
            run_id=args.fleet,
            sink=args.rerun or (scn_rerun.sink if scn_rerun.sink != "none" else "save"),
            url=args.rerun_url or scn_rerun.url,
            web_port=scn_rerun.web_port,
            grpc_port=scn_rerun.grpc_port,
            rrd_path=out,
            report_path=str(Path(out).with_suffix(".json")),
        )
    physics, vehicles, leader = build_briefs(res, run)
    if role == "physics":
        return physics
    if role == "leader":
        if leader is None:
            raise BriefError(f"{args.config}: leader: this scenario has no leader")
        return leader
    vid: int | None = args.id
    if vid is None or not 1 <= vid <= len(vehicles):
        raise BriefError(f"--id: expected a vehicle id in 1..{len(vehicles)}, got {vid}")
    return vehicles[vid - 1]


def _node_coro(brief: Brief, on_stop: Callable[[str], None]) -> Coroutine[Any, Any, int]:
    # Imported per role: a vehicle process never loads the physics' sparse-matrix code.
    if isinstance(brief, VehicleBrief):
        from rallypoint.runtime.vehicle_node import VehicleNode

        return VehicleNode(brief, on_stop).run_async()
    if isinstance(brief, PhysicsBrief):
        from rallypoint.runtime.physics_node import PhysicsNode

        return PhysicsNode(brief, on_stop).run_async()
    if isinstance(brief, DashboardBrief):  # rerun is imported by the dashboard only
        from rallypoint.dashboard.node import DashboardNode

        return DashboardNode(brief, on_stop).run_async()
    from rallypoint.runtime.leader_node import LeaderNode

    return LeaderNode(brief, on_stop).run_async()


async def _supervise(brief: Brief) -> int:
    loop = asyncio.get_running_loop()
    reason: list[str] = []

    def stop(why: str) -> None:
        reason.append(why)
        task.cancel()

    task = asyncio.ensure_future(_node_coro(brief, stop))

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig.name)
    try:
        return await task
    except asyncio.CancelledError:
        print(f"stopped: {reason[0] if reason else 'cancelled'}", flush=True)
        return exit_code_for(reason[0] if reason else None)


def exit_as_decided(code: int) -> int:
    """From here on, a stop signal ends the process with ``code`` at once.

    Called once the node has stopped and its exit code is decided. The interpreter's exit
    that follows (Zenoh's threads, the executor) can outlast the launcher's grace on a
    loaded host, and the launcher then sends SIGINT: with the event loop's handlers gone,
    that used to raise KeyboardInterrupt in the exit itself and end the process with -2 —
    one run of the same lockstep scenario reporting 0, the next -2. The signal now only
    hurries an exit already decided.
    """

    def now(_sig: int, _frame: object) -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, now)
    return code


def main(role: str, argv: Sequence[str] | None = None) -> int:
    """Parse, read or cut the brief, run the node; exit 2 with one line on bad input."""
    p = argparse.ArgumentParser(prog=f"rallypoint {role}", description=f"Run one {role} process.")
    add_arguments(p, role)
    args = p.parse_args(argv)
    return run_role(role, args)


def run_role(role: str, args: argparse.Namespace) -> int:
    """Run a process from parsed arguments."""
    try:
        brief = brief_from_args(role, args)
    except BriefError as exc:
        print(f"rallypoint {role}: error: {exc}", file=sys.stderr)
        return 2
    if not _die_with_launcher():
        print(f"rallypoint {role}: error: the launcher is gone; not starting", file=sys.stderr)
        return 1
    use_fleet_zenoh_runtime()
    t0 = time.monotonic()
    try:
        return exit_as_decided(asyncio.run(_supervise(brief)))
    except BriefError as exc:  # e.g. the law the brief names cannot be loaded or built
        print(f"rallypoint {role}: error: {exc}", file=sys.stderr)
        return 2
    except SessionError as exc:
        # Never run with zero peers: one line naming the endpoint and why, then exit.
        settings = brief.run.zenoh_settings()
        if settings.mode != "client":  # e.g. a peer's listen endpoint is taken
            print(f"rallypoint {role}: error: {exc}", file=sys.stderr)
            return 1
        code, why = explain_failure(settings.connect, credentials_in(settings.extra))
        waited = time.monotonic() - t0
        print(
            f"rallypoint {role}: error: cannot join the fleet (after {waited:.1f} s): {why}",
            file=sys.stderr,
        )
        return code


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in ROLES:
        roles = "|".join(ROLES)
        print(f"usage: python -m rallypoint.fleet.programs {{{roles}}} ...", file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2:]))
