"""`rallypoint check CONFIG [up's flags]`: can this machine run this fleet, as asked?

One line per check (ok / warn / FAIL with the numbers). Exit 0 when nothing FAILs, 2 when
something does (``--force`` turns FAILs into warnings). ``up`` and ``sweep`` run the same
checks through :func:`gate` before they spawn or write anything.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rallypoint.cli import up_cmd
from rallypoint.cli.common import gate, load_resolved, network_overrides, plan_of, up_gate
from rallypoint.fleet.launch_options import Spawn
from rallypoint.fleet.launcher import RUN_STOP_MAX_N, RUN_STOP_SAMPLES
from rallypoint.fleet.preflight import FleetPlan, preflight
from rallypoint.model.stop_distribution import StopDistribution
from rallypoint.report.design_checks import failed, forced
from rallypoint.report.design_report import impairment_text
from rallypoint.report.stop_report import distribution_line, stop_distributions
from rallypoint.report.summary import json_safe
from rallypoint.scenario.resolve import Resolved

__all__ = [
    "FORCE_HELP",
    "add_parser",
    "gate",
    "plan_of",
    "run",
    "sweep_gate",
    "up_gate",
    "up_overrides",
]

FORCE_HELP = "run even if a pre-flight check FAILs (rallypoint check); FAILs become warnings"


def _up_parser() -> argparse.ArgumentParser:
    sub = argparse.ArgumentParser(add_help=False).add_subparsers()
    up_cmd.add_parser(sub)
    return sub.choices["up"]


def add_parser(sub: Any) -> None:
    """Register the sub-command, with every flag of ``up`` (so a check sees what a run
    would; the flags that do not change the fleet's needs are accepted and ignored)."""
    p = sub.add_parser(
        "check",
        parents=[_up_parser()],
        conflict_handler="resolve",
        help="pre-flight: will the fleet fit this machine, and will it do what is meant?",
        description="Check, without writing or spawning anything, what `rallypoint up` with "
        "the same flags would need against what the machine has (memory, processes, open "
        "files, realtime CPU, ports, the run directory), and the scenario against its design "
        "(T_s against the largest stable one, network delay against each staleness policy's "
        "delay margin, timing.duration against the slowest mode's settling). Exit 0 unless "
        "a check FAILs, 2 if one does (--force: FAILs become warnings).",
    )
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.set_defaults(run=run)


def up_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario overrides of ``up``'s flags (as ``up`` applies them)."""
    return {
        "vehicles": args.vehicles,
        "timing.duration": args.duration,
        "timing.clock": args.clock,
        "timing.time_scale": args.time_scale,
        **network_overrides(args),
    }


def sweep_gate(res: Resolved, runs_root: Path, jobs: int, *, force: bool) -> bool:
    """``sweep``'s pre-flight: ``jobs`` fleets at once without dashboards, no delay check
    (crossing the delay margin is what a sweep is for)."""
    plan = FleetPlan(
        spawn=Spawn.parse("all,-dashboard"),
        dashboard=False,
        runs_root=runs_root,
        concurrent=jobs,
        check_delay=False,
    )
    return gate(preflight(res, plan, quick=True), "rallypoint sweep", force=force)


def _stop_distribution(res: Resolved) -> StopDistribution | None:
    """The run's policy's stop distribution under its random faults, as `up` predicts it
    (the same samples, the same size limit); None when there is none to predict."""
    if res.topology.n > RUN_STOP_MAX_N:
        return None
    policy = res.scenario.network.staleness
    dists = stop_distributions(res, samples=RUN_STOP_SAMPLES, policies=(policy,))
    return dists[policy] if dists else None


def run(args: argparse.Namespace) -> int:
    """Print the checks; exit 0, or 2 if one FAILs (unless --force)."""
    res = load_resolved(args.config, up_overrides(args))
    checks = preflight(res, plan_of(args), quick=False)
    if args.force:
        checks = forced(checks)
    code = 2 if failed(checks) else 0
    dist = _stop_distribution(res)
    if args.json:
        doc = {
            "scenario": res.scenario.name,
            "vehicles": res.topology.n,
            "controller": res.scenario.controller,
            "ok": code == 0,
            "checks": [c.to_json() for c in checks],
            "predicted_stop_distribution": dist.as_dict() if dist is not None else None,
        }
        print(json.dumps(json_safe(doc), indent=2))
    else:
        law = f", user law {res.law_name}" if res.user_law is not None else ""
        print(
            f"rallypoint check: {res.scenario.name}, N = {res.topology.n}, "
            f"{res.scenario.timing.clock}{law}"
        )
        for c in checks:
            print(c.line())
        if dist is not None:
            print(f"info   stop        {distribution_line(impairment_text(res), dist)}")
    if code:
        names = ", ".join(c.name for c in failed(checks))
        print(f"rallypoint check: FAIL ({names}); --force to run anyway", file=sys.stderr)
    return code
