"""rallypoint.runtime: Zenoh sessions, thread->asyncio bridge, mailboxes, liveliness,
realtime clock and loopback ports.

Imports ``wire`` and ``model`` at most; never ``scenario``, ``report``,
``dashboard``, ``fleet``, ``sweep`` or ``cli`` (the import contract in pyproject.toml).
"""

from rallypoint.runtime.bridge import (
    BridgeSubscriber,
    Publisher,
    call_in_loop,
    declare_publisher,
    subscribe,
)
from rallypoint.runtime.clock import LoopStats, RealtimeClock
from rallypoint.runtime.liveliness import AliveWatcher, declare_token
from rallypoint.runtime.mailbox import LinkCounters, NewestMailbox, Stamped
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import (
    SessionError,
    ZenohNode,
    ZenohSettings,
    build_config,
    open_session,
)

__all__ = [
    "AliveWatcher",
    "BridgeSubscriber",
    "LinkCounters",
    "LoopStats",
    "NewestMailbox",
    "Publisher",
    "RealtimeClock",
    "SessionError",
    "Stamped",
    "ZenohNode",
    "ZenohSettings",
    "build_config",
    "call_in_loop",
    "declare_publisher",
    "declare_token",
    "free_tcp_port",
    "loopback_endpoint",
    "open_session",
    "subscribe",
]
