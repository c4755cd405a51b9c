"""Mutual TLS for one process's Zenoh session: credentials, config keys, loud failures.

A secure fleet (``[security] mode = "mtls"``, docs/runtime.md "Security") runs every
process as a Zenoh *client* of one router that listens on ``tls/...`` only and checks every
client's certificate against the run's CA; its access-control list then decides, per
certificate common name, which keys that process may publish and hear.

This module is the client's half and needs no crypto library: PEM text in, Zenoh config
keys out. The keys travel base64-encoded in the config (Zenoh's ``*_base64`` options), so
a process started from a brief never writes its private key anywhere. Failing closed: a
secure client connects with ``exit_on_failure`` and a timeout, so it either joins the
router or :func:`explain_failure` names the endpoint and the likely reason in one line.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import ssl
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rallypoint.model.errors import RallypointError

__all__ = [
    "EXIT_CONFIG",
    "EXIT_RUNTIME",
    "CredentialError",
    "Credentials",
    "credentials_in",
    "explain_failure",
    "last_error_line",
    "read_bundle",
    "read_credentials",
    "require_tls",
    "write_private",
]

#: exit code of a process whose credentials are wrong (bad input, like any config error)
EXIT_CONFIG = 2
#: exit code of a process that found no router to talk to (the network, not the input)
EXIT_RUNTIME = 1
_TLS = "transport/link/tls/"


class CredentialError(ValueError, RallypointError):
    """Credentials that cannot be used (names the file or endpoint and the problem)."""


@dataclass(frozen=True)
class Credentials:
    """One process's identity: the fleet CA it trusts, its certificate and private key (PEM)."""

    ca_pem: str
    cert_pem: str
    key_pem: str

    def __repr__(self) -> str:  # never print a private key into a log
        return "Credentials(<ca>, <cert>, <key>)"

    def client_extra(self, timeout_s: float) -> dict[str, Any]:
        """Zenoh config keys for a client that must join the router or exit."""
        return {
            "transport/link/protocols": ["tls"],
            _TLS + "root_ca_certificate_base64": _b64(self.ca_pem),
            _TLS + "connect_certificate_base64": _b64(self.cert_pem),
            _TLS + "connect_private_key_base64": _b64(self.key_pem),
            _TLS + "enable_mtls": True,
            _TLS + "verify_name_on_connect": True,
            # Without these a client keeps retrying forever and looks merely quiet.
            "connect/timeout_ms": max(1, round(timeout_s * 1000)),
            "connect/exit_on_failure": True,
        }

    def router_extra(self, acl: Mapping[str, Any] | None) -> dict[str, Any]:
        """Zenoh config keys for the router: TLS only, client certificates required, ACL."""
        keys: dict[str, Any] = {
            "transport/link/protocols": ["tls"],
            _TLS + "root_ca_certificate_base64": _b64(self.ca_pem),
            _TLS + "listen_certificate_base64": _b64(self.cert_pem),
            _TLS + "listen_private_key_base64": _b64(self.key_pem),
            _TLS + "enable_mtls": True,
        }
        if acl is not None:
            keys["access_control"] = dict(acl)
        return keys

    def bundle(self, **facts: Any) -> str:
        """This identity as one JSON document (``read_bundle`` reads it back)."""
        return json.dumps(
            {"ca": self.ca_pem, "cert": self.cert_pem, "key": self.key_pem, **facts}, indent=1
        )


def _b64(pem: str) -> str:
    return base64.b64encode(pem.encode()).decode()


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (0600 from the first byte)."""
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


def _read_pem(path: str | Path, what: str, marker: str, private: bool) -> str:
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text()
    except OSError as exc:
        raise CredentialError(f"{what} {p}: cannot read ({exc.strerror or exc})") from None
    if private and mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CredentialError(
            f"{what} {p}: readable by others (mode {stat.S_IMODE(mode):04o}); chmod 600 it"
        )
    if marker not in text:
        raise CredentialError(f"{what} {p}: not a PEM file (no '-----BEGIN {marker}')")
    return text


def read_credentials(cert: str | Path, key: str | Path, ca: str | Path) -> Credentials:
    """Read PEM files; the key must not be readable by group or others (like ssh)."""
    return Credentials(
        ca_pem=_read_pem(ca, "--ca", "CERTIFICATE", private=False),
        cert_pem=_read_pem(cert, "--cert", "CERTIFICATE", private=False),
        key_pem=_read_pem(key, "--key", "PRIVATE KEY", private=True),
    )


def read_bundle(path: str | Path) -> tuple[Credentials, dict[str, Any]]:
    """Read a bundle written by the launcher (0600 JSON); returns it and its other facts."""
    text = _read_pem(path, "--bundle", "PRIVATE KEY", private=True)
    try:
        raw = json.loads(text)
        creds = Credentials(str(raw.pop("ca")), str(raw.pop("cert")), str(raw.pop("key")))
    except (ValueError, KeyError, AttributeError) as exc:
        raise CredentialError(
            f"--bundle {path}: not a rallypoint credentials bundle ({exc})"
        ) from None
    return creds, raw


def require_tls(endpoints: Sequence[str], what: str) -> None:
    """A secure session must never fall back to plain TCP: refuse anything but ``tls/``."""
    if not endpoints:
        raise CredentialError(f"{what}: mtls needs a tls/HOST:PORT endpoint, got none")
    for e in endpoints:
        if not e.startswith("tls/"):
            raise CredentialError(
                f"{what}: {e!r} is not a tls/ endpoint (mtls refuses plain links; "
                f"use tls/{e.partition('/')[2]})"
            )


def _host_port(endpoint: str) -> tuple[str, int] | None:
    address = endpoint.partition("/")[2].split("#")[0].split("?")[0]
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def explain_failure(
    endpoints: Sequence[str], creds: Credentials | None, timeout_s: float = 2.0
) -> tuple[int, str]:
    """Why a client could not join: ``(exit code, one line naming the endpoint)``.

    Zenoh only says "Unable to connect"; this probes the first endpoint itself: nothing
    listening (runtime, exit 1), a router whose certificate our CA does not sign, or a
    router that completed TLS but refused our certificate (both credentials: exit 2).
    """
    if not endpoints:
        return EXIT_CONFIG, "no endpoint to connect to"
    endpoint = endpoints[0]
    hp = _host_port(endpoint)
    if hp is None:
        return EXIT_CONFIG, f"{endpoint}: not a HOST:PORT endpoint"
    try:
        sock = socket.create_connection(hp, timeout=timeout_s)
    except OSError as exc:
        return EXIT_RUNTIME, f"no router at {endpoint} ({exc.strerror or type(exc).__name__})"
    if creds is None or not endpoint.startswith("tls/"):
        sock.close()
        return EXIT_RUNTIME, f"router at {endpoint} accepted TCP but refused the Zenoh session"
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.load_verify_locations(cadata=creds.ca_pem)
    try:
        with ctx.wrap_socket(sock, server_hostname=hp[0]) as tls:
            tls.do_handshake()
    except ssl.SSLCertVerificationError as exc:
        return EXIT_CONFIG, (
            f"router at {endpoint} is not trusted: {exc.verify_message} (is --ca this fleet's CA?)"
        )
    except (OSError, ssl.SSLError) as exc:
        return EXIT_RUNTIME, f"router at {endpoint}: TLS handshake failed ({exc})"
    return EXIT_CONFIG, (
        f"router at {endpoint} refused our certificate (not issued by this fleet's CA, "
        "expired, or not for this run)"
    )


def credentials_in(extra: Mapping[str, Any]) -> Credentials | None:
    """The client credentials a Zenoh ``extra`` mapping carries, or None (for diagnosis)."""
    try:
        parts = [
            base64.b64decode(str(extra[_TLS + k])).decode()
            for k in (
                "root_ca_certificate_base64",
                "connect_certificate_base64",
                "connect_private_key_base64",
            )
        ]
    except (KeyError, ValueError):
        return None
    return Credentials(*parts)


def last_error_line(log: Path) -> str:
    """``": <line>"`` for a process log's last ``error:`` line, else ``""`` (for summaries)."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    for line in reversed(lines[-50:]):
        if ": error: " in line:
            return ": " + line.strip()[:300]
    return ""
