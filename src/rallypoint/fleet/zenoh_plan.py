"""A run's Zenoh links, decided once by the launcher: who listens, who connects, in which mode.

With no ``connect`` endpoint (the scenario's, or ``RALLYPOINT_CONNECT``) the launcher is the
seed: it listens on a free loopback port and every child connects to it, listening itself
on an ephemeral loopback port so gossip can mesh the children directly (up to
:data:`MESH_MAX` vehicles). A larger fleet goes through the launcher as a router, its
children as clients. With ``connect`` (a router on another host, say) everyone connects
there instead. Under mTLS the links go through a router whose access control is cut from
the graph (:mod:`rallypoint.fleet.secure_launch`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rallypoint.fleet.secure_launch import (
    SecureFleet,
    check_topology,
    choose_mode,
    external_router,
    secure_fleet,
)
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohSettings, env_connect, env_mode

if TYPE_CHECKING:
    from rallypoint.fleet.launch_options import LaunchOptions
    from rallypoint.scenario.resolve import Resolved
    from rallypoint.scenario.schema import Scenario

__all__ = [
    "CONNECT_TIMEOUT_MS",
    "LOCKSTEP_LEASE_S",
    "MESH_MAX",
    "ZenohPlan",
    "plan_zenoh",
    "run_lease",
]

#: Largest fleet meshed peer to peer by default; larger ones go through the launcher as router.
#: Measured on 2 cores (docs/benchmarks.md, session 3): from 20 vehicles on, the router costs
#: each vehicle 25 % less CPU than the mesh's N² links and even lowers the loop latency; at
#: 10 the mesh is 10 % faster per loop, so the small fleets stay peer to peer.
MESH_MAX = 12
#: how long the launcher tries the scenario's ``connect`` endpoints before it gives up
CONNECT_TIMEOUT_MS = 5000
#: lockstep Zenoh lease: how long a silent (starved, stopped) process keeps its links
LOCKSTEP_LEASE_S = 10.0


def run_lease(scn: Scenario) -> float:
    """The Zenoh lease of every process of the run, s.

    Lockstep has no deadline to miss: a process starved by a loaded host (or stopped for a
    while) must not lose its links, so the lease is long there."""
    lease = scn.zenoh.lease
    return lease if scn.timing.clock == "realtime" else max(lease, LOCKSTEP_LEASE_S)


@dataclass
class ZenohPlan:
    """What :func:`plan_zenoh` decided."""

    mine: ZenohSettings  # the launcher's own session
    child: dict[str, Any]  # every child's ``zenoh`` brief
    seeds: list[str]  # the endpoints the children connect to (run.json's ``connect``)
    security: str  # "none" or "mtls"
    topology_used: str  # "mesh", "router" or "external"
    secure: SecureFleet | None  # the run's CA, credentials and ACL under mTLS


def plan_zenoh(
    res: Resolved,
    opts: LaunchOptions,
    fleet: str,
    packs: Mapping[str, Sequence[int]] | None = None,
) -> ZenohPlan:
    """The launcher's own Zenoh settings and the ones its children get (module docstring);
    ``packs``: the pack processes (``--pack``), a certificate each under mTLS."""
    scn = res.scenario
    z = scn.zenoh
    lease = run_lease(scn)
    mode = env_mode() or z.mode
    mode = "peer" if mode == "router" else mode
    connect = env_connect() or tuple(z.connect)
    listen = tuple(opts.listen) or tuple(z.listen)
    security = choose_mode(opts.security or scn.security.mode, (*listen, *connect))
    user_listen = bool(listen)
    if not listen and not connect:
        listen = (loopback_endpoint(free_tcp_port()),)
    topology = opts.topology
    if security == "mtls":
        check_topology(topology)
        topology = "router"
    if topology == "auto":
        topology = "mesh" if res.topology.n <= MESH_MAX else "router"
    own_mode = mode
    if topology == "router" and not connect:
        # A full mesh of N+3 processes is (N+3)²/2 links, each with its own keep-alives
        # and threads' work: measured, 50 peers could not even all come up on 2 cores.
        own_mode, mode = "router", "client"
    topology_used = topology if not connect else "external"
    mine = ZenohSettings(
        mode=own_mode,
        listen=listen,
        connect=connect,
        multicast_scouting=z.multicast_scouting,
        gossip=z.gossip,
        lease_s=lease,
        config_file=z.config_file or None,
        # A router or seed nobody listens on must fail the run now, naming it, not
        # after the whole ready timeout (Zenoh's peers otherwise retry in silence).
        extra=(
            {"connect/timeout_ms": CONNECT_TIMEOUT_MS, "connect/exit_on_failure": True}
            if connect
            else {}
        ),
    )
    seeds = list(connect) or [
        e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "127.0.0.1") for e in listen
    ]
    child = {
        "mode": mode,
        "listen": ["tcp/127.0.0.1:0"] if mode == "peer" else [],
        "connect": seeds,
        "multicast_scouting": z.multicast_scouting,
        "gossip": z.gossip,
        "lease_s": lease,
        "config_file": z.config_file or None,
    }
    plan = ZenohPlan(mine, child, seeds, security, topology_used, None)
    if security == "mtls" and connect:
        timeout = scn.security.connect_timeout
        plan.mine = external_router(mine, connect, opts.credentials, bool(opts.spawn), timeout)
    elif security == "mtls":
        plan.secure = secure = secure_fleet(res, fleet, listen, user_listen, packs)
        plan.seeds = secure.connect
        plan.mine, plan.child = secure.router_settings(mine), secure.child_zenoh(child)
    return plan
