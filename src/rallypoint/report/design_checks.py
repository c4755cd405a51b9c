"""Pre-flight checks that need only the maths: T_s, network delay against the delay margin,
and whether the run is long enough to settle (after the reference's last move, with a
leader: a rally point that jumps at 60 s of an 88 s run leaves 28 s, not 88).

Each check is a :class:`Check` (ok / warn / FAIL with the numbers); the fleet-level checks
(memory, processes, ports, run directory) are in :mod:`rallypoint.fleet.preflight`, and both
are shared by ``rallypoint check``, ``up``, ``sweep`` and ``design``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from rallypoint.model.design import Controller
from rallypoint.model.margins import (
    delay_margin_periods,
    delayed_radius,
    max_stable_sample_period,
    sampled_stability,
)
from rallypoint.model.vehicle_loss import n_minus_1
from rallypoint.scenario.resolve import Resolved
from rallypoint.scenario.schema import STALENESS, LinkImpairment

__all__ = [
    "JITTER_WORST",
    "MARGIN_MAX_N",
    "MIN_TIME_CONSTANTS",
    "NOT_FOR_USER_LAW",
    "QUICK_DELAY_PERIODS",
    "SAMPLE_PERIOD_WARN_FRACTION",
    "Check",
    "continue_checks",
    "continue_refusals",
    "delay_checks",
    "design_checks",
    "duration_check",
    "failed",
    "forced",
    "last_move_s",
    "margin_function",
    "sample_period_check",
    "settling_estimate",
    "user_law_checks",
    "worst_delay_s",
]

Status = Literal["ok", "warn", "FAIL"]

#: T_s above this fraction of the largest stable one leaves little room for model error.
SAMPLE_PERIOD_WARN_FRACTION = 0.8
#: e^-4.6 ≈ 1 %: the slowest mode has shed 99 % of its amplitude after 4.6 time constants.
MIN_TIME_CONSTANTS = 4.6
#: Quantiles for jitter without an upper bound (normal: 3 σ; exponential: 99 %).
JITTER_WORST = {"uniform": 1.0, "normal": 3.0, "exponential": 4.6}
#: Up to this many periods of delay `up` tests stability at the configured delay alone
#: (one small eigenproblem) instead of searching for the whole margin.
QUICK_DELAY_PERIODS = 64


@dataclass(frozen=True)
class Check:
    """One pre-flight result: ``name`` (e.g. "memory"), status, a one-line message with the
    numbers, and the same numbers as data for ``--json``."""

    name: str
    status: Status
    message: str
    data: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        """``ok    memory: ...`` as printed by ``rallypoint check``."""
        return f"{self.status:<5} {self.name}: {self.message}"

    def to_json(self) -> dict[str, Any]:
        """The JSON form: name, status, message, data."""
        return {"name": self.name, "status": self.status, "message": self.message, **self.data}


def forced(checks: list[Check]) -> list[Check]:
    """``--force``: every FAIL becomes a warning (its message says it was forced)."""
    return [
        replace(c, status="warn", message=c.message + " (forced)") if c.status == "FAIL" else c
        for c in checks
    ]


def failed(checks: list[Check]) -> list[Check]:
    """The checks that refuse the run."""
    return [c for c in checks if c.status == "FAIL"]


# --- T_s ---------------------------------------------------------------------------------


def sample_period_check(res: Resolved, limit: float | None = None) -> Check:
    """T_s against the largest stable sample period (``limit`` if already computed)."""
    if res.user_law is not None:
        return user_law_checks(res)[0]
    ts = res.law.sample_period
    limit = max_stable_sample_period(res.design) if limit is None else limit
    ratio = ts / limit if limit > 0 else math.inf
    data = {"sample_period": ts, "max_stable_sample_period": limit, "ratio": ratio}
    text = f"T_s = {ts * 1e3:g} ms, largest stable {limit * 1e3:.3f} ms ({ratio:.0%} of it)"
    if ratio >= 1.0:
        return Check("sample period", "FAIL", text + ": the sampled loop is unstable", data)
    if ratio > SAMPLE_PERIOD_WARN_FRACTION:
        return Check(
            "sample period",
            "warn",
            text + f": above {SAMPLE_PERIOD_WARN_FRACTION:.0%}, little margin for model error",
            data,
        )
    return Check("sample period", "ok", text, data)


# --- delay against the delay margin -------------------------------------------------------


#: the largest fleet whose delay margin is computed (model.margins.delay_margin_periods)
MARGIN_MAX_N = 200


def _applies(policy: str, controller: Controller) -> bool:
    """Whether a staleness policy is one the controller can run: ``aligned`` re-pairs the
    pairwise terms, and the leader term has no pair (a leader-follower scenario with it is
    refused at load), so it is not listed beside a leader-follower run's own policy."""
    return not (policy == "aligned" and controller is Controller.LEADER_FOLLOWER)


def _worst_delay(link: LinkImpairment) -> float:
    return link.delay + JITTER_WORST.get(link.jitter_distribution, 1.0) * link.jitter


def worst_delay_s(res: Resolved) -> float:
    """The largest delay a neighbour estimate meets: fixed delay plus the jitter's worst
    case (uniform: +j; normal: 3 σ; exponential: 99 %), over the default and every link."""
    net = res.scenario.network
    default = net.impairment(0, 0)
    return max([_worst_delay(default), *(_worst_delay(link) for link in net.links)])


#: policy -> margin in periods (None: not computed for this fleet).
MarginFn = Callable[[Resolved], int | None]


def _supports_policy() -> bool:
    # The per-policy margins land in model.margins as a `policy=` keyword; until then the
    # model only knows hold-last.
    return "policy" in inspect.signature(delay_margin_periods).parameters


def margin_function(policy: str) -> MarginFn | None:
    """How to compute the delay margin of ``policy``, or None if the model cannot yet."""
    if _supports_policy():
        kw: dict[str, Any] = {"policy": policy}
        return lambda res: delay_margin_periods(
            res.design, res.topology, res.law.sample_period, **kw
        )
    if policy == "hold":
        return lambda res: delay_margin_periods(res.design, res.topology, res.law.sample_period)
    return None


def _stable_at(res: Resolved, periods: int, policy: str) -> float | None:
    """Spectral radius with ``periods``-old neighbour estimates, or None if not computable."""
    if policy != "hold" and not _supports_policy():
        return None
    kw: dict[str, Any] = {"policy": policy} if _supports_policy() else {}
    return delayed_radius(res.design, res.topology, res.law.sample_period, periods, **kw)


def _periods(k: int) -> str:
    return f"{k} period" if k == 1 else f"{k} periods"


def _probe_delay(
    res: Resolved, need: int, policy: str, name: str, text: str, data: dict[str, Any]
) -> Check | None:
    """The quick verdict: one eigenproblem at min(need, QUICK_DELAY_PERIODS) periods, or
    None when that does not decide (stable at the probe, but the probe is short of need)."""
    probe = min(need, QUICK_DELAY_PERIODS)
    radius = _stable_at(res, probe, policy)
    # Stability is lost once as the delay grows: unstable at probe <= need is beyond the
    # margin; stable at need itself is within it.
    if radius is None or (radius < 1.0 and probe < need):
        return None
    data = {**data, "radius": radius, "radius_at_periods": probe}
    if radius < 1.0:
        return Check(name, "ok", f"{text}: spectral radius {radius:.4f} < 1, stable", data)
    return Check(
        name,
        "warn",
        f"{text}: spectral radius {radius:.4f} >= 1 already at {_periods(probe)}: beyond "
        "the delay margin, the loop may go unstable",
        data,
    )


def delay_checks(
    res: Resolved,
    *,
    policies: tuple[str, ...] | None = None,
    margins: dict[str, int | None] | None = None,
    quick: bool = False,
) -> list[Check]:
    """The scenario's worst network delay (in periods) against each policy's delay margin.

    ``policies`` default: the scenario's own policy, and every known one when not ``quick``.
    ``margins`` already computed (e.g. by ``design``) are used as they are. ``quick`` (what
    ``up`` does): with no delay nothing is computed, and a small delay is tested directly
    (one eigenproblem) rather than searching for the whole margin.
    """
    if res.user_law is not None:
        return [user_law_checks(res)[1]]
    own = res.scenario.network.staleness
    if policies is None:
        others = (p for p in STALENESS if p != own and _applies(p, res.design.controller))
        policies = (own,) if quick else (own, *others)
    margins = dict(margins or {})
    ts = res.law.sample_period
    worst = worst_delay_s(res)
    need = math.ceil(worst / ts - 1e-9) if worst > 0 else 0
    data_base = {"worst_delay_s": worst, "delay_periods": need, "sample_period": ts}
    text = f"worst delay {worst * 1e3:g} ms = {_periods(need)} of T_s = {ts * 1e3:g} ms"
    if res.design.controller is Controller.CONVENTIONAL:
        return [Check("delay", "ok", text + "; no margin for the conventional baseline", data_base)]
    out: list[Check] = []
    for policy in policies:
        name = f"delay ({policy})" + ("" if policy == own else ", not this run's policy")
        data = {**data_base, "policy": policy}
        if quick and need == 0:
            out.append(Check(name, "ok", "no network delay configured", data))
            continue
        if quick and policy not in margins and res.topology.n <= 200:
            probed = _probe_delay(res, need, policy, name, text, data)
            if probed is not None:
                out.append(probed)
                continue
        if policy not in margins:
            fn = margin_function(policy)
            margins[policy] = fn(res) if fn is not None else None
            if fn is None:
                out.append(
                    Check(name, "ok", f"{text}; this model has no margin for {policy!r}", data)
                )
                continue
        margin = margins[policy]
        data["margin_periods"] = margin
        if margin is None:
            why = (
                f"N = {res.topology.n} > {MARGIN_MAX_N}"
                if res.topology.n > MARGIN_MAX_N
                else f"not defined for {res.design.controller.value}"
            )
            out.append(Check(name, "ok", f"{text}; margin not computed ({why})", data))
            continue
        within = need <= margin
        msg = f"{text}, margin {_periods(margin)} ({margin * ts * 1e3:g} ms)"
        out.append(
            Check(
                name,
                "ok" if within else "warn",
                msg if within else msg + ": beyond the margin, the loop may go unstable",
                data,
            )
        )
    return out


# --- duration against settling ------------------------------------------------------------


def last_move_s(res: Resolved) -> float:
    """When the reference last moves within the run: the time of the leader's last step
    that changes the rally point at or before ``timing.duration`` (0.0 without a leader, or
    with a rally point that never moves). A live ``rallypoint command`` is not foreseen."""
    profile = res.profile
    if profile is None:
        return 0.0
    duration = res.scenario.timing.duration
    last, level = 0.0, profile.steps[0][1]
    for t, x0 in profile.steps[1:]:
        if t > duration + 1e-9:
            break
        if x0 != level:
            last, level = t, x0
    return last


def _amplitude(res: Resolved) -> float:
    """The largest distance the fleet must close: its initial spread, and with a leader the
    farthest vehicle from the first rally point and the largest jump of the rally point
    within the run."""
    x = [float(a) for a in res.initial.x]
    amp = max(x) - min(x) if x else 0.0
    profile = res.profile
    if profile is not None:
        duration = res.scenario.timing.duration
        x0 = profile.steps[0][1]
        amp = max([amp, *(abs(a - x0) for a in x)])
        for t, level in profile.steps[1:]:
            if t > duration + 1e-9:
                break
            amp = max(amp, abs(level - x0))
            x0 = level
    return amp


def settling_estimate(res: Resolved) -> dict[str, float] | None:
    """How long the slowest sampled mode takes to settle, or None (no stationary state).

    The slowest mode's radius r gives the time constant τ = T_s / −ln r. The run needs
    ln(amplitude / criteria.spread) time constants for the spread to fall within the
    criteria, and at least :data:`MIN_TIME_CONSTANTS`; the amplitude is the initial spread,
    and with a leader also the farthest vehicle from the first rally point and the largest
    jump of the rally point (:func:`_amplitude`).
    """
    if res.user_law is not None or res.design.controller is Controller.CONVENTIONAL:
        return None
    ts = res.law.sample_period
    stab = sampled_stability(res.design, ts)
    r = stab.radius
    if not 0.0 < r < 1.0:
        return None
    tau = ts / -math.log(r)
    amplitude = _amplitude(res)
    tol = res.scenario.criteria.spread
    constants = max(MIN_TIME_CONSTANTS, math.log(amplitude / tol) if amplitude > tol else 0.0)
    return {
        "slowest_radius": r,
        "time_constant_s": tau,
        "time_constants": constants,
        "amplitude": amplitude,
        "settling_s": constants * tau + res.scenario.criteria.settle_window,
    }


def _radius(r: float) -> str:
    # Slow modes sit within 1e-6 of the unit circle: print the distance to it instead.
    return f"{r:.6f}" if r < 0.9999 else f"1 - {1.0 - r:.3g}"


def duration_check(res: Resolved) -> Check:
    """The time the run leaves after the reference's last move (all of ``timing.duration``
    without one) against the settling estimate of :func:`settling_estimate`: a warning when
    shorter (the run may end before the fleet is at rest on the last rally point)."""
    if res.user_law is not None:
        return user_law_checks(res)[2]
    duration = res.scenario.timing.duration
    est = settling_estimate(res)
    if est is None:
        return Check(
            "duration",
            "ok",
            f"{duration:g} s; no stationary state to wait for",
            {"duration": duration},
        )
    moved = last_move_s(res)
    left = duration - moved
    data = {"duration": duration, "last_move_s": moved, "time_after_last_move_s": left, **est}
    after = f", the rally point last moves at {moved:g} s ({left:g} s before the end)"
    text = (
        f"timing.duration = {duration:g} s{after if moved > 0 else ''}, settling ≈ "
        f"{est['settling_s']:.3g} s ({est['time_constants']:.1f} × τ = "
        f"{est['time_constant_s']:.3g} s of the slowest sampled mode, "
        f"|z| = {_radius(est['slowest_radius'])})"
    )
    if left < est["settling_s"]:
        why = " after the rally point's last move" if moved > 0 else ""
        return Check("duration", "warn", f"{text}: too short to settle{why}", data)
    return Check("duration", "ok", text, data)


def design_checks(
    res: Resolved,
    *,
    margins: dict[str, int | None] | None = None,
    max_stable: float | None = None,
    quick: bool = False,
) -> list[Check]:
    """T_s, delay and duration checks (what ``design`` prints and ``check`` starts with).

    A user law: :func:`user_law_checks` (the paper law's analyses do not apply)."""
    if res.user_law is not None:
        return user_law_checks(res)
    return [
        sample_period_check(res, max_stable),
        *delay_checks(res, margins=margins, quick=quick),
        duration_check(res),
        *continue_checks(res),
    ]


NOT_FOR_USER_LAW = "not computed for a user law"


def user_law_checks(res: Resolved) -> list[Check]:
    """A user law's maths checks: the largest stable T_s, the delay margins, the settling
    estimate and the N−1 table are the paper law's, so each says it was not computed
    (status ok, the numbers that are known in its data)."""
    ts = res.law.sample_period
    worst = worst_delay_s(res)
    need = math.ceil(worst / ts - 1e-9) if worst > 0 else 0
    duration = res.scenario.timing.duration
    checks = [
        Check(
            "sample period",
            "ok",
            f"T_s = {ts * 1e3:g} ms; the largest stable T_s is {NOT_FOR_USER_LAW}",
            {"sample_period": ts, "max_stable_sample_period": None},
        ),
        Check(
            "delay",
            "ok",
            f"worst delay {worst * 1e3:g} ms = {_periods(need)} of T_s = {ts * 1e3:g} ms; "
            f"the delay margin is {NOT_FOR_USER_LAW}",
            {"worst_delay_s": worst, "delay_periods": need, "sample_period": ts},
        ),
        Check(
            "duration",
            "ok",
            f"timing.duration = {duration:g} s; the settling estimate is {NOT_FOR_USER_LAW}",
            {"duration": duration},
        ),
    ]
    if res.scenario.supervision.vehicle == "continue":
        checks.append(
            Check("continue", "ok", f"the N−1 table (who the fleet survives) is {NOT_FOR_USER_LAW}")
        )
    return checks


def continue_refusals(res: Resolved) -> dict[str, str]:
    """``[supervision] vehicle = "continue"``: vehicle name -> why the fleet cannot go on
    without it, from the N−1 table (docs/algorithm-notes.md "Losing a vehicle (N−1)"):
    every loss whose verdict is not ``ok``. Empty for other policies, and for a user law
    (the N−1 table checks the paper law's gains: nothing is known to refuse)."""
    if res.scenario.supervision.vehicle != "continue" or res.user_law is not None:
        return {}
    if res.topology.n < 3:
        return {f"vehicle-{i + 1}": "a lone survivor has no graph" for i in range(res.topology.n)}
    rows = n_minus_1(res.design, res.topology, res.law)
    return {f"vehicle-{r.vehicle}": r.refusal for r in rows if r.refusal is not None}


def continue_checks(res: Resolved) -> list[Check]:
    """One line for a ``continue`` policy: which single losses would still stop the run."""
    if res.scenario.supervision.vehicle != "continue":
        return []
    refused = continue_refusals(res)
    if not refused:
        return [Check("continue", "ok", "the fleet survives the loss of any one vehicle (N−1)")]
    names = ", ".join(sorted(refused, key=lambda n: int(n.split("-")[1])))
    return [
        Check(
            "continue",
            "warn",
            f"losing {names} would still stop the run (N−1 table: "
            + "; ".join(refused[n] for n in sorted(refused))
            + ")",
            {"refused": refused},
        )
    ]
