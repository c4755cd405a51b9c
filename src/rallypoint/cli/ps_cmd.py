"""`rallypoint ps`: the fleets running now (from runs/*/run.json and the launchers' pids)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rallypoint.fleet.runs import describe_started, list_runs, ps_rows

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "ps",
        help="list the running fleets: run id, fleet, scenario, clock, start, pid, processes, "
        "packs",
        description="List the runs under --runs whose launcher (`rallypoint up`) is still "
        "running: run id, fleet name, scenario, clock, start time, the launcher's pid, "
        "how many of the run's processes are alive and, packed (--pack), its pack processes "
        "and their vehicles (vehicles-1-4). Exit 0 if one is listed, 1 if none is "
        "running.",
    )
    p.add_argument("--runs", type=Path, default=Path("runs"), help="where run dirs are")
    p.add_argument("--all", action="store_true", help="finished runs too")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(run=run)


def _packs(packs: dict[str, list[int]]) -> str:
    """``8x25``: 8 pack processes of up to 25 vehicles (``-``: a process per vehicle)."""
    if not packs:
        return "-"
    return f"{len(packs)}x{max(len(ids) for ids in packs.values())}"


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("RUN", "FLEET", "SCENARIO", "CLOCK", "STARTED", "PID", "ALIVE", "STATE", "PACKS")
    body = [
        (
            r["run_id"],
            r["fleet"] or "-",
            r["scenario"] or "-",
            r["clock"] or "-",
            describe_started(r["started"]),
            str(r["pid"] or "-"),
            f"{r['processes_alive']}/{r['processes']}",
            "running" if r["running"] else "done",
            _packs(r["packs"]),
        )
        for r in rows
    ]
    widths = [max(len(row[i]) for row in (head, *body)) for i in range(len(head))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
        for row in (head, *body)
    )


def run(args: argparse.Namespace) -> int:
    """Print the running fleets; exit 0, or 1 (one line on stderr) if there is none."""
    runs = list_runs(args.runs)
    if not args.all:
        runs = [r for r in runs if r.running]
    rows = ps_rows(runs)
    if args.json:
        print(json.dumps(rows, indent=2))
    elif rows:
        print(_table(rows))
    if not rows:
        what = "run" if args.all else "running fleet"
        print(f"rallypoint ps: no {what} under {args.runs}/", file=sys.stderr)
        return 1
    return 0
