"""From a validated Scenario to the maths: topology, design, sampled law, initial state.

The schema loader checks types and sizes; this step checks what needs the maths —
connectivity, H ≻ 0, certification, a stable sampled loop — and reports each as a
ConfigError naming the key to change.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from rallypoint.model.agreement import predicted_agreement, predicted_agreement_sampled
from rallypoint.model.design import Controller, Design, DesignError, Weights, design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.margins import max_stable_sample_period, sampled_stability
from rallypoint.model.metrics import Tolerances
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology, TopologyError
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.schema import Scenario


@dataclass(frozen=True)
class Resolved:
    """A scenario with its maths built and checked."""

    scenario: Scenario
    topology: Topology
    shape: DisturbanceShape
    design: Design
    law: SampledLaw
    initial: InitialState
    profile: RallyProfile | None
    tolerances: Tolerances

    @property
    def predicted_stop(self) -> float | None:
        """Where the sampled fleet should stop: the discrete Lemma 1 (leaderless), the final
        rally point (leader-follower), None (conventional: it never stops)."""
        if self.profile is not None:
            return self.profile.final(self.scenario.timing.duration)
        return predicted_agreement_sampled(self.law, self.topology, self.initial)

    @property
    def predicted_stop_continuous(self) -> float | None:
        """Lemma 1 in continuous time (leaderless only)."""
        return predicted_agreement(self.design, self.topology, self.initial)


def shape_of(scn: Scenario) -> DisturbanceShape:
    """The model's exosystem for the scenario's disturbance section."""
    d = scn.disturbance
    return DisturbanceShape(
        d.shape, np.array(d.S_d, dtype=np.float64), np.array(d.C_d, dtype=np.float64)
    )


def profile_of(scn: Scenario) -> RallyProfile | None:
    """The leader's x_0(t), or None without a leader."""
    lead = scn.leader
    if lead is None:
        return None
    if lead.profile == "constant":
        return RallyProfile.constant(lead.x0 or 0.0)
    if lead.profile == "square":
        return RallyProfile.square(
            lead.low or 0.0,
            lead.high or 0.0,
            lead.half_period or 1.0,
            lead.start or 0.0,
            scn.timing.duration,
        )
    return RallyProfile.from_steps(lead.steps)


def _design(scn: Scenario, topo: Topology, shape: DisturbanceShape, weights: Weights) -> Design:
    """The model's design, its failures as ConfigError naming the key at fault."""
    src = scn.source
    try:
        return design(
            topo,
            shape,
            controller=scn.controller,
            g1=scn.vehicle.g1,
            g2=scn.vehicle.g2,
            weights=weights,
        )
    except TopologyError as exc:
        key = "graph.edges" if "not connected" in str(exc) else "graph.absolute"
        raise ConfigError(src, key, "a graph the controller can run on", str(exc)) from exc
    except DesignError as exc:
        raise ConfigError(src, "design", "a design that passes certification", str(exc)) from exc
    except (np.linalg.LinAlgError, ValueError) as exc:
        # Extreme values (r_c = 1e-300, g1 = 1e-300, omega = 1e300) overflow the Riccati
        # solvers: LinAlgError, or scipy's ValueError for infs/NaNs it computed itself.
        raise ConfigError(
            src,
            "design",
            "weights and vehicle gains the numerical solvers can handle",
            f"{exc} ({type(exc).__name__})",
        ) from exc


def resolve(scn: Scenario, *, check_sampled: bool = True) -> Resolved:
    """Build and check the maths of a scenario; raise ConfigError naming the key at fault."""
    src = scn.source
    topo = Topology.from_edges(scn.n, scn.graph.edges, scn.graph.absolute)
    shape = shape_of(scn)
    ds = scn.design
    weights = Weights(
        alpha_v=ds.alpha_v if ds.alpha_v is not None else 1.0,
        Q_c=np.array(ds.Q_c, dtype=np.float64),
        r_c=ds.r_c,
        Q_o=np.array(ds.Q_o, dtype=np.float64),
        r_o=ds.r_o,
    )
    # Numerical warnings of a design that then fails would break the one-line error: keep
    # them back, and re-issue them only if the design succeeds.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        des = _design(scn, topo, shape, weights)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    ts = scn.timing.sample_period
    if check_sampled and not sampled_stability(des, ts).stable:
        limit = max_stable_sample_period(des)
        raise ConfigError(
            src,
            "timing.sample_period",
            f"a sample period below the largest stable one ({limit * 1e3:.3f} ms)",
            f"{ts * 1e3:g} ms (the sampled loop is unstable)",
        )
    law = SampledLaw.build(des, ts, scn.design.cancellation)
    ini = InitialState(
        x=np.array(scn.initial.x, dtype=np.float64),
        v=np.array(scn.initial.v, dtype=np.float64),
        z=np.array(scn.disturbance.initial, dtype=np.float64).reshape(scn.n, shape.nz),
        observer=np.array(scn.initial.observer, dtype=np.float64).reshape(scn.n, 2 + shape.nz),
    )
    crit = scn.criteria
    tol = Tolerances(spread=crit.spread, speed=crit.speed, stop_error=crit.stop_error)
    res = Resolved(scn, topo, shape, des, law, ini, profile_of(scn), tol)
    stops = (res.predicted_stop, res.predicted_stop_continuous)
    if not all(p is None or math.isfinite(p) for p in stops):
        raise ConfigError(
            src,
            "initial",
            "initial states and disturbances small enough for a finite stop point",
            "a predicted stop point that overflows",
        )
    return res


def conventional_variant(scn: Scenario) -> Scenario:
    """The same fleet under the paper's conventional baseline (§5): no α_v, no absolute
    measurements, no leader — for side-by-side comparison."""
    return replace(
        scn,
        controller=Controller.CONVENTIONAL.value,
        graph=replace(scn.graph, absolute=()),
        design=replace(scn.design, alpha_v=None),
        leader=None,
    )
