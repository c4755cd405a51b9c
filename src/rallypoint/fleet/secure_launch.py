"""The launcher's side of a secure run: decide the mode, arm the router and every brief.

``mtls`` (docs/runtime.md, "Security"): the launcher's own session is the fleet's only
router, listening on ``tls/...`` only, with the ACL cut from the graph
(:mod:`rallypoint.fleet.acl`); every other process is its client and gets its certificate
and key base64-encoded in its brief (0600, in a 0700 run directory). Processes the
launcher does not spawn get PEM files under ``runs/<id>/credentials/`` instead, and
``rallypoint command`` an ``operator.json`` bundle. At the end of the run every private key
is removed from the run directory again; the CA key never reaches disk at all.
"""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import json
import shutil
from collections.abc import Container, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rallypoint.fleet.acl import AccessPlan, access_control
from rallypoint.fleet.security import (
    FleetCA,
    Identity,
    identity_names,
    router_hosts,
    write_credentials_dir,
)
from rallypoint.runtime.briefs import (
    Brief,
    DashboardBrief,
    LeaderBrief,
    PhysicsBrief,
    VehicleBrief,
    read_brief,
    write_brief,
)
from rallypoint.runtime.session import ZenohSettings
from rallypoint.runtime.tls import CredentialError, Credentials, require_tls, write_private
from rallypoint.scenario.resolve import Resolved

__all__ = [
    "SecureFleet",
    "access_plan",
    "check_topology",
    "choose_mode",
    "external_router",
    "identity_of",
    "is_loopback",
    "secure_fleet",
]

#: run-dir entries that hold private keys while a secure run lasts
CREDENTIALS_DIR = "credentials"
OPERATOR_BUNDLE = "operator.json"


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint stays on this host (127.0.0.0/8, ::1, localhost)."""
    address = endpoint.partition("/")[2].split("#")[0]
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def choose_mode(requested: str, endpoints: Iterable[str]) -> str:
    """``auto`` -> ``mtls`` as soon as one endpoint leaves the host, else ``none``."""
    if requested != "auto":
        return requested
    return "none" if all(is_loopback(e) for e in endpoints) else "mtls"


def identity_of(brief: Brief) -> str:
    """The certificate common name of the process a brief is for."""
    if isinstance(brief, VehicleBrief):
        return f"vehicle-{brief.id}"
    if isinstance(brief, PhysicsBrief):
        return "physics"
    if isinstance(brief, LeaderBrief):
        return "leader"
    if isinstance(brief, DashboardBrief):
        return "dashboard"
    raise TypeError(f"no identity for {type(brief).__name__}")


class SecureFleet:
    """One secure run's CA, router configuration and credentials."""

    def __init__(
        self,
        plan: AccessPlan,
        listen: Sequence[str],
        *,
        n: int,
        connect_timeout_s: float,
    ) -> None:
        require_tls(listen, "--listen")
        self.plan = plan
        self.listen = tuple(listen)
        self.timeout_s = connect_timeout_s
        self.ca = FleetCA(plan.fleet)
        # A dashboard identity even when none is spawned: one may be started by hand. A pack
        # process has one identity of its own (its name), granted its vehicles' keys.
        names = [*identity_names(n, leader=plan.leader, dashboard=True), *plan.packs]
        #: a packed vehicle's id -> the identity its process presents
        self.pack_of = {i: name for name, ids in plan.packs.items() for i in ids}
        self.router = self.ca.credentials("router", router_hosts(self.listen))
        self.clients = {name: self.ca.credentials(name) for name in [*names, "operator"]}
        self.ca.forget()  # every identity of the run exists now; nobody can mint another
        self.run_dir: Path | None = None

    @property
    def connect(self) -> list[str]:
        """Where the clients connect: the router's endpoints (0.0.0.0 as 127.0.0.1)."""
        return [e.replace("0.0.0.0", "127.0.0.1") for e in self.listen]

    def router_settings(self, base: ZenohSettings) -> ZenohSettings:
        """The launcher's session as the fleet's TLS router with the generated ACL."""
        extra = {**base.extra, **self.router.router_extra(access_control(self.plan))}
        return dataclasses.replace(base, mode="router", listen=self.listen, connect=(), extra=extra)

    def child_zenoh(self, base: dict[str, Any]) -> dict[str, Any]:
        """The children's session facts (no credentials yet: :meth:`arm` adds those)."""
        return {**base, "mode": "client", "listen": [], "connect": self.connect}

    def arm(self, brief: Brief) -> Brief:
        """``brief`` with its process's certificate and key in its Zenoh settings (a packed
        vehicle's: its pack's, which the pack's session is opened with)."""
        packed = self.pack_of.get(brief.id) if isinstance(brief, VehicleBrief) else None
        creds = self.clients[packed or identity_of(brief)]
        zenoh = dict(brief.run.zenoh)
        zenoh["extra"] = {**zenoh.get("extra", {}), **creds.client_extra(self.timeout_s)}
        return dataclasses.replace(brief, run=dataclasses.replace(brief.run, zenoh=zenoh))

    def write_brief(self, path: Path, brief: Brief) -> Path:
        """Write an armed brief readable by its owner only."""
        self._own_dir(path.parent)
        write_brief(path, self.arm(brief))
        path.chmod(0o600)
        return path

    def _own_dir(self, run_dir: Path) -> None:
        if self.run_dir is None:
            run_dir.mkdir(parents=True, exist_ok=True)
            run_dir.chmod(0o700)
            self.run_dir = run_dir

    def write_for_hand(
        self, run_dir: Path, processes: Iterable[str], spawn: Container[str]
    ) -> Path | None:
        """PEM files for the processes not in ``spawn`` (process names: a
        :class:`~rallypoint.fleet.launch_options.Spawn`), and the operator bundle."""
        names = [n for n in processes if n not in spawn]
        if "dashboard" not in spawn and "dashboard" not in names:
            names.append("dashboard")  # one may be started by hand even without a brief
        self._own_dir(run_dir)
        write_private(
            run_dir / OPERATOR_BUNDLE,
            self.clients["operator"].bundle(fleet=self.plan.fleet, connect=self.connect),
        )
        wanted = [n for n in names if n in self.clients]
        if not wanted:
            return None
        return write_credentials_dir(
            run_dir / CREDENTIALS_DIR,
            self.ca.ca_pem,
            [Identity(n, self.clients[n].cert_pem, self.clients[n].key_pem) for n in wanted],
        )

    def run_json(self) -> dict[str, Any]:
        """What ``run.json`` says about security (``rallypoint command`` reads it)."""
        return {"security": "mtls", "operator": OPERATOR_BUNDLE}

    def scrub(self) -> None:
        """Remove every private key from the run directory (briefs keep everything else)."""
        if self.run_dir is None:
            return
        shutil.rmtree(self.run_dir / CREDENTIALS_DIR, ignore_errors=True)
        (self.run_dir / OPERATOR_BUNDLE).unlink(missing_ok=True)
        for path in self.run_dir.glob("*.json"):
            with contextlib.suppress(Exception):
                raw = json.loads(path.read_text())
                if not isinstance(raw, dict) or "kind" not in raw or "run" not in raw:
                    continue
                brief = read_brief(path)
                zenoh = dict(brief.run.zenoh)
                zenoh["extra"] = {
                    k: v for k, v in zenoh.get("extra", {}).items() if "private_key" not in k
                }
                write_brief(
                    path,
                    dataclasses.replace(brief, run=dataclasses.replace(brief.run, zenoh=zenoh)),
                )


def access_plan(
    res: Resolved,
    fleet: str,
    *,
    launcher_is_router: bool = True,
    packs: Mapping[str, Sequence[int]] | None = None,
) -> AccessPlan:
    """The facts of a resolved scenario the router's ACL is cut from."""
    topo = res.topology
    return AccessPlan(
        fleet=fleet,
        neighbours={i + 1: [j + 1 for j in sorted(topo.neighbours(i))] for i in range(topo.n)},
        hears_leader=frozenset(i + 1 for i in range(topo.n) if res.hears_leader(i)),
        leader=res.profile is not None,
        lockstep=res.scenario.timing.clock == "lockstep",
        launcher_is_router=launcher_is_router,
        packs=dict(packs or {}),
    )


def secure_fleet(
    res: Resolved,
    fleet: str,
    listen: Sequence[str],
    user_listen: bool,
    packs: Mapping[str, Sequence[int]] | None = None,
) -> SecureFleet:
    """The :class:`SecureFleet` of a resolved scenario (``listen``: the launcher's endpoints;
    the default loopback one becomes TLS, one the user gave must already be ``tls/``;
    ``packs``: the pack processes, an identity each)."""
    if not user_listen:
        listen = [e.replace("tcp/", "tls/", 1) for e in listen]
    return SecureFleet(
        access_plan(res, fleet, packs=packs),
        listen,
        n=res.topology.n,
        connect_timeout_s=res.scenario.security.connect_timeout,
    )


def external_router(
    mine: ZenohSettings,
    connect: Sequence[str],
    creds: Credentials | None,
    spawns: bool,
    timeout_s: float,
) -> ZenohSettings:
    """The launcher as one more client of a secure router elsewhere (docker/compose.yaml).

    Its certificate (CN ``launcher``) comes from ``rallypoint certs``, like every other
    process's; so it spawns nothing: those processes bring their own.
    """
    require_tls(connect, "zenoh.connect")
    if creds is None:
        raise CredentialError(
            f"mtls through the router at {connect[0]}: give the launcher's own "
            "--cert/--key/--ca (from `rallypoint certs`)"
        )
    if spawns:
        raise CredentialError(
            "mtls through an external router: processes bring their own certificates "
            "from `rallypoint certs`; start them by hand (--spawn none)"
        )
    extra = {**mine.extra, **creds.client_extra(timeout_s)}
    return dataclasses.replace(mine, mode="client", listen=(), extra=extra)


def check_topology(topology: str) -> None:
    """mtls is the router topology; a peer mesh would bypass the router's ACL."""
    if topology == "mesh":
        raise CredentialError(
            "--topology mesh: a secure fleet runs through the launcher's TLS router "
            "(peers would bypass its access control); use --topology router or --insecure"
        )
