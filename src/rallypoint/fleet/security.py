"""A certificate authority per run, and one certificate per process.

``[security] mode = "mtls"``: the launcher creates a fresh CA (EC P-256) when the run
starts. Its private key lives only in this process's memory and is dropped once every
certificate is issued, so nobody — not even a later launcher — can mint another identity
for the run. Every process gets a leaf certificate whose common name is its identity in
the router's access-control list (:mod:`rallypoint.fleet.acl`): ``physics``,
``vehicle-<i>``, ``leader``, ``dashboard``, ``operator`` (what ``rallypoint command``
uses), ``launcher`` (only when the router is elsewhere) and ``router``.

Leaves carry serverAuth and clientAuth (every process is a TLS client; the router is the
server) and subjectAltNames for 127.0.0.1, localhost and whatever hosts the router
listens on, because Zenoh checks the router's name on connect.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from rallypoint.runtime.tls import Credentials, write_private

__all__ = ["FleetCA", "Identity", "identity_names", "router_hosts", "write_credentials_dir"]

_VALID = dt.timedelta(days=2)
_SKEW = dt.timedelta(minutes=5)


@dataclass(frozen=True)
class Identity:
    """A leaf certificate and its key, for the identity ``name`` (its common name)."""

    name: str
    cert_pem: str
    key_pem: str = field(repr=False)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> str:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    ).decode()


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    seen: set[str] = set()
    for host in ("127.0.0.1", "localhost", *hosts):
        if host in seen or not host or "%" in host:  # a link-local scope is no name
            continue
        seen.add(host)
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


class FleetCA:
    """A throw-away CA for one run: issue every certificate, then :meth:`forget` the key."""

    def __init__(self, fleet: str) -> None:
        self.fleet = fleet
        self._key: ec.EllipticCurvePrivateKey | None = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        name = x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "rallypoint"),
                x509.NameAttribute(NameOID.COMMON_NAME, f"rallypoint CA {fleet}"),
            ]
        )
        self._name = name
        self._cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(self._key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _SKEW)
            .not_valid_after(now + _VALID)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=False,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=True,
                    crl_sign=True,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(self._key, hashes.SHA256())
        )
        self.ca_pem = self._cert.public_bytes(serialization.Encoding.PEM).decode()

    def issue(self, name: str, hosts: Sequence[str] = ()) -> Identity:
        """A leaf certificate with common name ``name``, valid for ``hosts`` too."""
        if self._key is None:
            raise RuntimeError("FleetCA.issue after forget(): the CA key is gone")
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder()
            .subject_name(
                x509.Name(
                    [
                        x509.NameAttribute(NameOID.ORGANIZATION_NAME, "rallypoint"),
                        x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, self.fleet),
                        x509.NameAttribute(NameOID.COMMON_NAME, name),
                    ]
                )
            )
            .issuer_name(self._name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _SKEW)
            .not_valid_after(now + _VALID)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(_san(hosts), critical=False)
            .sign(self._key, hashes.SHA256())
        )
        return Identity(name, cert.public_bytes(serialization.Encoding.PEM).decode(), _pem_key(key))

    def credentials(self, name: str, hosts: Sequence[str] = ()) -> Credentials:
        """:meth:`issue`, packed with the CA certificate."""
        leaf = self.issue(name, hosts)
        return Credentials(self.ca_pem, leaf.cert_pem, leaf.key_pem)

    def forget(self) -> None:
        """Drop the CA key: no further certificate can be issued for this run."""
        self._key = None


def identity_names(n: int, *, leader: bool, dashboard: bool) -> list[str]:
    """Every fleet process's identity (common name), in the launcher's start order."""
    names = ["physics"]
    if leader:
        names.append("leader")
    names += [f"vehicle-{i}" for i in range(1, n + 1)]
    if dashboard:
        names.append("dashboard")
    return names


def _this_host() -> list[str]:
    import socket

    names = [socket.gethostname(), socket.getfqdn()]
    try:
        infos = socket.getaddrinfo(socket.gethostname(), None)
    except OSError:
        infos = []
    return names + sorted({str(info[4][0]) for info in infos})


def router_hosts(endpoints: Iterable[str]) -> list[str]:
    """The hosts a router's certificate must name: those it listens on; for a wildcard
    (0.0.0.0, ::) this host's names and the addresses they resolve to."""
    hosts = []
    for e in endpoints:
        address = e.partition("/")[2].split("#")[0]
        host = address.rpartition(":")[0].strip("[]")
        if host in ("0.0.0.0", "::"):
            hosts += _this_host()
        elif host:
            hosts.append(host)
    return hosts


def write_credentials_dir(directory: Path, ca_pem: str, identities: Iterable[Identity]) -> Path:
    """``ca.crt`` and ``<name>.crt``/``<name>.key`` per identity; dir 0700, keys 0600."""
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o700)
    (directory / "ca.crt").write_text(ca_pem)
    for ident in identities:
        (directory / f"{ident.name}.crt").write_text(ident.cert_pem)
        write_private(directory / f"{ident.name}.key", ident.key_pem)
    return directory
