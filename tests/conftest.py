"""Shared fixtures: free loopback ports, unique fleet prefixes, hermetic Zenoh sessions.

Every Zenoh session made here has multicast scouting off and explicit
``tcp/127.0.0.1:<port>`` endpoints, and is closed at teardown (an open session keeps
zenoh threads alive and hangs interpreter exit).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import pytest
import zenoh

from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohSettings, open_session

SettingsFactory = Callable[..., ZenohSettings]
SessionFactory = Callable[..., tuple[zenoh.Session, int]]


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free when the test started."""
    return free_tcp_port()


@pytest.fixture
def fleet_prefix() -> str:
    """A key prefix unique to this test, so concurrent tests never see each other's data."""
    return f"rallypoint/test-{uuid.uuid4().hex[:12]}"


@pytest.fixture
def zenoh_settings() -> SettingsFactory:
    """Factory: ``zenoh_settings(listen_port=None, connect_ports=(), **overrides)``.

    ``listen_port=None`` picks a free port (every test session listens on loopback,
    never on all interfaces); ``connect_ports`` become loopback connect endpoints.
    """

    def make(
        listen_port: int | None = None,
        connect_ports: Sequence[int] = (),
        **overrides: Any,
    ) -> ZenohSettings:
        port = free_tcp_port() if listen_port is None else listen_port
        fields: dict[str, Any] = {
            "mode": "peer",
            "listen": (loopback_endpoint(port),),
            "connect": tuple(loopback_endpoint(p) for p in connect_ports),
            "multicast_scouting": False,
        }
        fields.update(overrides)
        return ZenohSettings(**fields)

    return make


@pytest.fixture
def zenoh_session(zenoh_settings: SettingsFactory) -> Iterator[SessionFactory]:
    """Factory opening hermetic sessions, all closed at teardown.

    ``zenoh_session(listen_port=None, connect_ports=(), **overrides)`` returns
    ``(session, port)`` where ``port`` is the loopback port it listens on.
    """
    opened: list[zenoh.Session] = []

    def make(
        listen_port: int | None = None, connect_ports: Sequence[int] = (), **overrides: Any
    ) -> tuple[zenoh.Session, int]:
        port = free_tcp_port() if listen_port is None else listen_port
        session = open_session(zenoh_settings(port, connect_ports, **overrides))
        opened.append(session)
        return session, port

    yield make
    for session in reversed(opened):
        session.close()
