"""`rallypoint up`'s command line on the one-process host (test helper).

``host_up(scenario, *flags)`` reads the same flags as ``up`` (the same parser, the same
scenario overrides: cli/up_cmd.scenario_overrides) and runs the fleet's real nodes in this
process (fleet/in_process.py): a lockstep scenario on the in-memory bus, a realtime one
under a virtual clock. The summary is summary.json's body and verdict, from the report code
``up`` uses; the exit code is the verdict's. What it does not cross is the process
boundary: no interpreter start-up, no Zenoh session, no wall clock — the tests that are about
those run ``up`` itself (tests/fleet_run.py).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

import numpy as np

from rallypoint.cli.main import build_parser
from rallypoint.cli.up_cmd import scenario_overrides
from rallypoint.fleet.in_process import InProcessRun, run_in_process, run_virtual_realtime
from rallypoint.report.verdict import Verdict
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config

#: ``up`` flags that change only how the product runs, never what the fleet does
_PROCESS_ONLY = ("--no-dashboard", "--quiet", "--force", "--json", "--insecure")


@dataclass
class HostRun:
    """One finished run on the one-process host, shaped like tests/fleet_run.FleetRun."""

    code: int
    summary: dict[str, Any]
    run: InProcessRun
    res: Resolved

    def truth(self) -> dict[str, np.ndarray]:
        """The truth as truth.npz holds it (k, x, v)."""
        return {"k": self.run.k, "x": self.run.x, "v": self.run.v}


def resolved_up(scenario: str, *flags: str) -> Resolved:
    """The resolved scenario ``rallypoint up SCENARIO FLAGS...`` would run."""
    argv = ["up", config(scenario), *(f for f in flags if f not in _PROCESS_ONLY)]
    args = build_parser().parse_args(argv)
    overrides = {k: v for k, v in scenario_overrides(args).items() if v is not None}
    return resolve(load_scenario(args.config, overrides))


def host_up(scenario: str, *flags: str, **kw: Any) -> HostRun:
    """Run what ``rallypoint up SCENARIO FLAGS...`` runs, on the one-process host.

    ``kw`` goes to :func:`~rallypoint.fleet.in_process.run_in_process` (``fault``,
    ``rogue``, ``kill``, ``fail_fast``).
    """
    res = resolved_up(scenario, *flags)
    if res.scenario.timing.clock == "lockstep":
        run = asyncio.run(run_in_process(res, **kw))
    else:
        run = run_virtual_realtime(res, **kw)
    summary = run.summary
    code = Verdict(summary["verdict"], summary["verdict_reason"]).exit_code
    return HostRun(code, summary, run, res)
