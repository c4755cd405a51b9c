"""`rallypoint design CONFIG [--json] [--n-minus-1]`: gains, spectra, margins, stop point, N−1."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rallypoint.cli.common import (
    add_network_arguments,
    load_resolved,
    network_overrides,
    positive_float,
)
from rallypoint.model.vehicle_loss import N_MINUS_1_AUTO_LIMIT
from rallypoint.report.design_checks import design_checks
from rallypoint.report.design_report import design_report, render_design
from rallypoint.report.stop_report import DEFAULT_SAMPLES
from rallypoint.report.summary import json_safe

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "design",
        help="design and certify the gains; report margins and the predicted stop point",
        description="Design the consensus and observer gains for a scenario, certify every "
        "mode, and report spectra, the largest stable sample period, the delay margin in "
        "periods and where the fleet will stop. The N-1 table checks, for each single-vehicle "
        "loss, whether the survivors stay connected (H > 0) and stay certified by the same "
        f"gains; it is computed by default only for N <= {N_MINUS_1_AUTO_LIMIT}. For a user "
        "law (controller = 'module:Name' or 'path/law.py:Name') it prints the law, its [law] "
        "parameters, its design(fleet) hook's output and its own predict(fleet), if any; the "
        "paper law's margins, certification and N-1 table are not computed for it.",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--sample-period", type=positive_float, help="override timing.sample_period [s]")
    p.add_argument("--no-delay-margin", action="store_true", help="skip the delay-margin search")
    p.add_argument(
        "--n-minus-1",
        action="store_true",
        help=f"compute the N-1 table (one row per lost vehicle) also for N > {N_MINUS_1_AUTO_LIMIT}"
        ", where it is skipped by default to keep design fast",
    )
    p.add_argument(
        "--stop-samples",
        type=int,
        default=DEFAULT_SAMPLES,
        help="lockstep runs behind the stop point's distribution under random faults "
        f"(default {DEFAULT_SAMPLES}; 0 skips it)",
    )
    add_network_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print the design report; exit 0."""
    if args.stop_samples < 0:
        print("rallypoint design: error: --stop-samples: expected an int >= 0", file=sys.stderr)
        return 2
    overrides = {"timing.sample_period": args.sample_period, **network_overrides(args)}
    res = load_resolved(args.config, overrides)
    rep = design_report(
        res,
        with_delay_margin=not args.no_delay_margin,
        with_n_minus_1=args.n_minus_1 or None,
        stop_samples=args.stop_samples,
    )
    print(json.dumps(json_safe(rep), indent=2) if args.json else render_design(rep))
    margins = None
    if not args.no_delay_margin:  # every policy's margin, as design computed them
        margins = rep.get("delay_margins") or {"hold": rep["delay_margin_periods"]}
    checks = design_checks(
        res,
        margins=margins,
        max_stable=rep["max_stable_sample_period"],
        quick=args.no_delay_margin,
    )
    for c in checks:
        if c.status != "ok":  # the same warnings `rallypoint check` and `up` print
            print(f"rallypoint design: {c.line()}", file=sys.stderr)
    return 0
