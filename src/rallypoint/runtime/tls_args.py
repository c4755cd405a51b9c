"""Command-line credentials for processes started by hand and for ``rallypoint command``.

``--cert FILE --key FILE --ca FILE`` (PEM; the key 0600), ``--credentials DIR`` (the
``runs/<id>/credentials/`` folder a secure launcher writes for the processes it does not
spawn: ``ca.crt``, ``<identity>.crt``, ``<identity>.key``), or ``--bundle FILE`` (one JSON
file, e.g. ``runs/<id>/operator.json``). A ``tls/`` endpoint without credentials is an
error, never a silent attempt that ends with zero peers.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from rallypoint.runtime.tls import (
    CredentialError,
    Credentials,
    read_bundle,
    read_credentials,
    require_tls,
)

__all__ = ["add_credential_arguments", "given_credentials", "hand_credentials"]


def add_credential_arguments(p: argparse.ArgumentParser, identity: str) -> None:
    """``--cert/--key/--ca``, ``--credentials DIR`` and ``--bundle FILE``."""
    g = p.add_argument_group("secure fleets (mtls)")
    g.add_argument("--cert", help=f"this process's certificate (PEM; CN = {identity}[-<id>])")
    g.add_argument("--key", help="its private key (PEM, readable by its owner only)")
    g.add_argument("--ca", help="the fleet CA's certificate (PEM)")
    g.add_argument(
        "--credentials",
        metavar="DIR",
        help="a folder with ca.crt, <identity>.crt and <identity>.key (runs/<id>/credentials)",
    )
    g.add_argument("--bundle", help="a credentials bundle (JSON, 0600): runs/<id>/operator.json")


def given_credentials(args: argparse.Namespace, identity: str) -> Credentials | None:
    """The credentials the arguments name, read and checked; None when none are given."""
    given = [f for f in ("cert", "key", "ca") if getattr(args, f, None)]
    if getattr(args, "bundle", None):
        return read_bundle(args.bundle)[0]
    if getattr(args, "credentials", None):
        d = Path(args.credentials)
        return read_credentials(d / f"{identity}.crt", d / f"{identity}.key", d / "ca.crt")
    if not given:
        return None
    missing = sorted({"cert", "key", "ca"} - set(given))
    if missing:
        shown = ", ".join(f"--{m}" for m in missing)
        raise CredentialError(f"--cert, --key and --ca go together; missing {shown}")
    return read_credentials(args.cert, args.key, args.ca)


def hand_credentials(
    args: argparse.Namespace, identity: str, connect: Sequence[str]
) -> Credentials | None:
    """:func:`given_credentials`, checked against the endpoints: credentials need ``tls/``
    endpoints, and a ``tls/`` endpoint needs credentials."""
    creds = given_credentials(args, identity)
    if creds is not None:
        require_tls(connect, "--connect")
    elif any(e.startswith("tls/") for e in connect):
        raise CredentialError(
            f"--connect {next(e for e in connect if e.startswith('tls/'))}: a secure fleet "
            "needs --cert/--key/--ca, --credentials DIR or --bundle FILE"
        )
    return creds
