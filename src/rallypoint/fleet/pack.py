"""Several vehicles in one OS process: one Zenoh session, one event loop, K vehicle nodes.

    python -m rallypoint.fleet.pack --brief runs/<id>/vehicle-1.json --brief .../vehicle-2.json

Each vehicle node keeps its own keys, liveliness token, receiver-side impairment, health
and log lines (:class:`~rallypoint.runtime.shared_transport.SharedTransport`); they share
the process's session, its Zenoh thread pools and its links to the fleet, which is what a
process per vehicle pays N times over (docs/runtime.md, "Hosts"). The briefs must be
vehicles of one run. The process exits with the worst of its vehicles' exit codes; a stop
(the launcher's, SIGINT or SIGTERM) stops them all, and so does one vehicle that fails
(its law or a handler raised): the process then exits 1 at once, as one vehicle's process
would, instead of running on with a vehicle whose token is gone (which the launcher would
have to read as a hang). ``rallypoint up --pack K`` starts these processes itself
(:mod:`rallypoint.fleet.packing`); a ``[[faults]]`` kill, exit or hang a vehicle does to
itself acts on the whole process.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from collections.abc import Callable, Sequence

from rallypoint.fleet.programs import _die_with_launcher, exit_as_decided
from rallypoint.runtime.briefs import BriefError, VehicleBrief, read_brief
from rallypoint.runtime.participant import exit_code_for
from rallypoint.runtime.session import SessionError, ZenohNode, use_fleet_zenoh_runtime
from rallypoint.runtime.shared_transport import PackHub, SharedTransport
from rallypoint.runtime.vehicle_node import VehicleNode

__all__ = ["main", "read_pack", "run_pack"]


def read_pack(paths: Sequence[str]) -> list[VehicleBrief]:
    """The vehicle briefs of one run (BriefError naming the file that does not fit)."""
    briefs: list[VehicleBrief] = []
    for path in paths:
        brief = read_brief(path)
        if not isinstance(brief, VehicleBrief):
            raise BriefError(f"{path}: kind: expected a VehicleBrief (a pack holds vehicles)")
        if briefs and (brief.run.fleet, brief.run.run_token) != (
            briefs[0].run.fleet,
            briefs[0].run.run_token,
        ):
            raise BriefError(f"{path}: run: expected a vehicle of the same run as {paths[0]}")
        if any(b.id == brief.id for b in briefs):
            raise BriefError(f"{path}: id: vehicle {brief.id} is in the pack twice")
        briefs.append(brief)
    if not briefs:
        raise BriefError("expected at least one --brief FILE")
    return briefs


async def run_pack(briefs: Sequence[VehicleBrief]) -> int:
    """Run the vehicles on one session until each is done; the worst exit code."""
    loop = asyncio.get_running_loop()
    reasons: dict[int, str] = {}
    tasks: dict[int, asyncio.Task[int]] = {}

    def stopper(i: int) -> Callable[[str], None]:
        def stop(why: str) -> None:
            reasons.setdefault(i, why)
            tasks[i].cancel()

        return stop

    def code_of(i: int, task: asyncio.Task[int]) -> int:
        if task.cancelled():
            return exit_code_for(reasons.get(i))
        if task.exception() is not None:
            return 1
        return task.result()

    def stop_all(why: str) -> None:
        for i, task in tasks.items():
            reasons.setdefault(i, why)
            task.cancel()

    def on_done(i: int) -> Callable[[asyncio.Task[int]], None]:
        def done(task: asyncio.Task[int]) -> None:
            code = code_of(i, task)
            if code not in (0, 130) and any(not t.done() for t in tasks.values()):
                print(
                    f"rallypoint pack: vehicle {i} ended with code {code}: stopping the others",
                    file=sys.stderr,
                    flush=True,
                )
                stop_all(f"vehicle {i} of this process ended with code {code}")

        return done

    async with ZenohNode(briefs[0].run.zenoh_settings()) as node:
        hub = PackHub(node, loop)
        for b in briefs:
            vehicle = VehicleNode(b, stopper(b.id), SharedTransport(node, hub))
            tasks[b.id] = asyncio.ensure_future(vehicle.run_async())
            tasks[b.id].add_done_callback(on_done(b.id))

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop_all, sig.name)
        await asyncio.gather(*tasks.values(), return_exceptions=True)
    for i, task in tasks.items():
        if not task.cancelled() and task.exception() is not None:
            print(f"rallypoint pack: vehicle {i}: {task.exception()!r}", file=sys.stderr)
    return max(code_of(i, task) for i, task in tasks.items())


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, read the briefs, run the pack; exit 2 with one line on bad input."""
    p = argparse.ArgumentParser(
        prog="rallypoint pack", description="Run several vehicles in one process."
    )
    p.add_argument("--brief", action="append", default=[], help="a vehicle's brief (repeat)")
    args = p.parse_args(argv)
    try:
        briefs = read_pack(args.brief)
    except BriefError as exc:
        print(f"rallypoint pack: error: {exc}", file=sys.stderr)
        return 2
    if not _die_with_launcher():
        print("rallypoint pack: error: the launcher is gone; not starting", file=sys.stderr)
        return 1
    use_fleet_zenoh_runtime()
    try:
        return exit_as_decided(asyncio.run(run_pack(briefs)))
    except BriefError as exc:  # a vehicle's law cannot be loaded or built
        print(f"rallypoint pack: error: {exc}", file=sys.stderr)
        return 2
    except SessionError as exc:
        print(f"rallypoint pack: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
