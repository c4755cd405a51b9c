"""`rallypoint logs [RUN] [--process NAME] [-f]`: a run's process logs (newest run by default)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from rallypoint.fleet.runs import RunLookupError, RunRecord, find_run

__all__ = ["FOLLOW_POLL_S", "add_parser", "run"]

#: How often -f looks for new output and whether the run has ended.
FOLLOW_POLL_S = 0.2


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "logs",
        help="print a run's process logs (newest run by default; -f follows it)",
        description="Print the logs of a run under --runs: RUN is a run id, a unique prefix "
        "of one or a fleet name (default: the newest run). Every process's log with a header, "
        "or one with --process (physics, leader, dashboard, vehicle-3, a pack vehicles-1-4; a "
        "packed vehicle's is its pack's log). -f keeps printing "
        "new lines until the run ends. Exit 0, 1 if there is no run, 2 for an unknown run or "
        "process.",
    )
    p.add_argument("run_ref", nargs="?", metavar="RUN", help="run id, id prefix or fleet name")
    p.add_argument(
        "--process",
        "-p",
        help="one process: physics, leader, dashboard, vehicle-N (packed: its pack's log), "
        "vehicles-A-B",
    )
    p.add_argument("--follow", "-f", action="store_true", help="follow until the run ends")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="where run dirs are")
    p.set_defaults(run=run)


def _write(text: bytes) -> None:
    sys.stdout.buffer.write(text)
    sys.stdout.flush()


def _follow(rec: RunRecord, names: list[str] | None, offsets: dict[str, int]) -> None:
    """Print what the logs gain until the launcher is gone (a new log may appear meanwhile:
    processes are spawned one after another)."""
    tagged = names is None or len(names) > 1
    while True:
        rec.finished = (rec.path / "summary.json").exists()
        running = rec.running
        logs = rec.logs
        for name, path in logs.items():
            if names is not None and name not in names:
                continue
            try:
                with path.open("rb") as f:
                    f.seek(offsets.get(name, 0))
                    chunk = f.read()
            except OSError:
                continue
            # Only whole lines: the rest is printed once its newline is written.
            end = chunk.rfind(b"\n") + 1 if running else len(chunk)
            if end <= 0:
                continue
            offsets[name] = offsets.get(name, 0) + end
            body = chunk[:end]
            if tagged:
                body = b"".join(
                    f"[{name}] ".encode() + line for line in body.splitlines(keepends=True)
                )
            _write(body)
        if not running:
            return
        time.sleep(FOLLOW_POLL_S)


def run(args: argparse.Namespace) -> int:
    """Print (or follow) the logs; exit 0, 1 without any run, 2 for a bad RUN/--process."""
    try:
        rec = find_run(args.runs, args.run_ref)
    except RunLookupError as exc:
        print(f"rallypoint logs: {exc}", file=sys.stderr)
        return 1 if args.run_ref is None else 2
    logs = rec.logs
    process = rec.log_name(args.process) if args.process is not None else None
    if args.process is not None and process is None:
        known = ", ".join(list(logs)[:8]) or "none yet"
        print(
            f"rallypoint logs: error: --process: no log {args.process!r} in run {rec.run_id} "
            f"(has: {known})",
            file=sys.stderr,
        )
        return 2
    if process is not None and process != args.process:
        # Its pack's nodes write to one log; their lines are not all prefixed by vehicle.
        print(
            f"rallypoint logs: {args.process} runs in process {process}: its log, with the "
            "lines of every vehicle it holds",
            file=sys.stderr,
        )
    names = [process] if process else None
    offsets: dict[str, int] = {}
    if args.follow:
        print(f"rallypoint logs: run {rec.run_id}", file=sys.stderr)
        _follow(rec, names, offsets)
        return 0
    for name, path in logs.items():
        if names is not None and name not in names:
            continue
        if names is None:
            _write(f"==> {name} ({path}) <==\n".encode())
        try:
            _write(path.read_bytes())
        except OSError as exc:
            print(f"rallypoint logs: {path}: {exc.strerror}", file=sys.stderr)
    return 0
