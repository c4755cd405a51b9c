"""What each process is told at start (its *brief*): its own part of the scenario, no more.

A vehicle gets its id, neighbours, b_i, the gains and the disturbance *shape*; only the
physics gets the truth (initial states, disturbance amplitudes). Briefs are JSON files in
the run directory, so a process can be started by hand or on another host. This module
holds the briefs and their file format only; :mod:`rallypoint.fleet.assemble` cuts them
out of a resolved scenario (the runtime never imports the scenario package).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rallypoint.model.errors import RallypointError
from rallypoint.model.profile import RallyProfile
from rallypoint.model.vehicle_kernel import VehicleKernel
from rallypoint.runtime.session import ZenohSettings

if TYPE_CHECKING:  # vehicle processes import this module; keep numpy and scipy out of them
    from rallypoint.model.sampled import SampledLaw
    from rallypoint.model.topology import Topology

__all__ = [
    "Brief",
    "BriefError",
    "DashboardBrief",
    "GainsSpec",
    "LeaderBrief",
    "PhysicsBrief",
    "RunInfo",
    "VehicleBrief",
    "read_brief",
    "topology_of",
    "write_brief",
]


class BriefError(ValueError, RallypointError):
    """A brief file that cannot be read (names the file and the problem)."""


@dataclass(frozen=True)
class RunInfo:
    """Facts every process of one run shares."""

    fleet: str
    n: int
    sample_period: float
    steps: int
    clock: str  # "realtime" | "lockstep"
    time_scale: float
    zenoh: dict[str, Any]
    has_leader: bool
    dashboard: bool = False
    #: realtime: how long past its deadline a step waits for missing inputs (fraction of T_s)
    input_wait: float = 0.5
    #: lockstep: re-publish the last messages after this long without progress (a message
    #: lost on the way then costs this long, not the run)
    lockstep_resend_s: float = 0.25
    #: lockstep: give up (and fail the run) after this long without any progress
    lockstep_timeout_s: float = 60.0
    #: run seed: every impaired link draws its faults from a stream seeded by it
    seed: int = 0
    #: every honest position, speed, control and reading is within ±this (runtime/trust.py)
    value_bound: float = 1e6
    #: the launcher's start and stop carry it; a stop without it is not obeyed ("" : any)
    run_token: str = ""
    #: scripted process faults: {"process", "action", "at_step", "for_s"} (fault_script.py)
    faults: list[dict[str, Any]] = field(default_factory=list)

    def zenoh_settings(self) -> ZenohSettings:
        """The Zenoh settings for this process."""
        z = dict(self.zenoh)
        return ZenohSettings(
            mode=z.get("mode", "peer"),
            listen=tuple(z.get("listen", ())),
            connect=tuple(z.get("connect", ())),
            multicast_scouting=bool(z.get("multicast_scouting", False)),
            gossip=bool(z.get("gossip", True)),
            lease_s=float(z.get("lease_s", 1.0)),
            config_file=z.get("config_file") or None,
            extra=dict(z.get("extra", {})),
        )


@dataclass(frozen=True)
class GainsSpec:
    """Serialisable form of :class:`rallypoint.model.design.Gains` plus the sampling choice."""

    controller: str
    shape: str
    S_d: list[list[float]]
    C_d: list[float]
    g1: float
    g2: float
    alpha_v: float
    k_cx: float
    k_cv: float
    K_cd: list[float]
    K_o: list[float]
    cancellation: str
    # The sampled matrices themselves, so every process runs the launcher's exact numbers
    # (and a vehicle needs no expm, hence no scipy).
    sample_period: float
    Phi: list[list[float]]
    Gamma_u: list[float]
    Gamma_eps: list[float]
    K_cd_sampled: list[float]

    @staticmethod
    def of(law: SampledLaw) -> GainsSpec:
        """From a sampled law."""
        g = law.design
        return GainsSpec(
            controller=g.controller.value,
            shape=g.shape.name,
            S_d=g.shape.S_d.tolist(),
            C_d=g.shape.C_d.tolist(),
            g1=g.g1,
            g2=g.g2,
            alpha_v=g.alpha_v,
            k_cx=g.k_cx,
            k_cv=g.k_cv,
            K_cd=g.K_cd.tolist(),
            K_o=g.K_o.tolist(),
            cancellation=law.cancellation.value,
            sample_period=law.sample_period,
            Phi=law.Phi.tolist(),
            Gamma_u=law.Gamma_u.tolist(),
            Gamma_eps=law.Gamma_eps.tolist(),
            K_cd_sampled=law.K_cd.tolist(),
        )

    def _check_period(self, sample_period: float) -> None:
        if sample_period != self.sample_period:
            raise ValueError(f"brief was built for T_s = {self.sample_period}, not {sample_period}")

    def kernel(self, sample_period: float) -> VehicleKernel:
        """The launcher's sampled law as a plain-float per-vehicle kernel (no numpy): what a
        vehicle process runs; the same numbers as :meth:`law` (docs/algorithm.md §6)."""
        self._check_period(sample_period)
        return VehicleKernel.build(
            controller=self.controller,
            g1=self.g1,
            g2=self.g2,
            alpha_v=self.alpha_v,
            k_cx=self.k_cx,
            k_cv=self.k_cv,
            K_cd=self.K_cd_sampled,
            Phi=self.Phi,
            Gamma_u=self.Gamma_u,
            Gamma_eps=self.Gamma_eps,
            sample_period=self.sample_period,
        )

    def law(self, sample_period: float) -> SampledLaw:
        """The sampled law with the launcher's matrices (same arithmetic as the reference)."""
        import numpy as np  # here: a vehicle process builds its kernel, never a numpy law

        from rallypoint.model.design import Controller, Gains
        from rallypoint.model.disturbance import DisturbanceShape
        from rallypoint.model.sampled import Cancellation, SampledLaw

        shape = DisturbanceShape(self.shape, np.array(self.S_d), np.array(self.C_d))
        gains = Gains(
            Controller(self.controller),
            shape,
            self.g1,
            self.g2,
            self.alpha_v,
            self.k_cx,
            self.k_cv,
            np.array(self.K_cd),
            np.array(self.K_o),
        )
        self._check_period(sample_period)
        return SampledLaw(
            design=gains,
            sample_period=self.sample_period,
            cancellation=Cancellation(self.cancellation),
            Phi=np.array(self.Phi),
            Gamma_u=np.array(self.Gamma_u),
            Gamma_eps=np.array(self.Gamma_eps),
            K_cd=np.array(self.K_cd_sampled),
        )


@dataclass(frozen=True)
class VehicleBrief:
    """Vehicle i's whole knowledge."""

    run: RunInfo
    id: int  # 1-based
    neighbours: list[tuple[int, float]]  # (1-based id, a_ij)
    b: float
    gains: GainsSpec
    observer0: list[float]
    #: impaired input links ("estimate:<j>", "sensor") -> LinkParams fields; see network_plan
    impair: dict[str, dict[str, Any]] = field(default_factory=dict)
    staleness: str = "hold"  # "hold" | "predict" | "aligned"
    aligned_history: int = 0  # aligned: stamps of own estimates kept (model/stationary_law.py)
    aligned_lag: int = 0  # aligned: consensus terms use neighbour stamps <= k - lag
    #: the law this vehicle runs: "module:Name" or "/abs/path.py:Name" (docs/laws.md)
    law_ref: str = ""
    #: what the law is built with, ``Law(law_params)``
    law_params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PhysicsBrief:
    """The truth: the graph (for the sensor model), the plant and its initial state."""

    run: RunInfo
    edges: list[tuple[int, int, float]]  # 1-based
    b: list[float]
    gains: GainsSpec
    plant0: list[list[float]]  # (N, 2+nz): x, v, z
    impair: dict[str, dict[str, Any]] = field(default_factory=dict)  # "control:<i>" links


@dataclass(frozen=True)
class DashboardBrief:
    """What the dashboard is told: where to send its recording and how to draw the fleet.

    It holds no truth the vehicles lack (no initial states, no disturbance amplitudes):
    the graph, who measures absolutely, the disturbance output map C_d (to turn ẑ into
    d̂ = C_d ẑ), the predicted stop point, a frame for the road view and design facts.
    """

    run: RunInfo
    run_id: str
    title: str
    sink: str  # save | spawn | serve | connect
    url: str  # connect: the viewer's gRPC URL
    web_port: int
    grpc_port: int
    recording: str  # the recording's name (and id): the run id
    rrd_path: str  # the .rrd the recording is written (or teed) into; "" for none
    report_path: str  # dashboard.json: the dashboard's own counters, written at exit
    edges: list[tuple[int, int, float]]  # 1-based
    absolute: list[int]
    controller: str
    C_d: list[float]
    predicted_stop: float | None
    x_range: list[float] | None
    design: dict[str, Any] = field(default_factory=dict)
    #: wall seconds a sample may wait before the dashboard downsamples (it says so)
    max_lag_s: float = 1.0
    #: wall seconds between flushes to Rerun (one chunk per entity each): a viewer ingests
    #: per chunk, so fewer, larger chunks keep it current (streaming) and load fast (files)
    flush_s: float = 0.5
    #: the names of the floats the vehicles' law shares each step (docs/laws.md), whose
    #: shares records the estimate keys then carry; empty: the estimate layout (x, v, u, ẑ),
    #: the built-in laws' (and a brief written before user laws)
    shares: list[str] = field(default_factory=list)
    #: [p05, p95]: the predicted 90 % interval of the stop point under the scenario's random
    #: faults (design's predicted_stop_distribution); None without random faults or stop point
    stop_interval: list[float] | None = None


@dataclass(frozen=True)
class LeaderBrief:
    """The rally-point profile."""

    run: RunInfo
    steps: list[tuple[float, float]]
    absolute: list[int] = field(default_factory=list)  # who hears the leader (for docs/dash)

    def profile(self) -> RallyProfile:
        """The profile object."""
        return RallyProfile(tuple((float(t), float(x)) for t, x in self.steps))


def topology_of(spec: PhysicsBrief) -> Topology:
    """Rebuild the graph the physics senses with."""
    from rallypoint.model.topology import Topology

    absolute = [i + 1 for i, b in enumerate(spec.b) if b > 0]
    return Topology.from_edges(spec.run.n, spec.edges, absolute)


Brief = VehicleBrief | PhysicsBrief | LeaderBrief | DashboardBrief


def write_brief(path: Path, spec: Brief) -> Path:
    """Write a spec as JSON."""
    path.write_text(json.dumps({"kind": type(spec).__name__, **asdict(spec)}, indent=1))
    return path


def read_brief(path: str | Path) -> Brief:
    """Read a brief file written by :func:`write_brief`; BriefError names the file on failure."""
    try:
        raw = json.loads(Path(path).read_text())
        kind = raw.pop("kind")
        run = RunInfo(**raw.pop("run"))
        gains = GainsSpec(**raw.pop("gains")) if "gains" in raw else None
        if kind == "VehicleBrief":
            raw["neighbours"] = [(int(j), float(w)) for j, w in raw["neighbours"]]
            return VehicleBrief(run=run, gains=gains, **raw)  # type: ignore[arg-type]
        if kind == "PhysicsBrief":
            raw["edges"] = [(int(i), int(j), float(w)) for i, j, w in raw["edges"]]
            return PhysicsBrief(run=run, gains=gains, **raw)  # type: ignore[arg-type]
        if kind == "LeaderBrief":
            return LeaderBrief(run=run, **raw)
        if kind == "DashboardBrief":
            raw["edges"] = [(int(i), int(j), float(w)) for i, j, w in raw["edges"]]
            return DashboardBrief(run=run, **raw)
        raise BriefError(
            f"{path}: kind: expected VehicleBrief, PhysicsBrief, LeaderBrief or DashboardBrief"
        )
    except BriefError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BriefError(f"{path}: not a valid rallypoint brief file ({exc})") from exc
