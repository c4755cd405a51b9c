"""Loopback TCP ports and Zenoh endpoint strings for local fleets and tests."""

from __future__ import annotations

import socket

__all__ = ["free_tcp_port", "loopback_endpoint"]


def free_tcp_port() -> int:
    """Return a TCP port on 127.0.0.1 that was free a moment ago.

    The port is found by binding to port 0 and closing the socket again, so another
    process may grab it before the caller binds it; callers that listen on it get a
    ``SessionError`` naming the endpoint in that (rare) case.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def loopback_endpoint(port: int) -> str:
    """Return the Zenoh TCP endpoint ``tcp/127.0.0.1:<port>``.

    Raises ``ValueError`` if ``port`` is not in 1..65535.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"loopback_endpoint: port must be an int in 1..65535, got {port!r}")
    return f"tcp/127.0.0.1:{port}"
