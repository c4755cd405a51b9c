"""The run's CA, its certificates, the ACL cut from the graph, and reading credentials."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from rallypoint.fleet.acl import AccessPlan, access_control
from rallypoint.fleet.security import FleetCA, identity_names, router_hosts
from rallypoint.runtime.ports import free_tcp_port
from rallypoint.runtime.tls import (
    EXIT_CONFIG,
    EXIT_RUNTIME,
    CredentialError,
    Credentials,
    explain_failure,
    read_bundle,
    read_credentials,
    require_tls,
    write_private,
)

P = "rallypoint/f"


def _plan(**kw: object) -> AccessPlan:
    base: dict[str, object] = {
        "fleet": "f",
        "neighbours": {1: [2], 2: [1, 3], 3: [2]},
        "hears_leader": frozenset({1}),
        "leader": True,
        "lockstep": False,
    }
    base.update(kw)
    return AccessPlan(**base)  # type: ignore[arg-type]


def test_leaf_certificates_are_signed_by_the_run_ca_and_name_the_process() -> None:
    ca = FleetCA("f")
    leaf = ca.issue("vehicle-3", hosts=["10.77.0.1", "router.example"])
    cert = x509.load_pem_x509_certificate(leaf.cert_pem.encode())
    root = x509.load_pem_x509_certificate(ca.ca_pem.encode())
    cert.verify_directly_issued_by(root)
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vehicle-3"
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.77.0.1"}
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "router.example"}
    assert "PRIVATE KEY" in leaf.key_pem and "PRIVATE" not in repr(leaf)


def test_a_forgotten_ca_issues_nothing_and_two_runs_have_different_cas() -> None:
    ca = FleetCA("f")
    ca.forget()
    with pytest.raises(RuntimeError, match="forget"):
        ca.issue("physics")
    assert FleetCA("f").ca_pem != FleetCA("f").ca_pem


def test_identity_names_and_router_hosts() -> None:
    assert identity_names(2, leader=True, dashboard=True) == [
        "physics",
        "leader",
        "vehicle-1",
        "vehicle-2",
        "dashboard",
    ]
    assert router_hosts(["tls/10.1.0.1:7447", "tls/[::1]:1"]) == ["10.1.0.1", "::1"]
    import socket

    assert socket.gethostname() in router_hosts(["tls/0.0.0.0:7447"])


def test_acl_grants_follow_the_graph() -> None:
    g = _plan().grants()
    v2 = g["vehicle-2"]
    assert v2.publish == [
        f"{P}/vehicle/2/estimate",
        f"{P}/vehicle/2/control",
        f"{P}/vehicle/2/health",
    ]
    assert f"{P}/vehicle/1/estimate" in v2.hear and f"{P}/vehicle/3/estimate" in v2.hear
    assert f"{P}/leader/reference" not in v2.hear  # b_2 = 0
    assert f"{P}/leader/reference" in g["vehicle-1"].hear  # b_1 = 1
    assert f"{P}/vehicle/3/estimate" not in g["vehicle-1"].hear  # not a neighbour
    hears_truth = {name for name, gr in g.items() if f"{P}/physics/truth" in gr.hear}
    assert hears_truth == set()  # realtime: the dashboard only, through <prefix>/**
    assert g["dashboard"].hear == [f"{P}/**"] and g["dashboard"].publish == []
    assert g["operator"].publish == [f"{P}/leader/command"] and g["operator"].hear == []
    assert f"{P}/physics/truth" in _plan(lockstep=True).grants()["leader"].hear  # its clock
    assert "launcher" not in g and "launcher" in _plan(launcher_is_router=False).grants()
    assert "leader" not in _plan(leader=False).grants()


def test_access_control_section_is_default_deny_and_accepted_by_zenoh() -> None:
    import zenoh

    section = access_control(_plan())
    assert section["default_permission"] == "deny" and section["enabled"] is True
    ids = [r["id"] for r in section["rules"]]
    assert len(ids) == len(set(ids))
    for policy in section["policies"]:
        assert set(policy["rules"]) <= set(ids)
    config = zenoh.Config()
    config.insert_json5("access_control", json.dumps(section))  # raises if zenoh rejects it


def test_credentials_from_files_refuse_a_world_readable_key(tmp_path: Path) -> None:
    ca = FleetCA("f")
    leaf = ca.issue("operator")
    (tmp_path / "ca.crt").write_text(ca.ca_pem)
    (tmp_path / "op.crt").write_text(leaf.cert_pem)
    write_private(tmp_path / "op.key", leaf.key_pem)
    assert (tmp_path / "op.key").stat().st_mode & 0o777 == 0o600
    creds = read_credentials(tmp_path / "op.crt", tmp_path / "op.key", tmp_path / "ca.crt")
    assert creds.key_pem == leaf.key_pem and "KEY" not in repr(creds)
    (tmp_path / "op.key").chmod(0o644)
    with pytest.raises(CredentialError, match=r"readable by others \(mode 0644\)"):
        read_credentials(tmp_path / "op.crt", tmp_path / "op.key", tmp_path / "ca.crt")
    with pytest.raises(CredentialError, match="cannot read"):
        read_credentials(tmp_path / "nope.crt", tmp_path / "op.key", tmp_path / "ca.crt")
    with pytest.raises(CredentialError, match="not a PEM file"):
        read_credentials(tmp_path / "op.key", tmp_path / "op.key", tmp_path / "ca.crt")


def test_bundle_round_trip(tmp_path: Path) -> None:
    ca = FleetCA("f")
    creds = ca.credentials("operator")
    path = write_private(tmp_path / "operator.json", creds.bundle(fleet="f", connect=["tls/x:1"]))
    back, facts = read_bundle(path)
    assert back == creds and facts == {"fleet": "f", "connect": ["tls/x:1"]}


def test_client_and_router_config_keys() -> None:
    creds = Credentials("CA", "CERT", "KEY")
    extra = creds.client_extra(2.5)
    assert extra["connect/timeout_ms"] == 2500 and extra["connect/exit_on_failure"] is True
    assert extra["transport/link/protocols"] == ["tls"]
    assert "KEY" not in json.dumps(extra)  # base64 only, never the PEM text
    router = creds.router_extra({"enabled": True})
    assert router["transport/link/tls/enable_mtls"] is True and router["access_control"]


def test_require_tls_refuses_plain_endpoints() -> None:
    require_tls(["tls/127.0.0.1:1"], "--connect")
    with pytest.raises(CredentialError, match=r"use tls/127\.0\.0\.1:7447"):
        require_tls(["tcp/127.0.0.1:7447"], "--connect")
    with pytest.raises(CredentialError, match="got none"):
        require_tls([], "--connect")


def test_explain_failure_when_nothing_listens() -> None:
    port = free_tcp_port()
    code, line = explain_failure([f"tls/127.0.0.1:{port}"], None, timeout_s=1.0)
    assert code == EXIT_RUNTIME and line.startswith(f"no router at tls/127.0.0.1:{port}")
    assert explain_failure([], None)[0] == EXIT_CONFIG


def test_the_launcher_reports_a_childs_refused_credentials_as_a_config_error(
    tmp_path: Path,
) -> None:
    import asyncio

    from rallypoint.fleet.launch_options import LaunchOptions
    from rallypoint.fleet.launcher import Launcher
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve
    from tests.fleet_run import config

    res = resolve(load_scenario(config("paper-leaderless")))
    launcher = Launcher(res, LaunchOptions(runs_root=tmp_path, run_id="r"))
    line = "rallypoint vehicle: error: cannot join the fleet: router at tls/x:1 refused our cert"
    (tmp_path / "r" / "logs").mkdir(parents=True)
    (tmp_path / "r" / "logs" / "vehicle-3.log").write_text(f"starting\n{line}\n")

    class Child:
        pid = 4242

        def poll(self) -> int:
            return 2

    class Children:
        def __init__(self) -> None:
            self.procs = [Child()]

    launcher.names[4242] = "vehicle-3"
    launcher.supervisor.add("vehicle-3", Child())  # type: ignore[arg-type]
    asyncio.run(launcher._supervise(Children(), lambda _name: None))  # type: ignore[arg-type]
    assert launcher.died == [f"vehicle-3 exited with code 2 (detected by exit code): {line}"]
    assert launcher.config_error is True
