"""Argument helpers shared by the sub-commands, and the pre-flight gate ``up``, ``check``
and ``sweep`` share (below every sub-command, so none imports another for it)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from rallypoint.fleet.launch_options import Spawn, SpawnError
from rallypoint.fleet.preflight import FleetPlan, preflight
from rallypoint.report.design_checks import Check, failed, forced
from rallypoint.scenario.durations import duration_arg
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve

__all__ = [
    "add_network_arguments",
    "gate",
    "load_resolved",
    "network_overrides",
    "pack_size",
    "plan_of",
    "positive_float",
    "rerun_sink",
    "spawn_set",
    "up_gate",
]


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (val > 0 and val != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return val


def pack_size(text: str) -> int:
    """argparse type of ``--pack``: an integer >= 1 (vehicles per process)."""
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer >= 1 (vehicles per process), got {text!r}"
        ) from None
    if k < 1:
        raise argparse.ArgumentTypeError(
            f"expected an integer >= 1 (vehicles per process), got {text!r}"
        )
    return k


def load_resolved(config: str, overrides: dict[str, Any]) -> Resolved:
    """Load, validate and resolve a scenario with CLI overrides (dotted keys)."""
    scn = load_scenario(config, {k: v for k, v in overrides.items() if v is not None})
    return resolve(scn)


def add_network_arguments(p: argparse.ArgumentParser) -> None:
    """Impairment shortcuts for every link (scenario `[network]` defaults)."""
    g = p.add_argument_group("network impairment (applied at each receiver)")
    g.add_argument("--loss", type=float, help="loss probability per message, e.g. 0.2")
    g.add_argument("--burst-length", type=float, help="mean loss burst (messages; > 1: bursty)")
    g.add_argument("--delay", type=duration_arg, help="fixed delay with a unit, e.g. 30ms, 0.05s")
    g.add_argument("--jitter", type=duration_arg, help="delay jitter with a unit, e.g. 10ms")
    g.add_argument("--jitter-distribution", choices=["uniform", "normal", "exponential"])
    g.add_argument("--duplicate", type=float, help="duplication probability")
    g.add_argument("--reorder", type=float, help="reordering probability")
    g.add_argument(
        "--staleness", choices=["hold", "predict", "aligned"], help="stale-estimate policy"
    )
    g.add_argument("--seed", type=int, help="run seed (graph, states, every link's faults)")


def network_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario overrides (dotted keys) from :func:`add_network_arguments`' flags."""
    return {
        "network.loss": args.loss,
        "network.burst_length": args.burst_length,
        "network.delay": args.delay,
        "network.jitter": args.jitter,
        "network.jitter_distribution": args.jitter_distribution,
        "network.duplicate": args.duplicate,
        "network.reorder": args.reorder,
        "network.staleness": args.staleness,
        "seed": args.seed,
    }


def spawn_set(text: str, n: int | None = None) -> Spawn:
    """``--spawn``'s processes; exit 2 with one line naming the option if it names none
    (with ``n``: also a vehicle the fleet of ``n`` does not have)."""
    try:
        spawn = Spawn.parse(text)
    except SpawnError as exc:
        print(f"rallypoint up: error: --spawn: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    bad = spawn.unknown(n) if n is not None else []
    if bad:
        print(
            f"rallypoint up: error: --spawn: expected vehicle-1 to vehicle-{n} (the fleet "
            f"has {n} vehicles), got {', '.join(bad)}",
            file=sys.stderr,
        )
        raise SystemExit(2)
    return spawn


def rerun_sink(args: argparse.Namespace) -> tuple[str | None, str | None]:
    """The ``--rerun SINK [URL]`` pair, checked; SystemExit(2) with one line if bad."""
    if not args.rerun:
        return None, None
    sink, *rest = args.rerun
    choices = ("save", "spawn", "serve", "connect", "none")
    if sink not in choices or len(rest) > (1 if sink == "connect" else 0):
        print(
            f"rallypoint {getattr(args, 'command', 'up')}: error: --rerun: expected one of "
            f"{', '.join(choices)} (connect takes a URL), got {' '.join(args.rerun)!r}",
            file=sys.stderr,
        )
        raise SystemExit(2)
    return sink, rest[0] if rest else None


def plan_of(args: argparse.Namespace) -> FleetPlan:
    """The :class:`FleetPlan` of ``up``'s (or ``check``'s) parsed flags."""
    sink, url = rerun_sink(args)
    return FleetPlan(
        spawn=spawn_set(args.spawn),
        dashboard=not args.no_dashboard,
        rerun=sink,
        rerun_url=url,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        listen=tuple(args.listen),
        topology=args.topology,
        runs_root=args.runs,
        pack=getattr(args, "pack", None),
    )


def gate(checks: list[Check], prog: str, *, force: bool) -> bool:
    """Print every check that is not ok to stderr; True if the run may go on."""
    if force:
        checks = forced(checks)
    for c in checks:
        if c.status != "ok":
            print(f"{prog}: {c.line()}", file=sys.stderr)
    bad = failed(checks)
    if bad:
        names = ", ".join(c.name for c in bad)
        print(
            f"{prog}: error: pre-flight failed ({names}); nothing written. "
            "See `rallypoint check`; --force runs anyway",
            file=sys.stderr,
        )
    return not bad


def up_gate(res: Resolved, args: argparse.Namespace) -> bool:
    """``up``'s pre-flight (quick delay check); True if it may spawn."""
    return gate(preflight(res, plan_of(args), quick=True), "rallypoint up", force=args.force)
