"""Multi-host wiring without Docker: a Zenoh router, and every process — launcher, physics,
vehicles, each started by hand as `docker/compose.yaml` does — in client mode, connected only
to the router (endpoints from the environment)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rallypoint.fleet.procs import stop_all
from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint, wait_for_listener
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config, pid_alive

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-m", "rallypoint.cli.main"]


def test_fleet_through_a_router_with_processes_started_by_hand(tmp_path: Path) -> None:
    port = free_tcp_port()
    fleet = f"router-{time.time_ns() % 10**9}"
    scenario = config("paper-leaderless")
    env = {**os.environ, "RALLYPOINT_CONNECT": loopback_endpoint(port), "RALLYPOINT_MODE": "client"}
    common = ["--config", scenario, "--fleet", fleet, "--clock", "lockstep", "--duration", "3"]
    log = (tmp_path / "procs.log").open("w")
    procs: list[subprocess.Popen[bytes]] = []

    def start(argv: list[str], use_env: bool = True) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(
            argv, env=env if use_env else None, stdout=log, stderr=log, cwd=tmp_path
        )
        procs.append(p)
        return p

    try:
        router = start([*CLI, "router", "--listen", loopback_endpoint(port)], use_env=False)
        # Clients started before the router listens would retry their connect on their own
        # schedule (or give up): start them once it accepts connections.
        try:
            wait_for_listener(port, timeout=30.0)
        except TimeoutError:
            router_code = router.poll()
            raise AssertionError(
                f"router (exit {router_code}) not listening on {port}:\n"
                + (tmp_path / "procs.log").read_text()[-3000:]
            ) from None
        launcher = start(
            [
                *CLI,
                "up",
                scenario,
                "--spawn",
                "none",
                "--fleet",
                fleet,
                "--clock",
                "lockstep",
                "--duration",
                "3",
                "--runs",
                str(tmp_path / "runs"),
                "--quiet",
            ]
        )
        hand = [start([*CLI, "physics", *common])]
        hand += [start([*CLI, "vehicle", *common, "--id", str(i)]) for i in range(1, 6)]
        launcher_code = launcher.wait(timeout=120)
        codes = [p.wait(timeout=60) for p in hand]
    finally:
        stop_all(procs, grace_s=3.0)
        log.close()
    assert codes == [0] * 6, (tmp_path / "procs.log").read_text()[-3000:]
    run_dir = next((tmp_path / "runs").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    # 3 s is too short to settle (exit 1), but every step was run and seen.
    assert launcher_code == 1 and summary["died"] == []
    assert summary["steps_seen"] == 301
    with np.load(run_dir / "truth.npz") as truth:
        x = truth["x"]
    res = resolve(load_scenario(scenario, {"timing.duration": 3.0}))
    ref = simulate_sampled(res.law, res.topology, res.initial, 3.0).trajectory
    np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
    assert not [p.pid for p in procs if pid_alive(p.pid)]
