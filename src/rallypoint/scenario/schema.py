"""The resolved scenario: frozen dataclasses with every default filled in.

Everything random (generated graphs, initial states, disturbance amplitudes) is already
drawn, so downstream code never re-derives it. Vehicle ids are 1-based everywhere.
Vectors and matrices are tuples (hashable); convert with ``numpy.asarray``.
A field that does not apply to the chosen options is ``None`` (e.g. ``omega`` for a
constant disturbance, ``alpha_v`` for leader-follower).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.link_faults import LinkFaults

__all__ = [
    "CANCELLATIONS",
    "CLOCKS",
    "CONTROLLERS",
    "DISTURBANCE_SHAPES",
    "GRAPH_KINDS",
    "JITTER_DISTRIBUTIONS",
    "LEADER_PROFILES",
    "RERUN_SINKS",
    "SECURITY_MODES",
    "STALENESS",
    "VEHICLE_POLICIES",
    "ZENOH_MODES",
    "CriteriaSpec",
    "DesignSpec",
    "DisturbanceSpec",
    "Edge",
    "GraphSpec",
    "InitialSpec",
    "LeaderSpec",
    "LinkImpairment",
    "Matrix",
    "NetworkSpec",
    "Outage",
    "ProcessFault",
    "ProcessesSpec",
    "RerunSpec",
    "Scenario",
    "SecuritySpec",
    "SupervisionSpec",
    "TimingSpec",
    "VehicleSpec",
    "ZenohSpec",
    "disturbance_matrices",
]

Vector = tuple[float, ...]
Matrix = tuple[tuple[float, ...], ...]
Edge = tuple[int, int, float]

CONTROLLERS = ("leaderless", "leader_follower", "conventional")
"""The built-in laws' names; any other ``controller`` is a law reference (``"module:Name"``)."""
GRAPH_KINDS = ("edges", "path", "ring", "star", "complete", "grid", "random_geometric")
DISTURBANCE_SHAPES = ("constant", "ramp", "sinusoid", "constant_sinusoid", "custom")
CANCELLATIONS = ("interval_mean", "held")
LEADER_PROFILES = ("constant", "square", "steps")
CLOCKS = ("realtime", "lockstep")
JITTER_DISTRIBUTIONS = ("uniform", "normal", "exponential")
STALENESS = ("hold", "predict", "aligned")
ZENOH_MODES = ("peer", "client", "router")
RERUN_SINKS = ("save", "spawn", "serve", "connect", "none")
SECURITY_MODES = ("auto", "none", "mtls")


def disturbance_matrices(shape: str, omega: float | None) -> tuple[Matrix, Vector]:
    """``(S_d, C_d)`` of a preset exosystem (docs/algorithm.md §2); not for ``custom``."""
    w = 0.0 if omega is None else omega
    if shape == "constant":
        ds = DisturbanceShape.constant()
    elif shape == "ramp":
        ds = DisturbanceShape.ramp()
    elif shape == "sinusoid":
        ds = DisturbanceShape.sinusoid(w)
    elif shape == "constant_sinusoid":
        ds = DisturbanceShape.constant_sinusoid(w)
    else:
        raise ValueError(f"no preset exosystem for disturbance shape {shape!r}")
    return tuple(tuple(float(a) for a in row) for row in ds.S_d), tuple(float(a) for a in ds.C_d)


@dataclass(frozen=True)
class VehicleSpec:
    """Double integrator with absolute output ``y = g1 x + g2 v`` (``g1 != 0``)."""

    g1: float = 1.0
    g2: float = 0.0


@dataclass(frozen=True)
class GraphSpec:
    """Undirected communication graph and the vehicles with an absolute measurement.

    ``edges`` holds ``(i, j, w)`` with ``i < j`` (1-based) and weight ``w > 0``, generators
    already expanded. ``absolute`` is the sorted ids with ``b_i = 1`` (leader-follower: the
    vehicles that hear the leader; conventional: always empty). ``rows``/``cols`` (grid),
    ``radius``/``seed`` (random_geometric) record the generator's parameters.
    """

    kind: str
    n: int
    edges: tuple[Edge, ...]
    absolute: tuple[int, ...]
    rows: int | None = None
    cols: int | None = None
    radius: float | None = None
    seed: int | None = None


@dataclass(frozen=True)
class DisturbanceSpec:
    """Exosystem ``ż_i = S_d z_i, d_i = C_d z_i`` and every vehicle's true ``z_i(0)``.

    ``initial`` is N rows of ``nz`` numbers; ``omega`` is set for the sinusoidal shapes only.
    """

    shape: str
    nz: int
    S_d: Matrix
    C_d: Vector
    initial: Matrix
    omega: float | None = None


@dataclass(frozen=True)
class InitialSpec:
    """True initial positions/velocities (N each) and observer states (N x (2+nz))."""

    x: Vector
    v: Vector
    observer: Matrix


@dataclass(frozen=True)
class DesignSpec:
    """Gain-design weights (docs/algorithm.md §3-§4); ``alpha_v`` is ``None`` unless leaderless."""

    Q_c: Matrix
    r_c: float
    Q_o: Matrix
    r_o: float
    cancellation: str = "interval_mean"
    alpha_v: float | None = None


@dataclass(frozen=True)
class LeaderSpec:
    """The leader's rally-point profile ``x0(t)`` (leader-follower only).

    ``constant`` uses ``x0``; ``square`` uses ``low``/``high``/``half_period``/``start``;
    ``steps`` uses ``steps`` = ``((t, x0), ...)`` with strictly increasing ``t`` from 0.
    """

    profile: str
    x0: float | None = None
    low: float | None = None
    high: float | None = None
    half_period: float | None = None
    start: float | None = None
    steps: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class TimingSpec:
    """Sample period ``T_s``, simulated duration, clock and recording decimation."""

    sample_period: float = 0.01
    duration: float = 30.0
    clock: str = "realtime"
    time_scale: float = 1.0
    record_every: int = 1

    @property
    def steps(self) -> int:
        """Number of sample periods in the run, ``round(duration / sample_period)``."""
        return round(self.duration / self.sample_period)


@dataclass(frozen=True)
class CriteriaSpec:
    """What counts as stationary consensus at the end of a run."""

    spread: float = 0.05
    speed: float = 1e-3
    stop_error: float = 0.05
    settle_window: float = 1.0


@dataclass(frozen=True, kw_only=True)
class LinkImpairment(LinkFaults):
    """The faults (:class:`LinkFaults`) of one directed link ``src -> dst``, applied at the
    receiver ``dst``."""

    src: int
    dst: int


@dataclass(frozen=True)
class Outage:
    """A scripted outage ``[start, end)``: a whole vehicle or one directed link ``(src, dst)``."""

    start: float
    end: float
    vehicle: int | None = None
    link: tuple[int, int] | None = None


@dataclass(frozen=True)
class NetworkSpec(LinkFaults):
    """The default faults (:class:`LinkFaults`) of every directed link, per-link overrides,
    outages, and what a vehicle does with a stale estimate.

    ``links`` holds fully resolved overrides (defaults filled in); use :meth:`impairment`.
    """

    staleness: str = "hold"
    impair_sensor: bool = False
    impair_control: bool = False
    links: tuple[LinkImpairment, ...] = ()
    outages: tuple[Outage, ...] = ()

    def impairment(self, src: int, dst: int) -> LinkImpairment:
        """The impairment of directed link ``src -> dst``: its override or the defaults."""
        for link in self.links:
            if (link.src, link.dst) == (src, dst):
                return link
        return LinkImpairment(src=src, dst=dst, **self.faults())


@dataclass(frozen=True)
class ZenohSpec:
    """Zenoh session settings.

    ``config_file`` is an absolute path (or ``""``); ``fleet = ""`` means "generated per run".
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    lease: float = 1.0
    config_file: str = ""
    fleet: str = ""


@dataclass(frozen=True)
class RerunSpec:
    """Where the dashboard sends its Rerun stream."""

    sink: str = "save"
    url: str = ""
    web_port: int = 9090
    grpc_port: int = 9876


@dataclass(frozen=True)
class ProcessFault:
    """``[[faults]]``: ``process`` does ``action`` at simulated time ``at`` (scenario/faults.py)."""

    process: str
    action: str
    at: float
    hold: float = 0.0  # hang: seconds stopped (TOML key ``for``)


#: what the launcher may do when a vehicle fails ([supervision] vehicle)
VEHICLE_POLICIES = ("fail", "continue", "restart")


@dataclass(frozen=True)
class SupervisionSpec:
    """``[supervision]``: the launcher's policy for failed processes (scenario/supervision.py)."""

    vehicle: str = "fail"
    max_restarts: int = 3
    backoff: float = 0.5


@dataclass(frozen=True)
class ProcessesSpec:
    """``[processes]``: how the vehicles are spread over OS processes (scenario/processes.py).

    ``vehicles_per_process`` K: vehicles 1..K run in the first process, K+1..2K in the
    next, …, each pack on one Zenoh session (docs/runtime.md, "Hosts"); 1 is a process per
    vehicle.
    """

    vehicles_per_process: int = 1


@dataclass(frozen=True)
class SecuritySpec:
    """``[security]``: who may join the fleet's Zenoh network (docs/runtime.md, "Security").

    ``mode = "mtls"``: a CA per run, a certificate per process, one TLS router with an
    access-control list cut from the graph; ``"none"``: open (loopback only, unless forced);
    ``"auto"``: mtls as soon as any endpoint is not on loopback. ``connect_timeout``: how
    long a secure process tries to reach the router before it exits with the reason.
    """

    mode: str = "auto"
    connect_timeout: float = 10.0


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario; ``n`` is the vehicle count, ``source`` the file read.

    ``controller`` is a built-in law's name (:data:`CONTROLLERS`) or a law reference as
    written (``"package.module:Name"``, ``"path/to/law.py:Name"``). For a reference,
    ``law_ref`` is it with its path made absolute (a run directory re-loads the same file)
    and ``law_params`` the ``[law]`` table; ``design`` then holds unused defaults. For a
    built-in law ``law_ref`` is None and ``law_params`` empty.
    """

    source: str
    name: str
    description: str
    controller: str
    seed: int
    n: int
    vehicle: VehicleSpec
    graph: GraphSpec
    disturbance: DisturbanceSpec
    initial: InitialSpec
    design: DesignSpec
    timing: TimingSpec
    criteria: CriteriaSpec
    network: NetworkSpec
    zenoh: ZenohSpec
    rerun: RerunSpec
    leader: LeaderSpec | None = None
    supervision: SupervisionSpec = field(default_factory=lambda: SupervisionSpec())
    faults: tuple[ProcessFault, ...] = ()
    security: SecuritySpec = field(default_factory=lambda: SecuritySpec())
    processes: ProcessesSpec = field(default_factory=lambda: ProcessesSpec())
    law_ref: str | None = None
    law_params: dict[str, Any] = field(default_factory=dict, hash=False)

    @property
    def is_user_law(self) -> bool:
        """Whether ``controller`` names a law by reference (not a built-in law)."""
        return self.law_ref is not None
