"""A secure fleet on hosts that are really apart: three Linux network namespaces.

The test builds its own little network and nothing outside it: four namespaces — a
"switch" holding a bridge, and three hosts each joined to it by a veth pair, with
addresses from a private range that exist only inside those namespaces. Host A runs the
launcher (the TLS router, with the ACL) and the physics; hosts B and C run the vehicles,
started by hand with `rallypoint vehicle --connect tls/<A>:<port> --credentials DIR`.
Everything is torn down by the fixture's finalizer, even when the test fails. Needs root
and `ip netns`; skipped otherwise (docs/runtime.md, "Hosts that are really apart").
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rallypoint.fleet.procs import stop_all
from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config

pytestmark = pytest.mark.slow
CLI = [sys.executable, "-m", "rallypoint.cli.main"]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


@dataclass
class Hosts:
    """Three namespaces, each with one address on the shared bridge."""

    names: dict[str, str]  # host letter -> namespace
    addresses: dict[str, str]  # host letter -> IPv4 address

    def exec(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.names[host]]


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    if shutil.which("ip") is None:
        return "needs iproute2's `ip`"
    probe = f"rpprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"`ip netns add` is unavailable here: {getattr(exc, 'stderr', exc)}".strip()
    _ip("netns", "del", probe)
    return None


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    reason = _why_not()
    if reason is not None:
        pytest.skip(reason)
    tag = f"{os.getpid() % 10000}{random.randrange(100)}"
    switch = f"rpsw{tag}"
    names = {h: f"rp{h}{tag}" for h in "abc"}
    net = f"10.{random.randrange(64, 250)}.{random.randrange(1, 250)}"
    addresses = {h: f"{net}.{i + 1}" for i, h in enumerate("abc")}
    made: list[str] = []
    try:
        for ns in (switch, *names.values()):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", switch, "link", "set", "br0", "up")
        for h, ns in names.items():
            # Both ends are created inside the switch namespace; one then moves to its host.
            _ip("-n", switch, "link", "add", f"p{h}", "type", "veth", "peer", "name", "eth0")
            _ip("-n", switch, "link", "set", "eth0", "netns", ns)
            _ip("-n", switch, "link", "set", f"p{h}", "master", "br0")
            _ip("-n", switch, "link", "set", f"p{h}", "up")
            _ip("-n", ns, "addr", "add", f"{addresses[h]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
        yield Hosts(names, addresses)
    finally:
        for ns in reversed(made):  # deleting a namespace deletes its veth ends and bridge
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not [ns for ns in made if ns in left], f"namespaces left behind: {left}"


_IMPOSTOR = """
import json, sys, time, threading
from pathlib import Path
from rallypoint.runtime.session import ZenohSettings, open_session
from rallypoint.runtime.tls import read_credentials
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import StopMsg
creds_dir, endpoint, fleet, done = Path(sys.argv[1]), sys.argv[2], sys.argv[3], Path(sys.argv[4])
keys = Keys(fleet)
c = read_credentials(creds_dir / "vehicle-2.crt", creds_dir / "vehicle-2.key", creds_dir / "ca.crt")
s = open_session(ZenohSettings(mode="client", connect=(endpoint,), extra=c.client_extra(5)))
counts = {"truth": 0, "estimate-3": 0, "estimate-1": 0}
lock = threading.Lock()
def counter(name):
    def on(_sample):
        with lock:
            counts[name] += 1
    return on
subs = [s.declare_subscriber(keys.truth, counter("truth")),
        s.declare_subscriber(keys.estimate(3), counter("estimate-3")),
        s.declare_subscriber(keys.estimate(1), counter("estimate-1"))]
print("impostor ready", flush=True)
deadline = time.monotonic() + 150
while not list(done.glob("*/summary.json")) and time.monotonic() < deadline:
    s.put(keys.stop, encode(StopMsg("forged")))
    time.sleep(0.05)
s.close()
print(json.dumps(counts), flush=True)
"""


def test_secure_fleet_over_three_namespaces_equals_reference(tmp_path: Path, hosts: Hosts) -> None:
    port = 17447
    endpoint = f"tls/{hosts.addresses['a']}:{port}"
    fleet = f"netns{time.time_ns() % 10**8}"
    scenario = config("paper-leaderless")
    runs = tmp_path / "runs"
    clock = ["--clock", "lockstep", "--duration", "3"]
    log = (tmp_path / "procs.log").open("w")
    procs: list[subprocess.Popen[bytes]] = []

    def start(host: str, argv: list[str], out: int | None = None) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(
            [*hosts.exec(host), *argv], stdout=out or log, stderr=log, cwd=tmp_path
        )
        procs.append(p)
        return p

    try:
        launcher = start(
            "a",
            [
                *CLI,
                "up",
                scenario,
                "--secure",
                "--listen",
                endpoint,
                "--spawn",
                "physics",
                "--fleet",
                fleet,
                *clock,
                "--no-dashboard",
                "--runs",
                str(runs),
                "--quiet",
                # At a load average of ~20 the processes took over 60 s to come up; the
                # launcher then gave up and removed the credentials before they read them.
                "--ready-timeout",
                "240",
            ],
        )
        deadline = time.monotonic() + 120
        creds = None
        while creds is None and time.monotonic() < deadline and launcher.poll() is None:
            found = list(runs.glob("*/credentials/vehicle-5.key"))
            creds = found[0].parent if found else None
            time.sleep(0.1)
        assert creds is not None, (tmp_path / "procs.log").read_text()[-2000:]
        impostor = start(
            "c",
            [sys.executable, "-c", _IMPOSTOR, str(creds), endpoint, fleet, str(runs)],
            out=subprocess.PIPE,
        )
        for i in range(1, 6):
            start(
                "b" if i <= 2 else "c",
                [
                    *CLI,
                    "vehicle",
                    "--config",
                    scenario,
                    "--fleet",
                    fleet,
                    *clock,
                    "--id",
                    str(i),
                    "--connect",
                    endpoint,
                    "--credentials",
                    str(creds),
                ],
            )
        launcher_code = launcher.wait(timeout=180)
        out, _ = impostor.communicate(timeout=60)
        vehicle_codes = [p.wait(timeout=60) for p in procs[2:]]
    finally:
        stop_all(procs, grace_s=3.0)
        for p in procs:  # the impostor's pipe (closed already after communicate())
            if p.stdout is not None:
                p.stdout.close()
        log.close()
    text = (tmp_path / "procs.log").read_text()
    run_dir = next(runs.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["died"] == [] and summary["security"] == "mtls", text[-3000:]
    assert launcher_code == 1 and vehicle_codes == [0] * 5, text[-3000:]  # 3 s: not settled
    assert summary["steps_seen"] == 301  # every step, through the forged stops
    with np.load(run_dir / "truth.npz") as truth:
        x = truth["x"]
    res = resolve(load_scenario(scenario, {"timing.duration": 3.0}))
    ref = simulate_sampled(res.law, res.topology, res.initial, 3.0).trajectory
    np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
    counts = json.loads(out.decode().strip().splitlines()[-1])
    # vehicle-2's certificate on host C hears its neighbour, but not the truth nor vehicle 3
    assert counts["estimate-1"] > 0 and counts["truth"] == 0 and counts["estimate-3"] == 0
    assert not (run_dir / "credentials").exists()  # the keys went with the run
