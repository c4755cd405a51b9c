"""free_tcp_port: distinct, bindable ports from outside the kernel's ephemeral range."""

from __future__ import annotations

import socket

import pytest

from rallypoint.runtime import ports
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint


def test_ports_are_distinct_bindable_and_outside_the_ephemeral_range() -> None:
    lo, hi = ports._ephemeral_range()
    got = [free_tcp_port() for _ in range(50)]
    assert len(set(got)) == len(got)  # handed out once each, even while none is bound
    if ports._candidate_range() is not None:
        assert not [p for p in got if lo <= p <= hi]
    for port in got[:5]:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind(("127.0.0.1", port))


def test_a_port_in_use_is_skipped() -> None:
    free_tcp_port()  # starts the walk
    upcoming = ports._PICKER._next
    assert upcoming is not None
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:
        held.bind(("127.0.0.1", upcoming))
        held.listen()
        assert free_tcp_port() != upcoming


def test_without_a_range_outside_the_ephemeral_one_the_kernel_picks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(ports, "_ephemeral_range", lambda: (1024, 65_000))
    assert ports._candidate_range() is None
    picker = ports._Picker()
    port = picker.pick()
    assert 1 <= port <= 65_535


def test_loopback_endpoint_rejects_what_is_not_a_port() -> None:
    assert loopback_endpoint(7447) == "tcp/127.0.0.1:7447"
    for bad in (0, 65_536, True, 7447.0):
        with pytest.raises(ValueError, match=r"1\.\.65535"):
            loopback_endpoint(bad)  # type: ignore[arg-type]
