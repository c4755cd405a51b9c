"""mTLS and the generated ACL at the Zenoh level: a router with the run's policy, and
processes with good, foreign, missing and misused certificates.

Every check of something refused is paired with the same thing done rightly (or without
security) arriving, so a test fails if the observer could not have seen anything anyway.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from rallypoint.fleet.acl import AccessPlan, access_control
from rallypoint.fleet.security import FleetCA
from rallypoint.runtime.ports import free_tcp_port
from rallypoint.runtime.session import SessionError, ZenohSettings, open_session
from rallypoint.runtime.tls import EXIT_CONFIG, Credentials, explain_failure, write_private

pytestmark = pytest.mark.slow
TIMEOUT = 1.5


@dataclass
class Router:
    ca: FleetCA
    endpoint: str
    prefix: str
    session: zenoh.Session

    def client(self, name: str, creds: Credentials | None = None) -> zenoh.Session:
        creds = creds or self.ca.credentials(name)
        extra = creds.client_extra(TIMEOUT)
        return open_session(ZenohSettings(mode="client", connect=(self.endpoint,), extra=extra))

    def client_extra_ca(self) -> str:
        """The CA certificate as Zenoh's base64 option wants it."""
        key = "transport/link/tls/root_ca_certificate_base64"
        return str(Credentials(self.ca.ca_pem, "", "").client_extra(1)[key])


class Heard:
    """Samples one subscription received (payloads)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.items: list[bytes] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.items.append(bytes(sample.payload.to_bytes()))


@pytest.fixture
def router() -> Iterator[Router]:
    fleet = f"sec{time.time_ns() % 10**9}"
    ca = FleetCA(fleet)
    plan = AccessPlan(
        fleet,
        {1: [2], 2: [1, 3], 3: [2], 4: [3]},
        hears_leader=frozenset({1}),
        leader=True,
        lockstep=False,
    )
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    extra = ca.credentials("router").router_extra(access_control(plan))
    session = open_session(ZenohSettings(mode="router", listen=(endpoint,), extra=extra))
    try:
        yield Router(ca, endpoint, f"rallypoint/{fleet}", session)
    finally:
        session.close()  # type: ignore[no-untyped-call]


def _settle() -> None:
    time.sleep(0.6)  # declarations travel through the router


def _close(*sessions: zenoh.Session) -> None:
    for s in sessions:
        s.close()  # type: ignore[no-untyped-call]


def _refused(router: Router, extra: dict[str, object], endpoint: str | None = None) -> float:
    t0 = time.monotonic()
    with pytest.raises(SessionError, match="failed to open"):
        open_session(
            ZenohSettings(mode="client", connect=(endpoint or router.endpoint,), extra=extra)
        )
    return time.monotonic() - t0


def test_a_process_with_the_runs_certificate_joins(router: Router) -> None:
    s = router.client("vehicle-1")
    _close(s)


def test_no_certificate_a_foreign_ca_and_plain_tcp_are_refused_within_the_timeout(
    router: Router,
) -> None:
    fail_fast = {"connect/timeout_ms": round(TIMEOUT * 1000), "connect/exit_on_failure": True}
    # The router is trusted, but we show no certificate.
    no_cert = {
        **fail_fast,
        "transport/link/tls/root_ca_certificate_base64": router.client_extra_ca(),
    }
    assert _refused(router, no_cert) < TIMEOUT + 1.0
    foreign = FleetCA("other").credentials("vehicle-1")
    assert _refused(router, foreign.client_extra(TIMEOUT)) < TIMEOUT + 1.0
    tcp = router.endpoint.replace("tls/", "tcp/")
    assert _refused(router, fail_fast, tcp) < TIMEOUT + 1.0
    # A valid certificate, but the client trusts another CA: it refuses the router.
    leaf = router.ca.issue("vehicle-1")
    distrust = Credentials(FleetCA("x").ca_pem, leaf.cert_pem, leaf.key_pem)
    assert _refused(router, distrust.client_extra(TIMEOUT)) < TIMEOUT + 1.0


def test_failures_are_explained_naming_the_endpoint(router: Router) -> None:
    foreign = FleetCA("other").credentials("vehicle-1")
    code, line = explain_failure([router.endpoint], foreign)
    assert code == EXIT_CONFIG and line.startswith(f"router at {router.endpoint} is not trusted")
    own_ca_foreign_cert = Credentials(router.ca.ca_pem, foreign.cert_pem, foreign.key_pem)
    code, line = explain_failure([router.endpoint], own_ca_foreign_cert)
    assert code == EXIT_CONFIG and "refused our certificate" in line


@pytest.mark.parametrize(
    ("key", "observer"),
    [
        ("vehicle/3/estimate", "dashboard"),
        ("vehicle/2/control", "physics"),  # its own key: must arrive (the control case)
        ("vehicle/3/control", "physics"),
        ("leader/command", "leader"),
        ("run/stop", "vehicle-1"),
        ("leader/reference", "vehicle-1"),
        ("physics/truth", "dashboard"),
    ],
)
def test_vehicle_2_can_put_only_its_own_keys(router: Router, key: str, observer: str) -> None:
    obs = router.client(observer)
    heard = Heard(obs, f"{router.prefix}/{key}")
    v2 = router.client("vehicle-2")
    _settle()
    v2.put(f"{router.prefix}/{key}", b"forged")
    time.sleep(0.4)
    _close(v2, obs)
    if key == "vehicle/2/control":
        assert heard.items == [b"forged"]  # its own control: the observer can hear v2
    else:
        assert heard.items == [], f"{key} from vehicle-2 reached {observer}"


def test_the_rightful_publisher_is_heard(router: Router) -> None:
    cases = [
        ("vehicle-3", "vehicle/3/estimate", "dashboard"),
        ("operator", "leader/command", "leader"),
        ("physics", "physics/truth", "dashboard"),
    ]
    sessions = []
    heard = []
    for _pub, key, observer in cases:
        obs = router.client(observer)
        heard.append(Heard(obs, f"{router.prefix}/{key}"))
        sessions.append(obs)
    pubs = {pub: router.client(pub) for pub, _, _ in cases}
    _settle()
    for pub, key, _ in cases:
        pubs[pub].put(f"{router.prefix}/{key}", b"ok")
    time.sleep(0.4)
    _close(*pubs.values(), *sessions)
    assert [h.items for h in heard] == [[b"ok"]] * 3


def test_vehicle_2_hears_neither_the_truth_nor_a_non_neighbour(router: Router) -> None:
    v2 = router.client("vehicle-2")
    truth = Heard(v2, f"{router.prefix}/physics/truth")
    far = Heard(v2, f"{router.prefix}/vehicle/4/estimate")
    wide = Heard(v2, f"{router.prefix}/vehicle/*/estimate")
    near = Heard(v2, f"{router.prefix}/vehicle/3/estimate")
    physics, v3, v4 = (
        router.client("physics"),
        router.client("vehicle-3"),
        router.client("vehicle-4"),
    )
    _settle()
    physics.put(f"{router.prefix}/physics/truth", b"truth")
    v4.put(f"{router.prefix}/vehicle/4/estimate", b"v4")
    v3.put(f"{router.prefix}/vehicle/3/estimate", b"v3")
    time.sleep(0.4)
    _close(physics, v3, v4, v2)
    assert truth.items == [] and far.items == []
    # A wildcard is no way round: it gets only what the session may hear anyway (the
    # sample delivered for the vehicle-3 subscription is dispatched locally to both).
    assert wide.items == [b"v3"]
    assert near.items == [b"v3"]  # the neighbour it may hear does arrive


def test_a_forged_liveliness_token_is_not_seen(router: Router) -> None:
    launcher = router.session
    seen: list[str] = []
    sub = launcher.liveliness().declare_subscriber(
        f"{router.prefix}/alive/**", lambda s: seen.append(str(s.key_expr)), history=True
    )
    v2 = router.client("vehicle-2")
    own = v2.liveliness().declare_token(f"{router.prefix}/alive/vehicle/2")
    forged = v2.liveliness().declare_token(f"{router.prefix}/alive/vehicle/3")
    time.sleep(0.6)
    assert seen == [f"{router.prefix}/alive/vehicle/2"]
    del own, forged
    sub.undeclare()
    _close(v2)


def test_without_security_the_same_forgery_arrives() -> None:
    # The control experiment: a plain router, no ACL, no certificates.
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    r = open_session(ZenohSettings(mode="router", listen=(endpoint,)))
    obs = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    v2 = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    heard = Heard(obs, "rallypoint/plain/vehicle/3/estimate")
    _settle()
    v2.put("rallypoint/plain/vehicle/3/estimate", b"forged")
    time.sleep(0.4)
    _close(v2, obs, r)
    assert heard.items == [b"forged"]


def _command(*args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "rallypoint.cli.main", "command", "--timeout", "3", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def test_rallypoint_command_with_the_operator_bundle(router: Router, tmp_path: Path) -> None:
    from rallypoint.wire.codec import decode
    from rallypoint.wire.messages import CommandMsg

    fleet = router.prefix.split("/")[1]
    leader = router.client("leader")
    token = leader.liveliness().declare_token(f"{router.prefix}/alive/leader/0")
    heard = Heard(leader, f"{router.prefix}/leader/command")
    run = tmp_path / "runs" / "r1"
    run.mkdir(parents=True)
    op = router.ca.credentials("operator").bundle(fleet=fleet)
    write_private(run / "operator.json", op)
    (run / "run.json").write_text(
        json.dumps({"fleet": fleet, "connect": [router.endpoint], "operator": "operator.json"})
    )
    try:
        ok = _command("--fleet", fleet, "--rally-point", "7", "--runs", str(tmp_path / "runs"))
        assert ok.returncode == 0, ok.stderr
        # A vehicle's certificate may not command the leader: it sees the leader's token (every
        # process watches alive/**), its put is dropped at the router, silently.
        thief = tmp_path / "v2.json"
        write_private(thief, router.ca.credentials("vehicle-2").bundle())
        _command(
            "--fleet",
            fleet,
            "--rally-point",
            "9",
            "--connect",
            router.endpoint,
            "--bundle",
            str(thief),
        )
        none = _command("--fleet", fleet, "--rally-point", "9", "--connect", router.endpoint)
        assert none.returncode == 2 and "needs --cert/--key/--ca" in none.stderr
        time.sleep(0.3)
    finally:
        del token
        _close(leader)
    assert [decode(p, CommandMsg).x0 for p in heard.items] == [7.0]
