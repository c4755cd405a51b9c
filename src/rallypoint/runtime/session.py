"""Zenoh session settings, config building, and an async scope that owns one session.

Every rallypoint process opens exactly one Zenoh session. ``ZenohSettings`` is the
plain, frozen description of it (no ``rallypoint.scenario`` import: the launcher maps
its config onto these fields). ``build_config`` turns it into a ``zenoh.Config``;
``open_session`` opens it and turns Zenoh's errors into one ``SessionError`` that names
the endpoints; ``ZenohNode`` owns the session for an ``async with`` block and always
undeclares what it declared and closes the session, even on error or cancellation,
because an open session keeps zenoh threads alive and hangs interpreter exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TypeVar

import zenoh

from rallypoint.model.errors import RallypointError
from rallypoint.runtime.bridge import (
    BridgeSubscriber,
    DirectSubscriber,
    Publisher,
    declare_publisher,
    subscribe,
    subscribe_direct,
)
from rallypoint.runtime.liveliness import AliveWatcher, declare_token
from rallypoint.runtime.transport import Undeclarable

__all__ = [
    "FLEET_ZENOH_RUNTIME",
    "SessionError",
    "Undeclarable",
    "ZenohNode",
    "ZenohSettings",
    "build_config",
    "open_session",
]

_MODES = ("peer", "router", "client")


class SessionError(RuntimeError, RallypointError):
    """A Zenoh session could not be configured or opened (message names the cause)."""


_U = TypeVar("_U", bound=Undeclarable)


def _endpoints(name: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not all(isinstance(e, str) for e in value):
        raise SessionError(
            f"ZenohSettings.{name}: expected a sequence of endpoint strings, got {value!r}"
        )
    for endpoint in value:
        if "/" not in endpoint:
            raise SessionError(
                f"ZenohSettings.{name}: endpoint {endpoint!r} is not of the form "
                "'<proto>/<address>', e.g. 'tcp/127.0.0.1:7447'"
            )
    return tuple(value)


@dataclass(frozen=True)
class ZenohSettings:
    """How one process joins the Zenoh network.

    Attributes:
        mode: ``"peer"`` (the fleet default), ``"router"`` or ``"client"``.
        listen: endpoints to listen on; empty keeps the config file's / Zenoh's default.
        connect: endpoints to connect to; empty keeps the config file's / Zenoh's default.
        multicast_scouting: UDP multicast discovery; off by default so runs on one host
            never find each other by accident and tests stay hermetic.
        gossip: gossip scouting, which lets peers that only connect to one seed find and
            connect to each other.
        lease_s: transport lease; a hung (not killed) peer is declared gone after this.
        config_file: a Zenoh JSON5 config loaded first; the fields above then override it.
        extra: further config keys, ``"a/b/c"`` or ``"a.b.c"`` -> JSON-serialisable value,
            inserted last.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    lease_s: float = 1.0
    config_file: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise SessionError(f"ZenohSettings.mode: expected one of {_MODES}, got {self.mode!r}")
        object.__setattr__(self, "listen", _endpoints("listen", self.listen))
        object.__setattr__(self, "connect", _endpoints("connect", self.connect))
        lease = self.lease_s
        if isinstance(lease, bool) or not isinstance(lease, int | float) or not lease > 0:
            raise SessionError(f"ZenohSettings.lease_s: expected seconds > 0, got {lease!r}")
        if not isinstance(self.extra, Mapping):
            raise SessionError(f"ZenohSettings.extra: expected a mapping, got {self.extra!r}")
        # A private copy (not a proxy) so settings stay picklable for child processes.
        object.__setattr__(self, "extra", dict(self.extra))

    def describe(self) -> str:
        """One-line summary used in error messages and logs."""
        return f"mode={self.mode} listen={list(self.listen)} connect={list(self.connect)}" + (
            f" config_file={self.config_file}" if self.config_file else ""
        )


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise SessionError(
            f"zenoh config key {key!r} = {value!r} rejected: {_first_line(exc)}"
        ) from exc
    except TypeError as exc:
        raise SessionError(
            f"zenoh config key {key!r}: value {value!r} is not JSON-serialisable"
        ) from exc


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    line = text.splitlines()[0] if text else type(exc).__name__
    # Zenoh appends where in its Rust source the error arose: noise to a user.
    return re.sub(r" at /\S+\.rs:\d+\.?$", "", line)


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``settings`` (file first, then our keys, then ``extra``)."""
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            raise SessionError(f"zenoh config file {path}: not found (expected a JSON5 file)")
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise SessionError(f"zenoh config file {path}: {_first_line(exc)}") from exc
    else:
        config = zenoh.Config()
    _insert(config, "mode", settings.mode)
    if settings.listen:
        _insert(config, "listen/endpoints", list(settings.listen))
    if settings.connect:
        _insert(config, "connect/endpoints", list(settings.connect))
    _insert(config, "scouting/multicast/enabled", settings.multicast_scouting)
    _insert(config, "scouting/gossip/enabled", settings.gossip)
    _insert(config, "transport/link/tx/lease", max(1, round(settings.lease_s * 1000)))
    for dotted, value in settings.extra.items():
        _insert(config, dotted.replace(".", "/"), value)
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session; raise ``SessionError`` naming the endpoints on failure.

    Note: in peer mode an unreachable ``connect`` endpoint does not fail (Zenoh keeps
    retrying in the background); an occupied ``listen`` endpoint does, and so does an
    unreachable endpoint in client mode.
    """
    config = build_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise SessionError(
            f"zenoh session ({settings.describe()}) failed to open: {_first_line(exc)}"
        ) from exc


class ZenohNode:
    """Async scope owning one Zenoh session and everything declared through it: the
    :class:`~rallypoint.runtime.transport.Transport` of a real process.

    ``async with ZenohNode(settings) as node:`` opens the session; on exit every handle
    registered with :meth:`own` (including those made by the convenience methods) is
    undeclared in reverse order and the session is closed, whatever the exit reason.
    ``close_duration_s`` records how long the close took.
    """

    def __init__(self, settings: ZenohSettings) -> None:
        self.settings = settings
        self._session: zenoh.Session | None = None
        self._owned: list[Undeclarable] = []
        self.open_duration_s: float | None = None
        self.close_duration_s: float | None = None

    @property
    def session(self) -> zenoh.Session:
        """The open session (``SessionError`` if not inside ``async with``)."""
        if self._session is None:
            raise SessionError("ZenohNode.session used outside 'async with' (session not open)")
        return self._session

    async def __aenter__(self) -> Self:
        # Opening is synchronous on purpose: it takes ~3 ms, and doing it in a worker
        # thread would leak the session if the awaiting task were cancelled meanwhile.
        t0 = time.perf_counter()
        self._session = open_session(self.settings)
        self.open_duration_s = time.perf_counter() - t0
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything owned, then close the session. Idempotent, never raises."""
        # Any: zenoh's stubs leave close() untyped, which mypy strict rejects.
        session: Any = self._session
        self._session = None
        owned, self._owned = self._owned, []
        t0 = time.perf_counter()
        for handle in reversed(owned):
            # Teardown must always reach session.close(), whatever one handle does.
            with contextlib.suppress(Exception):
                handle.undeclare()
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # a close that times out must not hide the run's result
                print(f"rallypoint: warning: zenoh session close failed: {exc}", file=sys.stderr)
            finally:
                self.close_duration_s = time.perf_counter() - t0

    def own(self, handle: _U) -> _U:
        """Register ``handle`` to be undeclared when the node closes; returns it."""
        self._owned.append(handle)
        return handle

    def publisher(
        self, key: str, *, reliable: bool = True, express: bool = False, remote_only: bool = False
    ) -> Publisher:
        """Declare an owned publisher (see :func:`rallypoint.runtime.bridge.declare_publisher`)."""
        pub = declare_publisher(
            self.session, key, reliable=reliable, express=express, remote_only=remote_only
        )
        return self.own(pub)

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> BridgeSubscriber:
        """Declare an owned subscriber delivering ``(key, payload)`` into the running loop."""
        loop = asyncio.get_running_loop()
        return self.own(subscribe(self.session, key_expr, loop, on_sample))

    def subscribe_direct(
        self, key_expr: str, on_sample: Callable[[str, bytes, int], None]
    ) -> DirectSubscriber:
        """Declare an owned subscriber whose handler runs on the zenoh thread."""
        return self.own(subscribe_direct(self.session, key_expr, on_sample))

    def token(self, key: str) -> zenoh.LivelinessToken:
        """Declare an owned liveliness token at ``key``."""
        token: zenoh.LivelinessToken = self.own(declare_token(self.session, key))
        return token

    def alive_watcher(
        self,
        selector: str,
        *,
        on_alive: Callable[[str], None] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> AliveWatcher:
        """Declare an owned :class:`AliveWatcher` on ``selector`` in the running loop."""
        loop = asyncio.get_running_loop()
        return self.own(
            AliveWatcher(self.session, selector, loop, on_alive=on_alive, on_lost=on_lost)
        )


def env_connect() -> tuple[str, ...]:
    """Endpoints from ``RALLYPOINT_CONNECT`` (comma-separated), for containers and hosts."""
    import os

    raw = os.environ.get("RALLYPOINT_CONNECT", "")
    return tuple(e.strip() for e in raw.split(",") if e.strip())


def env_mode() -> str | None:
    """Zenoh mode from ``RALLYPOINT_MODE`` (peer | client), or None."""
    import os

    mode = os.environ.get("RALLYPOINT_MODE", "").strip()
    return mode or None


#: Zenoh's receive runtime with one worker instead of two. A fleet process receives a few
#: small messages per step; with two workers each sample also wakes the idle one to steal
#: work, an extra context switch per message. Measured on the 2-core VM: lockstep 12–20 %
#: faster, 25 vehicles at 50 Hz 10–20 % less CPU (docs/benchmarks.md). Not for router
#: sessions, which forward everything (a single *app* worker once deadlocked the
#: launcher's router).
FLEET_ZENOH_RUNTIME = "(rx: (worker_threads: 1))"


def use_fleet_zenoh_runtime() -> None:
    """Before the process's first Zenoh session: apply :data:`FLEET_ZENOH_RUNTIME` unless
    ``ZENOH_RUNTIME`` is already set (Zenoh reads it when its runtimes first start)."""
    import os

    os.environ.setdefault("ZENOH_RUNTIME", FLEET_ZENOH_RUNTIME)
