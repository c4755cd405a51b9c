"""What each process is told at start: its own part of the scenario, nothing more.

A vehicle gets its id, neighbours, b_i, the gains and the disturbance *shape*; only the
physics gets the truth (initial states, disturbance amplitudes). Specs are JSON files in
the run directory, so a process can be started by hand or on another host.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rallypoint.model.design import Controller, Gains
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.profile import RallyProfile
from rallypoint.model.sampled import Cancellation, SampledLaw
from rallypoint.runtime import network_plan
from rallypoint.runtime.own_history import aligned_fields
from rallypoint.runtime.session import ZenohSettings

if TYPE_CHECKING:  # vehicle processes import this module; keep scipy out of them
    from rallypoint.model.topology import Topology
    from rallypoint.scenario.resolve import Resolved


class SpecError(ValueError):
    """A spec file that cannot be read (names the file and the problem)."""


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
    #: lockstep: give up (and fail the run) if a step's inputs take longer than this
    lockstep_timeout_s: float = 20.0
    #: run seed: every impaired link draws its faults from a stream seeded by it
    seed: int = 0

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

    def law(self, sample_period: float) -> SampledLaw:
        """The sampled law with the launcher's matrices (same arithmetic as the reference)."""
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
        if sample_period != self.sample_period:
            raise ValueError(f"brief was built for T_s = {self.sample_period}, not {sample_period}")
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
    aligned_history: int = 0  # aligned: stamps of own estimates kept (own_history.py)
    aligned_lag: int = 0  # aligned: consensus terms use neighbour stamps <= k - lag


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


def build_briefs(
    res: Resolved, run: RunInfo
) -> tuple[PhysicsBrief, list[VehicleBrief], LeaderBrief | None]:
    """Split a resolved scenario into what each process may know."""
    gains = GainsSpec.of(res.law)
    topo = res.topology
    vehicles = [
        VehicleBrief(
            run=run,
            id=i + 1,
            neighbours=[(j + 1, w) for j, w in sorted(topo.neighbours(i).items())],
            b=float(topo.b[i]) if res.design.uses_absolute else 0.0,
            gains=gains,
            observer0=res.initial.observer[i].tolist(),
            impair=network_plan.vehicle_links(
                res.scenario, i + 1, [j + 1 for j in sorted(topo.neighbours(i))]
            ),
            staleness=res.scenario.network.staleness,
            **aligned_fields(res.scenario.network, run.sample_period, run.clock),
        )
        for i in range(topo.n)
    ]
    physics = PhysicsBrief(
        run=run,
        edges=[(i + 1, j + 1, w) for i, j, w in topo.edges],
        b=[float(b) if res.design.uses_absolute else 0.0 for b in topo.b],
        gains=gains,
        plant0=res.initial.plant.tolist(),
        impair=network_plan.control_links(res.scenario, topo.n),
    )
    leader = None
    if res.profile is not None:
        leader = LeaderBrief(
            run=run,
            steps=[list(s) for s in res.profile.steps],  # type: ignore[misc]
            absolute=[i + 1 for i, b in enumerate(topo.b) if b > 0],
        )
    return physics, vehicles, leader


Brief = VehicleBrief | PhysicsBrief | LeaderBrief | DashboardBrief


def dashboard_facts(res: Resolved, report: dict[str, Any] | None = None) -> dict[str, Any]:
    """The display facts of a scenario (the fields of :class:`DashboardBrief` after run info).

    ``report`` is the launcher's design report, if computed; it adds the sampled stability
    and delay margins to the design facts.
    """
    topo, des = res.topology, res.design
    predicted = res.predicted_stop if des.controller is Controller.LEADERLESS else None
    xs = [float(a) for a in res.initial.x]
    if predicted is not None and np.isfinite(predicted):
        xs.append(float(predicted))
    else:
        predicted = None
    if res.profile is not None:
        xs += [float(x) for _, x in res.profile.steps]
    lo, hi = min(xs), max(xs)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    design: dict[str, Any] = {
        "k_cx": float(des.k_cx),
        "k_cv": float(des.k_cv),
        "alpha_v": float(des.alpha_v),
        "K_o": ", ".join(f"{a:.5g}" for a in des.K_o),
        "lambda2": float(des.spectra.lambda2),
        "mu1": float(des.spectra.mu1),
        "disturbance shape": des.shape.name,
    }
    if report is not None:
        for key in (
            "max_stable_sample_period",
            "delay_margin_periods",
            "predicted_agreement_continuous",
        ):
            value = report.get(key)
            if value is not None:
                design[key.replace("_", " ")] = value
    return {
        "edges": [(i + 1, j + 1, float(w)) for i, j, w in topo.edges],
        "absolute": [i + 1 for i, b in enumerate(topo.b) if b > 0],
        "controller": des.controller.value,
        "C_d": [float(a) for a in des.shape.C_d],
        "predicted_stop": predicted,
        "x_range": [lo, hi],
        "design": design,
    }


def build_dashboard_brief(
    res: Resolved,
    run: RunInfo,
    *,
    run_id: str,
    sink: str,
    rrd_path: str,
    report_path: str,
    url: str = "",
    web_port: int = 9090,
    grpc_port: int = 9876,
    report: dict[str, Any] | None = None,
) -> DashboardBrief:
    """The dashboard's brief for a run (recording named after the run id).

    Lockstep runs faster than real time and its recording is the deliverable, so the
    dashboard tolerates a longer lag there before it downsamples.
    """
    return DashboardBrief(
        run=run,
        run_id=run_id,
        title=res.scenario.name,
        sink=sink,
        url=url,
        web_port=web_port,
        grpc_port=grpc_port,
        recording=run_id,
        rrd_path=rrd_path,
        report_path=report_path,
        max_lag_s=30.0 if run.clock == "lockstep" else 1.0,
        flush_s=1.0 if sink == "save" else 0.5,
        **dashboard_facts(res, report),
    )


def write_brief(path: Path, spec: Brief) -> Path:
    """Write a spec as JSON."""
    path.write_text(json.dumps({"kind": type(spec).__name__, **asdict(spec)}, indent=1))
    return path


def read_brief(path: str | Path) -> Brief:
    """Read a spec file written by :func:`write_brief`; SpecError names the file on failure."""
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
        raise SpecError(
            f"{path}: kind: expected VehicleBrief, PhysicsBrief, LeaderBrief or DashboardBrief"
        )
    except SpecError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SpecError(f"{path}: not a valid rallypoint spec file ({exc})") from exc
