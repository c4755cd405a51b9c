"""From a validated Scenario to the maths: topology, design, sampled law, initial state.

The schema loader checks types and sizes; this step checks what needs the maths —
connectivity, H ≻ 0, certification, a stable sampled loop — and reports each as a
ConfigError naming the key to change.

A user law (``controller = "module:Name"``) has no paper design: its :class:`Resolved`
holds a *plant-only* design (every gain zero, nothing certified; the controller field is
what the physics' sensor model needs: leader-follower with a ``[leader]``, leaderless
without), the plant sampled at T_s, the built law (:attr:`Resolved.user_law`) and its own
``predict`` of the stop point, if it has one.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rallypoint.model.agreement import predicted_agreement, predicted_agreement_sampled
from rallypoint.model.design import (
    Certification,
    Controller,
    Design,
    DesignError,
    Weights,
    design,
)
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.law import FleetFacts, Law
from rallypoint.model.margins import max_stable_sample_period, sampled_stability
from rallypoint.model.metrics import Tolerances
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import Cancellation, SampledLaw
from rallypoint.model.stationary_law import params_of
from rallypoint.model.topology import Topology, TopologyError
from rallypoint.plugin.law_loader import BUILTIN_LAWS
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.law_section import build_user_law
from rallypoint.scenario.schema import Scenario

__all__ = [
    "NOT_CERTIFIED",
    "Resolved",
    "conventional_variant",
    "fleet_facts",
    "plant_design",
    "profile_of",
    "resolve",
    "scenario_facts",
    "shape_of",
]

#: a user law's plant-only design certifies nothing (every number NaN, no mode checked)
NOT_CERTIFIED = Certification(
    controller_max_real=math.nan,
    observer_max_real=math.nan,
    controller_factor_range=(math.nan, math.nan),
    observer_factor_range=(math.nan, math.nan),
    modes_checked=0,
    exhaustive=False,
    closed_form_check=None,
)


@dataclass(frozen=True)
class Resolved:
    """A scenario with its maths built and checked.

    For a user law ``design`` is the plant-only design and ``law`` the plant sampled at T_s
    (its gains zero); ``user_law`` is the built law and ``user_prediction`` what its
    ``predict`` said (None without one). Both are None for the built-in laws.
    """

    scenario: Scenario
    topology: Topology
    shape: DisturbanceShape
    design: Design
    law: SampledLaw
    initial: InitialState
    profile: RallyProfile | None
    tolerances: Tolerances
    user_law: Law | None = field(default=None, compare=False)
    user_prediction: float | None = None

    @property
    def has_stop_point(self) -> bool:
        """Whether the fleet has a stop point of its own to predict and judge (the paper's
        leaderless law, Lemma 1); a leader's rally point or a user law's predict is not it."""
        return self.user_law is None and self.design.controller is Controller.LEADERLESS

    def hears_leader(self, i: int) -> bool:
        """Whether vehicle i (0-based) hears the leader's reference (b_i > 0 in a fleet with
        a leader whose law uses absolute measurements)."""
        return self.profile is not None and self.design.uses_absolute and self.topology.b[i] > 0

    def vehicle_law(self, staleness: str, aligned: dict[str, int]) -> tuple[str, dict[str, Any]]:
        """The law every vehicle's brief names: a user law's reference and its ``[law]``
        table, or a built-in law's class with the resolved sampled matrices and the
        staleness policy (``aligned``: the launcher's ``aligned_lag`` and
        ``aligned_history``)."""
        if self.user_law is not None and self.scenario.law_ref:
            return self.scenario.law_ref, dict(self.scenario.law_params)
        params = params_of(
            self.law,
            staleness,
            aligned_lag=aligned.get("aligned_lag", 0),
            aligned_history=aligned.get("aligned_history", 0),
        )
        return BUILTIN_LAWS[self.scenario.controller], params

    @property
    def law_name(self) -> str:
        """The law's display name: a user law's class name, else the built-in's name."""
        if self.user_law is not None:
            return type(self.user_law).__name__
        return self.design.controller.value

    @property
    def predicted_stop(self) -> float | None:
        """Where the sampled fleet should stop: the discrete Lemma 1 (leaderless), the final
        rally point (leader-follower), None (conventional: it never stops); a user law's own
        ``predict`` (None without one: never a made-up number)."""
        if self.user_law is not None:
            return self.user_prediction
        if self.profile is not None:
            return self.profile.final(self.scenario.timing.duration)
        return predicted_agreement_sampled(self.law, self.topology, self.initial)

    @property
    def predicted_stop_continuous(self) -> float | None:
        """Lemma 1 in continuous time (leaderless only; None for a user law)."""
        if self.user_law is not None:
            return None
        return predicted_agreement(self.design, self.topology, self.initial)


def scenario_facts(scn: Scenario) -> FleetFacts:
    """The fleet as a law's ``design`` and ``predict`` see it (:class:`FleetFacts`), with
    ``params`` the ``[law]`` table and ``rally_point`` the leader's final reference."""
    profile = profile_of(scn)
    d = scn.disturbance
    return FleetFacts(
        n=scn.n,
        edges=tuple((int(i), int(j), float(w)) for i, j, w in scn.graph.edges),
        absolute=tuple(int(i) for i in scn.graph.absolute),
        g1=scn.vehicle.g1,
        g2=scn.vehicle.g2,
        sample_period=scn.timing.sample_period,
        duration=scn.timing.duration,
        x=tuple(float(a) for a in scn.initial.x),
        v=tuple(float(a) for a in scn.initial.v),
        z=tuple(tuple(float(a) for a in row) for row in d.initial),
        S_d=tuple(tuple(float(a) for a in row) for row in d.S_d),
        C_d=tuple(float(a) for a in d.C_d),
        rally_point=profile.final(scn.timing.duration) if profile is not None else None,
        params=dict(scn.law_params),
    )


def fleet_facts(res: Resolved) -> FleetFacts:
    """:func:`scenario_facts` of a resolved scenario."""
    return scenario_facts(res.scenario)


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


def _initial(scn: Scenario, nz: int) -> InitialState:
    return InitialState(
        x=np.array(scn.initial.x, dtype=np.float64),
        v=np.array(scn.initial.v, dtype=np.float64),
        z=np.array(scn.disturbance.initial, dtype=np.float64).reshape(scn.n, nz),
        observer=np.array(scn.initial.observer, dtype=np.float64).reshape(scn.n, 2 + nz),
    )


def _tolerances(scn: Scenario) -> Tolerances:
    crit = scn.criteria
    return Tolerances(spread=crit.spread, speed=crit.speed, stop_error=crit.stop_error)


def plant_design(scn: Scenario, topo: Topology, shape: DisturbanceShape) -> Design:
    """A user law's plant-only design: every gain zero, the spectra of the graph, nothing
    certified; ``controller`` leader-follower with a leader (the sensor's b_i (y_i − y_0)
    then reads the leader's y_0), leaderless without."""
    ctrl = Controller.LEADER_FOLLOWER if scn.leader is not None else Controller.LEADERLESS
    try:
        spec = topo.spectra(need_h=any(b > 0 for b in topo.b))
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        raise ConfigError(
            scn.source, "graph.edges", "a graph whose spectra can be computed", str(exc)
        ) from exc
    return Design(
        controller=ctrl,
        shape=shape,
        g1=float(scn.vehicle.g1),
        g2=float(scn.vehicle.g2),
        alpha_v=0.0,
        k_cx=0.0,
        k_cv=0.0,
        K_cd=np.zeros(shape.nz),
        K_o=np.zeros(2 + shape.nz),
        spectra=spec,
        certification=NOT_CERTIFIED,
    )


def _predict(scn: Scenario, law: Law) -> float | None:
    """The law's ``predict(fleet)``, checked: a finite float or None (ConfigError otherwise,
    on ``controller``, naming the law's predict)."""
    hook = getattr(law, "predict", None)
    if hook is None:
        return None
    what = f"{type(law).__name__}.predict(fleet) to return a finite float or None"
    if not callable(hook):
        raise ConfigError(scn.source, "controller", what, f"predict = {hook!r}"[:200])
    try:
        value = hook(scenario_facts(scn))
    except Exception as exc:
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        raise ConfigError(scn.source, "controller", what, text) from None
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(scn.source, "controller", what, repr(value)[:200])
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(scn.source, "controller", what, repr(out))
    return out


def _resolve_user_law(scn: Scenario, law_ref: str) -> Resolved:
    """A user law's :class:`Resolved`: the plant, the built law and its prediction."""
    topo = Topology.from_edges(scn.n, scn.graph.edges, scn.graph.absolute)
    shape = shape_of(scn)
    plant = plant_design(scn, topo, shape)
    sampled = SampledLaw.build(plant, scn.timing.sample_period, Cancellation.HELD)
    law = build_user_law(scn.source, law_ref, scn.law_params)
    return Resolved(
        scn,
        topo,
        shape,
        plant,
        sampled,
        _initial(scn, shape.nz),
        profile_of(scn),
        _tolerances(scn),
        user_law=law,
        user_prediction=_predict(scn, law),
    )


def resolve(scn: Scenario, *, check_sampled: bool = True) -> Resolved:
    """Build and check the maths of a scenario; raise ConfigError naming the key at fault.

    A user law gets the plant-only maths (module docstring); ``check_sampled`` is the
    paper law's check and does not apply to it.
    """
    if scn.law_ref is not None:
        return _resolve_user_law(scn, scn.law_ref)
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
    ini = _initial(scn, shape.nz)
    res = Resolved(scn, topo, shape, des, law, ini, profile_of(scn), _tolerances(scn))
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
    measurements, no leader — for side-by-side comparison. For a user law: the built-in
    conventional law, designed with the default weights."""
    return replace(
        scn,
        controller=Controller.CONVENTIONAL.value,
        graph=replace(scn.graph, absolute=()),
        design=replace(scn.design, alpha_v=None),
        leader=None,
        law_ref=None,
        law_params={},
    )
