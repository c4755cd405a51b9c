"""Argument helpers shared by the sub-commands."""

from __future__ import annotations

import argparse
from typing import Any

from rallypoint.scenario.durations import duration_arg
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (val > 0 and val != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return val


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
    g.add_argument("--staleness", choices=["hold", "predict"], help="stale-estimate policy")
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
