"""`rallypoint up CONFIG`: the fleet as real processes over Zenoh."""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

from rallypoint.cli.common import (
    add_network_arguments,
    load_resolved,
    network_overrides,
    pack_size,
    positive_float,
    rerun_sink,
    spawn_set,
    up_gate,
)
from rallypoint.dashboard.linger import default_serve_after, keep_serving, stop_serving
from rallypoint.fleet.launch_options import FleetNameTakenError, LaunchOptions, LaunchResult
from rallypoint.fleet.launcher import Launcher
from rallypoint.runtime.session import SessionError
from rallypoint.runtime.tls import CredentialError
from rallypoint.runtime.tls_args import add_credential_arguments, given_credentials

__all__ = ["add_parser", "run", "scenario_overrides", "up_supports"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "up",
        help="run the fleet: physics, leader and N vehicle processes over Zenoh",
        description="Validate and design once, write runs/<run-id>/, spawn the physics, the "
        "leader (leader-follower) and N vehicle processes, run them on a shared clock and "
        "write summary.json. Exit 0 if the fleet reached stationary consensus, 1 if not or "
        "a process died (or Ctrl-C), 2 for bad input.",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--vehicles", type=int, help="fleet size N (generator graphs only)")
    p.add_argument("--duration", type=positive_float, help="simulated seconds")
    p.add_argument("--clock", choices=["realtime", "lockstep"], help="override timing.clock")
    p.add_argument("--time-scale", type=positive_float, help="simulated s per wall s (realtime)")
    p.add_argument("--fleet", help="fleet name (key prefix rallypoint/<fleet>); default: run id")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="where run dirs go")
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        help="the launcher's Zenoh endpoint (default a free port on 127.0.0.1)",
    )
    p.add_argument(
        "--spawn",
        default="all",
        metavar="LIST",
        help="the processes to start here, a comma list read left to right: all, none, a "
        "role (physics, leader, vehicle, dashboard) or one vehicle (vehicle-3), each "
        "prefixed by '-' to leave it out: all,-vehicle-3 starts everything but vehicle 3, "
        "physics,vehicle-1,vehicle-2 only those (a list that begins with '-' starts from "
        "all: --spawn=-vehicle-3). The others are started by hand, e.g. on other hosts, "
        "and supervised by liveliness. Default: all",
    )
    p.add_argument(
        "--pack",
        type=pack_size,
        metavar="K",
        help="vehicles per OS process (override processes.vehicles_per_process): vehicles "
        "1..K share one process and one Zenoh session, K+1..2K the next, ... Default: the "
        "scenario's, 1 (a process per vehicle)",
    )
    p.add_argument("--no-dashboard", action="store_true", help="do not start the Rerun dashboard")
    p.add_argument(
        "--rerun",
        nargs="+",
        metavar=("SINK", "URL"),
        help="where the dashboard sends its recording: save (runs/<run-id>/recording.rrd), "
        "spawn (a native viewer), serve (the web viewer; prints its URL), connect URL (a "
        "viewer elsewhere). Default: the scenario's [rerun] sink (save). Every sink also "
        "writes recording.rrd",
    )
    p.add_argument("--web-port", type=int, help="serve: the web viewer's HTTP port")
    p.add_argument("--grpc-port", type=int, help="serve/spawn: the recording's gRPC port")
    p.add_argument(
        "--serve-after",
        type=_seconds,
        metavar="SECONDS",
        help="serve: keep serving the recording this long after the run (inf: until Ctrl-C); "
        "default: until Ctrl-C when stdin and stdout are a terminal, else 0",
    )
    add_network_arguments(p)
    p.add_argument(
        "--topology",
        choices=["auto", "mesh", "router"],
        default="auto",
        help="Zenoh links: mesh (peer to peer, gossip), router (the launcher routes, "
        "processes are clients), auto (mesh up to 12 vehicles)",
    )
    p.add_argument(
        "--supervise",
        choices=["fail", "continue", "restart"],
        help="what a lost vehicle does to the run (override supervision.vehicle): fail "
        "(default: stop the run, exit 1), continue (go on without it where the N-1 table "
        "says the rest converges) or restart (respawn it, realtime only)",
    )
    sec = p.add_mutually_exclusive_group()
    sec.add_argument(
        "--secure",
        dest="security",
        action="store_const",
        const="mtls",
        help="mTLS: a CA for the run, a certificate per process, the launcher as the only "
        "(TLS) router with an ACL from the graph (default whenever an endpoint leaves "
        "loopback; docs/runtime.md, Security)",
    )
    sec.add_argument(
        "--insecure",
        dest="security",
        action="store_const",
        const="none",
        help="no authentication, even on a non-loopback endpoint (anyone who reaches it joins)",
    )
    add_credential_arguments(p, "launcher")
    p.add_argument("--ready-timeout", type=positive_float, default=60.0)
    p.add_argument(
        "--quiet", action="store_true", help="no status lines (started/ready/died) and no progress"
    )
    p.add_argument("--json", action="store_true", help="print summary.json to stdout")
    p.add_argument("--force", action="store_true", help="run even if a pre-flight check FAILs")
    p.set_defaults(run=run)


def _seconds(text: str) -> float:
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0 (or inf), got {text!r}")
    return value


def _writable(runs: Path) -> bool:
    """The runs folder can take a run directory; else one line on stderr (exit 2)."""
    try:
        runs.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=runs, prefix=".probe-"):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        print(f"rallypoint up: error: --runs {runs}: cannot write there ({why})", file=sys.stderr)
        return False
    return True


async def _launch(launcher: Launcher) -> LaunchResult:
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGINT, launcher.interrupted.set)
    loop.add_signal_handler(signal.SIGTERM, launcher.interrupted.set)
    return await launcher.run()


def scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario overrides (dotted keys) ``up``'s flags stand for, as it applies them."""
    return {
        "vehicles": args.vehicles,
        "timing.duration": args.duration,
        "timing.clock": args.clock,
        "timing.time_scale": args.time_scale,
        "supervision.vehicle": args.supervise,
        "processes.vehicles_per_process": args.pack,
        **network_overrides(args),
    }


def run(args: argparse.Namespace) -> int:
    """Run the fleet; print the final table."""
    overrides = scenario_overrides(args)
    sink, url = rerun_sink(args)
    spawn_set(args.spawn)  # a bad list is refused before the scenario is loaded
    res = load_resolved(args.config, overrides)
    spawn = spawn_set(args.spawn, res.topology.n)
    chosen = sink or res.scenario.rerun.sink
    if not args.no_dashboard and "dashboard" in spawn:
        from rallypoint.dashboard.sinks import SinkError, check_sink

        try:
            if chosen != "none":
                check_sink(chosen, url or res.scenario.rerun.url)
        except SinkError as exc:
            print(f"rallypoint up: error: {exc}", file=sys.stderr)
            return 2
    if not up_gate(res, args):  # before anything is written (rallypoint check)
        return 2
    opts = LaunchOptions(
        runs_root=args.runs,
        fleet=args.fleet,
        spawn=spawn,
        listen=tuple(args.listen),
        progress=not args.quiet,
        ready_timeout=args.ready_timeout,
        topology=args.topology,
        dashboard=not args.no_dashboard,
        rerun=sink,
        rerun_url=url,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        security=args.security,
    )
    if not _writable(args.runs):
        return 2
    serve_after = args.serve_after
    if serve_after is None:
        serve_after = default_serve_after(sys.stdin.isatty(), sys.stdout.isatty())
    opts.keep_serving = chosen == "serve" and serve_after > 0
    try:
        opts.credentials = given_credentials(args, "launcher")
    except CredentialError as exc:
        print(f"rallypoint up: error: {exc}", file=sys.stderr)
        return 2
    launcher = Launcher(res, opts)
    print(
        f"rallypoint up: run {launcher.run_id}, fleet {launcher.fleet}, N = {res.topology.n}, "
        f"{res.scenario.timing.clock}",
        file=sys.stderr,
    )
    try:
        result = asyncio.run(_launch(launcher))
    except SessionError as exc:  # e.g. a connect endpoint nobody listens on
        print(f"rallypoint up: error: {exc}", file=sys.stderr)
        return 1
    except FleetNameTakenError as exc:
        print(f"rallypoint up: error: {exc}", file=sys.stderr)
        return 2
    except CredentialError as exc:
        print(f"rallypoint up: error: {exc}", file=sys.stderr)
        return 2
    if result.summary.get("security") == "none" and args.security == "none":
        print("rallypoint up: warning: --insecure: the fleet was open to anyone", file=sys.stderr)
    try:
        _print_result(result, as_json=args.json)
    except BaseException:
        if launcher.serving is not None:  # never leave a server behind
            stop_serving(launcher.serving, result.run_dir)
        raise
    url = launcher.viewer_url()
    if launcher.serving is not None and url is not None:
        keep_serving(launcher.serving, url, result.run_dir, serve_after, sys.stderr)
    return result.exit_code


def _print_result(result: LaunchResult, *, as_json: bool) -> None:
    from rallypoint.report.fleet_table import render_fleet_summary

    if as_json:
        import json

        from rallypoint.report.summary import json_safe

        print(json.dumps(json_safe(result.summary), indent=2), flush=True)
    else:
        print(render_fleet_summary(result.summary, result.run_dir), flush=True)


def up_supports(flag: str) -> bool:
    """Whether this installation's ``rallypoint up`` has ``flag`` (e.g. ``--no-dashboard``)."""
    parser = argparse.ArgumentParser(prog="rallypoint")
    sub = parser.add_subparsers()
    add_parser(sub)
    return any(flag in a.option_strings for a in sub.choices["up"]._actions)
