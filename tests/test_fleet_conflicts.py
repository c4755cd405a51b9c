"""An open fleet that says it was contradicted, over real Zenoh (issue 23, item 3).

A rogue Zenoh session joins an open (``--insecure``) fleet of real processes and races
vehicle 3's stamps with other values: its estimates on a realtime fleet, its controls on a
lockstep one. The run exits 1, and the verdict (and ``cause``) names the conflicting key
and the count every receiver reported in summary.json, with the remedy (``--secure``),
ahead of any convergence criterion. The logic, the stall included, is tested in one
process: tests/test_conflicts_in_process.py.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from rallypoint.runtime.session import ZenohSettings, open_session
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import ControlMsg, EstimateMsg, Message, TruthMsg
from tests.fleet_run import FleetRun, assert_no_children_left
from tests.live_up import start_up

pytestmark = pytest.mark.slow
REMEDY = "(a second sender on an open fleet: run with --secure)"


def _run_info(runs: Path, timeout: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for info in runs.glob("*/run.json"):
            time.sleep(0.1)  # written whole, once
            loaded: dict[str, Any] = json.loads(info.read_text())
            return loaded
        time.sleep(0.05)
    raise TimeoutError(f"no run.json under {runs}")


def _race(
    tmp: Path, args: list[str], key: Callable[[Keys], str], forged: Callable[[int], Message]
) -> tuple[FleetRun, int]:
    """`up paper-leaderless ARGS --insecure` with a rogue session publishing ``forged(k)``
    for the stamps k..k+2 the fleet is at (heard from the truth) until the run ends."""
    live = start_up(tmp, "paper-leaderless", "--no-dashboard", "--insecure", *args)
    sent = 0
    try:
        info = _run_info(live.runs)
        keys = Keys(str(info["fleet"]))
        settings = ZenohSettings(connect=tuple(info["connect"]), listen=("tcp/127.0.0.1:0",))
        rogue = open_session(settings)
        newest = {"k": -1}
        lock = threading.Lock()

        def on_truth(sample: zenoh.Sample) -> None:
            k = decode(bytes(sample.payload.to_bytes()), TruthMsg).k
            with lock:
                newest["k"] = max(newest["k"], k)

        sub = rogue.declare_subscriber(keys.truth, on_truth)
        target = key(keys)
        try:
            while live.proc.poll() is None:
                with lock:
                    k = newest["k"]
                if k >= 0:
                    for stamp in range(k, k + 3):
                        rogue.put(target, encode(forged(stamp)))
                        sent += 1
                time.sleep(0.002)
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
            rogue.close()  # type: ignore[no-untyped-call]
        run = live.finish(timeout=120)
    finally:
        live.close()
    return run, sent


def _assert_contradicted(run: FleetRun, sent: int, key: str, what: str) -> int:
    s = run.summary
    print(f"rogue sent {sent}; verdict {s['verdict']}: {s['verdict_reason']}")
    assert sent > 0, "the rogue never heard the fleet"
    assert s["security"] == "none"
    n = s["conflicts_by_key"].get(key, 0)
    assert n > 0, (s["conflicts_by_key"], run.stderr)
    assert run.code == 1 and s["verdict"] == "failed", (run.code, s["verdict_reason"])
    assert f"{n} conflicting {what} on {key} {REMEDY}" in s["verdict_reason"]
    assert s["cause"] == s["verdict_reason"]  # not only which process exited, if any did
    procs = s["processes"]
    per = [v["conflicts_by_key"].get(key, 0) for v in procs["vehicles"].values()]
    per.append(procs["physics"]["conflicts_by_key"].get(key, 0))
    assert sum(per) == n, per  # every receiver's own count reached summary.json
    assert_no_children_left(s)
    return n


def test_an_estimate_race_on_a_realtime_open_fleet_fails_naming_the_key(tmp_path: Path) -> None:
    run, sent = _race(
        tmp_path,
        ["--duration", "5"],
        lambda keys: keys.estimate(3),
        lambda k: EstimateMsg(vehicle=3, k=k, t=k * 0.01, x=100.0, v=0.0, z=(0.0,), u=0.0),
    )
    _assert_contradicted(run, sent, "vehicle/3/estimate", "estimates")
    # the neighbours of vehicle 3 (1 and 4 in the paper's graph) counted them
    vehicles = run.summary["processes"]["vehicles"]
    assert {i for i, v in vehicles.items() if v["conflicts_by_key"]} == {"1", "4"}


def test_a_control_race_on_a_lockstep_open_fleet_fails_naming_the_key(tmp_path: Path) -> None:
    run, sent = _race(
        tmp_path,
        ["--clock", "lockstep", "--duration", "10"],
        lambda keys: keys.control(3),
        lambda k: ControlMsg(vehicle=3, k=k, t=k * 0.01, u=3.0),
    )
    n = _assert_contradicted(run, sent, "vehicle/3/control", "controls")
    assert run.summary["processes"]["physics"]["conflicts_by_key"] == {"vehicle/3/control": n}
    # the physics is the one receiver of controls; no process was lost on the way
    assert run.summary["died"] == [], run.summary["died"]
