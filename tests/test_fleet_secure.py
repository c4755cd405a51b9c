"""Secure fleets as real processes: equal to the reference, impostors get nothing, and every
process that cannot authenticate exits with one line naming the endpoint and the reason.

The impostor attacks run against a live lockstep fleet with a *valid* vehicle-2 certificate
(read from its brief, as a thief on the host would): forged estimates, controls, rally
points and stops, and subscriptions to the truth and to a non-neighbour. The fleet must
still equal the reference to 1e-9 — which a single forged stop or command would break —
and the control experiment shows the same forged stop does stop an open (``none``) fleet.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from rallypoint.fleet.procs import stop_all
from rallypoint.fleet.security import FleetCA
from rallypoint.model.reference import simulate_sampled
from rallypoint.runtime.ports import free_tcp_port
from rallypoint.runtime.session import SessionError, ZenohSettings, open_session
from rallypoint.runtime.tls import Credentials, credentials_in, write_private
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import CommandMsg, ControlMsg, EstimateMsg, StopMsg, TruthMsg
from tests.fleet_run import assert_no_children_left, config, scenario_with, up
from tests.live_up import start_up

pytestmark = pytest.mark.slow
CLI = [sys.executable, "-m", "rallypoint.cli.main"]


def _reference(scenario: str, duration: float) -> np.ndarray:
    res = resolve(load_scenario(config(scenario), {"timing.duration": duration}))
    sim = simulate_sampled(
        res.law, res.topology, res.initial, duration, profile=res.profile, record_every=1
    )
    return sim.trajectory.x


def _no_private_keys_left(run_dir: Path) -> None:
    assert not (run_dir / "credentials").exists() and not (run_dir / "operator.json").exists()
    for path in run_dir.glob("*.json"):
        assert "private_key" not in path.read_text(), path


@pytest.mark.parametrize(
    ("scenario", "duration", "extra"),
    [("paper-leaderless", 6.0, ["--no-dashboard"]), ("paper-leader-follower", 4.0, [])],
)
def test_secure_lockstep_fleet_equals_reference(
    tmp_path: Path, scenario: str, duration: float, extra: list[str]
) -> None:
    run = up(
        tmp_path, scenario, "--clock", "lockstep", "--duration", str(duration), "--secure", *extra
    )
    s = run.summary
    assert s["security"] == "mtls" and s["zenoh_topology"] == "router"
    assert s["died"] == [] and s["steps_seen"] == s["steps_expected"] + 1, run.stderr
    np.testing.assert_allclose(run.truth()["x"], _reference(scenario, duration), rtol=0, atol=1e-9)
    assert (run.run_dir.stat().st_mode & 0o777) == 0o700
    assert json.loads((run.run_dir / "run.json").read_text())["connect"][0].startswith("tls/")
    _no_private_keys_left(run.run_dir)
    if scenario == "paper-leader-follower":
        # every step reached the dashboard; lockstep re-sends its last truth on a quiet
        # fleet (a loaded host), so a step may come twice
        assert s["dashboard"]["samples"]["by_kind"]["truth"] >= s["steps_seen"]
    assert_no_children_left(s)


def _stolen(run_dir: Path, brief: str) -> Credentials:
    raw = json.loads((run_dir / brief).read_text())
    creds = credentials_in(raw["run"]["zenoh"]["extra"])
    assert creds is not None
    return creds


def _wait_run(runs: Path, timeout: float = 60.0) -> tuple[Path, dict[str, object]]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for info in runs.glob("*/run.json"):
            if (info.parent / "physics.json").exists() and (
                info.parent / "vehicle-5.json"
            ).exists():
                time.sleep(0.2)
                return info.parent, json.loads(info.read_text())
        time.sleep(0.1)
    raise TimeoutError(f"no run.json under {runs}")


class Watch:
    """Samples on one key, from one session (decoded truth steps, or raw counts)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.count = 0
        self.k = -1
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.count += 1
            if str(sample.key_expr).endswith("/physics/truth"):
                self.k = decode(bytes(sample.payload.to_bytes()), TruthMsg).k


def _client(endpoint: str, creds: Credentials) -> zenoh.Session:
    extra = creds.client_extra(3.0)
    return open_session(ZenohSettings(mode="client", connect=(endpoint,), extra=extra))


def _attack(session: zenoh.Session, keys: Keys, k: int) -> None:
    z = np.zeros(2)
    for step in range(k, k + 40):
        session.put(keys.estimate(3), encode(EstimateMsg(3, step, step * 0.01, 1e3, 0.0, z, 0.0)))
        session.put(keys.control(3), encode(ControlMsg(3, step, step * 0.01, 50.0)))
    session.put(keys.command, encode(CommandMsg(x0=999.0)))
    session.put(keys.stop, encode(StopMsg("forged")))


def test_impostors_on_a_running_secure_fleet_get_nothing(tmp_path: Path) -> None:
    scenario, duration = "paper-leader-follower", 34.0
    live = start_up(
        tmp_path, scenario, "--clock", "lockstep", "--duration", str(duration), "--secure"
    )
    proc, runs = live.proc, live.runs
    sessions: list[zenoh.Session] = []
    try:
        run_dir, info = _wait_run(runs)
        endpoint, keys = str(info["connect"][0]), Keys(str(info["fleet"]))  # type: ignore[index]
        # Without a certificate, or with one from another CA: no session at all.
        for creds in (
            Credentials(FleetCA("x").ca_pem, "", ""),
            FleetCA("y").credentials("vehicle-2"),
        ):
            with pytest.raises(SessionError):
                _client(endpoint, creds)
        observer = _client(endpoint, _stolen(run_dir, "dashboard.brief.json"))
        sessions.append(observer)
        progress = Watch(observer, keys.truth)
        stolen = _stolen(run_dir, "vehicle-2.json")
        thief = _client(endpoint, stolen)
        # A second session listens: a session hears its own puts locally, not via the router.
        ear = _client(endpoint, stolen)
        sessions += [thief, ear]
        truth, far = Watch(ear, keys.truth), Watch(ear, keys.estimate(3))
        near = Watch(ear, keys.estimate(1))  # a neighbour: must arrive
        deadline = time.monotonic() + 60
        while progress.k < 200 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert progress.k >= 200, "the secure fleet did not start"
        for _ in range(5):
            _attack(thief, keys, progress.k)
            time.sleep(0.3)
        _, err = live.communicate(timeout=240)
    finally:
        for s in sessions:
            s.close()  # type: ignore[no-untyped-call]
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert truth.count == 0 and far.count == 0 and near.count > 0
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["died"] == [] and s["interrupted"] is False, err
    assert s["steps_seen"] == s["steps_expected"] + 1
    with np.load(run_dir / "truth.npz") as t:
        np.testing.assert_allclose(t["x"], _reference(scenario, duration), rtol=0, atol=1e-9)
    assert s["rejects_total"] == 0  # nothing forged even reached a decoder
    _no_private_keys_left(run_dir)


def test_without_security_a_forged_command_moves_the_fleet(tmp_path: Path) -> None:
    # The control experiment: on an open fleet anyone may command the rally point (the
    # operator's job), and that forgery takes effect; a forged stop does not (only the
    # launcher, holding the run's token, may stop a run: runtime/trust.py).
    live = start_up(
        tmp_path,
        "paper-leader-follower",
        "--clock",
        "lockstep",
        "--duration",
        "34",
        "--insecure",
        "--no-dashboard",
    )
    proc, runs = live.proc, live.runs
    try:
        run_dir, info = _wait_run(runs)
        keys = Keys(str(info["fleet"]))
        settings = ZenohSettings(connect=tuple(info["connect"]), listen=("tcp/127.0.0.1:0",))  # type: ignore[arg-type]
        impostor = open_session(settings)
        progress = Watch(impostor, keys.truth)  # and an open fleet shows anyone its truth
        deadline = time.monotonic() + 60
        while progress.k < 200 and time.monotonic() < deadline:
            time.sleep(0.05)
        for _ in range(3):
            impostor.put(keys.command, encode(CommandMsg(x0=12.5)))
            impostor.put(keys.stop, encode(StopMsg("forged")))
            time.sleep(0.2)
        impostor.close()  # type: ignore[no-untyped-call]
        live.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    s = json.loads((run_dir / "summary.json").read_text())
    assert progress.count > 0
    assert s["predicted_agreement"] == 12.5  # the forged rally point was obeyed
    assert s["steps_seen"] == s["steps_expected"] + 1  # the forged stop was not


# --- fail closed --------------------------------------------------------------------------


def _pem_files(tmp: Path, creds: Credentials, name: str) -> list[str]:
    (tmp / f"{name}-ca.crt").write_text(creds.ca_pem)
    (tmp / f"{name}.crt").write_text(creds.cert_pem)
    write_private(tmp / f"{name}.key", creds.key_pem)
    return [
        "--cert",
        str(tmp / f"{name}.crt"),
        "--key",
        str(tmp / f"{name}.key"),
        "--ca",
        str(tmp / f"{name}-ca.crt"),
    ]


def _vehicle(tmp: Path, endpoint: str, *args: str) -> tuple[int, str, float]:
    """Run a hand-started vehicle; (exit code, stderr, seconds it tried to join)."""
    scenario = scenario_with(tmp, "paper-leaderless", "[security]\nconnect_timeout = 2.0")
    argv = [
        *CLI,
        "vehicle",
        "--config",
        scenario,
        "--fleet",
        "fc",
        "--id",
        "1",
        "--connect",
        endpoint,
        *args,
    ]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    # Measured by the process from its attempt to join to the error, not counting the
    # interpreter's and the scenario's start-up (seconds on a loaded 2-core machine).
    waited = re.search(r"\(after (\d+\.\d) s\)", p.stderr)
    return p.returncode, p.stderr.strip(), float(waited.group(1)) if waited else 0.0


def test_hand_started_vehicle_fails_closed(tmp_path: Path) -> None:
    timeout = 2.0
    ca = FleetCA("fc")
    own = _pem_files(tmp_path, ca.credentials("vehicle-1"), "own")
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    # Missing certificate: refused before any connection.
    code, err, _ = _vehicle(tmp_path, endpoint)
    assert code == 2 and "needs --cert/--key/--ca" in err and len(err.splitlines()) == 1
    code, err, waited = _vehicle(tmp_path, endpoint, *own)  # the router is down
    assert code == 1 and 0 < waited < timeout + 1.0, err
    assert err.splitlines()[-1] == (
        f"rallypoint vehicle: error: cannot join the fleet (after {waited:.1f} s): no router at "
        f"{endpoint} (Connection refused)"
    )
    router_creds = ca.credentials("router")
    r = open_session(
        ZenohSettings(mode="router", listen=(endpoint,), extra=router_creds.router_extra(None))
    )
    try:
        foreign = FleetCA("other").credentials("vehicle-1")
        code, err, waited = _vehicle(tmp_path, endpoint, *_pem_files(tmp_path, foreign, "foreign"))
        assert code == 2 and "is not trusted" in err and endpoint in err, err
        assert len(err.splitlines()) == 1 and 0 < waited < timeout + 1.0
        mixed = Credentials(ca.ca_pem, foreign.cert_pem, foreign.key_pem)
        code, err, waited = _vehicle(tmp_path, endpoint, *_pem_files(tmp_path, mixed, "mixed"))
        assert code == 2 and "refused our certificate" in err and waited < timeout + 1.0, err
    finally:
        r.close()  # type: ignore[no-untyped-call]


def test_up_refuses_an_open_endpoint_unless_insecure(tmp_path: Path) -> None:
    argv = [*CLI, "up", config("paper-leaderless"), "--runs", str(tmp_path / "runs"), "--quiet"]
    p = subprocess.run(
        [*argv, "--listen", "tcp/0.0.0.0:7447"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and "not a tls/ endpoint" in p.stderr
    assert "Traceback" not in p.stderr
    p = subprocess.run(
        [*argv, "--secure", "--topology", "mesh"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and "--topology mesh" in p.stderr


def test_compose_wiring_secure_router_elsewhere_equals_reference(tmp_path: Path) -> None:
    # docker/compose.yaml without Docker: `rallypoint certs`, a router with the ACL, and the
    # launcher, physics and vehicles each started by hand with only its own certificate.
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    fleet = f"compose{time.time_ns() % 10**8}"
    scenario = config("paper-leaderless")
    secrets = tmp_path / "secrets"
    made = subprocess.run(
        [*CLI, "certs", scenario, "--fleet", fleet, "--out", str(secrets)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr

    def creds(name: str) -> list[str]:
        return [
            "--cert",
            str(secrets / f"{name}.crt"),
            "--key",
            str(secrets / f"{name}.key"),
            "--ca",
            str(secrets / "ca.crt"),
        ]

    env = {**os.environ, "RALLYPOINT_CONNECT": endpoint, "RALLYPOINT_MODE": "client"}
    common = ["--config", scenario, "--fleet", fleet, "--clock", "lockstep", "--duration", "3"]
    log = (tmp_path / "procs.log").open("w")
    procs: list[subprocess.Popen[bytes]] = []

    def start(argv: list[str]) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(argv, env=env, stdout=log, stderr=log, cwd=tmp_path)
        procs.append(p)
        return p

    try:
        start(
            [
                *CLI,
                "router",
                "--listen",
                endpoint,
                "--config",
                scenario,
                "--fleet",
                fleet,
                *creds("router"),
            ]
        )
        time.sleep(1.0)
        launcher = start(
            [
                *CLI,
                "up",
                scenario,
                "--spawn",
                "none",
                "--fleet",
                fleet,
                "--secure",
                "--clock",
                "lockstep",
                "--duration",
                "3",
                "--runs",
                str(tmp_path / "runs"),
                "--quiet",
                *creds("launcher"),
            ]
        )
        hand = [start([*CLI, "physics", *common, *creds("physics")])]
        hand += [
            start([*CLI, "vehicle", *common, "--id", str(i), *creds(f"vehicle-{i}")])
            for i in range(1, 6)
        ]
        launcher_code = launcher.wait(timeout=180)
        codes = [p.wait(timeout=60) for p in hand]
    finally:
        stop_all(procs, grace_s=3.0)
        log.close()
    text = (tmp_path / "procs.log").read_text()
    assert codes == [0] * 6, text[-3000:]
    run_dir = next((tmp_path / "runs").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert launcher_code == 1 and summary["died"] == [] and summary["security"] == "mtls"
    with np.load(run_dir / "truth.npz") as truth:
        np.testing.assert_allclose(truth["x"], _reference(scenario, 3.0), rtol=0, atol=1e-9)
