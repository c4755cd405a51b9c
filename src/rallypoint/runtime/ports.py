"""Loopback TCP ports and Zenoh endpoint strings for local fleets and tests."""

from __future__ import annotations

import os
import random
import socket
import threading
import time
from pathlib import Path

__all__ = ["free_tcp_port", "loopback_endpoint", "wait_for_listener"]

# Zenoh cannot tell us the port it bound for ``tcp/127.0.0.1:0`` (the Python API exposes
# no locators), so a port has to be chosen before the session binds it. Kernel-assigned
# ports (bind to port 0) come from the ephemeral range, which every outgoing connection on
# the host also draws its source port from: a released port-0 port can be taken by some
# process's connect() before the session binds it, and a port handed out twice in a row by
# the kernel is possible too. So ports are drawn from below the ephemeral range instead,
# where the kernel never hands out ports by itself, walking from a random start per process.
_LOWEST = 10_000  # below: registered services (7447 Zenoh, 9876 Rerun, 8080, ...)
_MIN_SPAN = 1_000
_EPHEMERAL_DEFAULT = (32_768, 60_999)  # Linux's default ip_local_port_range


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = (
            int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        )
    except (OSError, ValueError):
        return _EPHEMERAL_DEFAULT
    return lo, hi


def _candidate_range() -> tuple[int, int] | None:
    """The widest span of ports outside the ephemeral range, or None if there is none."""
    lo, hi = _ephemeral_range()
    spans = [(_LOWEST, lo - 1), (max(_LOWEST, hi + 1), 65_535)]
    first, last = max(spans, key=lambda s: s[1] - s[0])
    return (first, last) if last - first + 1 >= _MIN_SPAN else None


class _Picker:
    """Hands out each port of the range once per process, in order from a random start:
    two calls never return the same port (even before the first one is bound), and
    concurrent processes (parallel test runs, other fleets) start far apart."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._range = _candidate_range()
        self._next: int | None = None

    def reset(self) -> None:
        # A forked child would otherwise walk the same ports as its parent.
        self._lock = threading.Lock()
        self._next = None

    def pick(self) -> int:
        with self._lock:
            if self._range is None:
                return _kernel_port()
            first, last = self._range
            span = last - first + 1
            if self._next is None:
                self._next = random.SystemRandom().randrange(first, last + 1)
            for _ in range(span):
                port = self._next
                self._next = first + (port - first + 1) % span
                if _is_free(port):
                    return port
            return _kernel_port()


def _is_free(port: int) -> bool:
    # No SO_REUSEADDR: the bind then also fails on a port held by a TIME_WAIT connection or
    # by a listener on 0.0.0.0, either of which would make the session's bind fail.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _kernel_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


_PICKER = _Picker()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_PICKER.reset)


def free_tcp_port() -> int:
    """Return a TCP port on 127.0.0.1 that was free a moment ago.

    Ports come from outside the kernel's ephemeral range (so no outgoing connection on the
    host takes one as its source port), walked from a random start per process (so this
    process never returns the same port twice, and parallel processes rarely meet), each
    checked by binding it. What remains: the port is released before the caller binds it,
    so a process that binds a fixed port, or another process walking the same ports at that
    moment, can still take it in between; callers that listen on it then get a
    ``SessionError`` naming the endpoint. With no usable range outside the ephemeral one,
    the kernel picks the port (bind to port 0), as before.
    """
    return _PICKER.pick()


def wait_for_listener(port: int, timeout: float, host: str = "127.0.0.1") -> None:
    """Return once something accepts TCP connections on ``host:port``.

    For a process started to listen there (a Zenoh router, a viewer) before its clients
    start. Raises ``TimeoutError`` if nothing listens within ``timeout`` seconds.
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return
        except OSError as exc:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"nothing listens on {host}:{port} after {timeout:g} s") from exc
        time.sleep(0.05)


def loopback_endpoint(port: int) -> str:
    """Return the Zenoh TCP endpoint ``tcp/127.0.0.1:<port>``.

    Raises ``ValueError`` if ``port`` is not in 1..65535.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"loopback_endpoint: port must be an int in 1..65535, got {port!r}")
    return f"tcp/127.0.0.1:{port}"
