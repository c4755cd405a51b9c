"""`rallypoint design CONFIG [--json]`: gains, spectra, margins and the predicted stop point."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rallypoint.cli.common import load_resolved, positive_float
from rallypoint.report.design_checks import design_checks
from rallypoint.report.design_report import design_report, render_design
from rallypoint.report.summary import json_safe


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "design",
        help="design and certify the gains; report margins and the predicted stop point",
        description="Design the consensus and observer gains for a scenario, certify every "
        "mode, and report spectra, the largest stable sample period, the delay margin in "
        "periods and where the fleet will stop.",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--sample-period", type=positive_float, help="override timing.sample_period [s]")
    p.add_argument("--no-delay-margin", action="store_true", help="skip the delay-margin search")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print the design report; exit 0."""
    res = load_resolved(args.config, {"timing.sample_period": args.sample_period})
    rep = design_report(res, with_delay_margin=not args.no_delay_margin)
    print(json.dumps(json_safe(rep), indent=2) if args.json else render_design(rep))
    margins = {"hold": rep["delay_margin_periods"]} if not args.no_delay_margin else None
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
