"""What the dashboard shows about a scenario besides the live data: graph, frame, design,
and the predicted stop point with, under random faults, its predicted 90 % interval."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rallypoint.model.errors import RallypointError
from rallypoint.model.reference import SimResult
from rallypoint.report.stop_report import stop_distributions
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved

__all__ = ["INTERVAL_SAMPLES", "dashboard_facts", "stop_interval"]

INTERVAL_SAMPLES = 100
"""Lockstep runs of the model for the stop interval when no design report brings one."""


def stop_interval(
    res: Resolved, report: dict[str, Any] | None = None, *, samples: int = INTERVAL_SAMPLES
) -> dict[str, Any] | None:
    """The stop point's predicted distribution under the scenario's random faults, for the
    scenario's own staleness policy (``StopDistribution.as_dict()``: ``p05``, ``p95``, ...),
    or None (no random faults, no stop point, or a distribution that is not finite).

    From the design report when it carries one (``predicted_stop_distribution``: the
    launcher computes it for every run anyway); otherwise :func:`stop_distributions` with
    ``samples`` lockstep runs (run seeds from the scenario's seed on).
    """
    if report is not None and "predicted_stop_distribution" in report:
        found = report["predicted_stop_distribution"]
    else:
        own = res.scenario.network.staleness
        try:
            dists = stop_distributions(res, samples=samples, policies=(own,))
        except (RallypointError, ValueError, FloatingPointError):
            dists = None
        found = dists[own].as_dict() if dists else None
    if not isinstance(found, dict):
        return None
    p05, p95 = found.get("p05"), found.get("p95")
    ok = all(isinstance(v, int | float) and math.isfinite(v) for v in (p05, p95))
    return found if ok else None


def dashboard_facts(res: Resolved, report: dict[str, Any] | None = None) -> dict[str, Any]:
    """The display facts of a scenario (the fields of :class:`DashboardBrief` after run info).

    ``report`` is the launcher's design report, if computed; it adds the sampled stability
    and delay margins to the design facts, and brings the stop point's predicted
    distribution under random faults (:func:`stop_interval`, computed here without it):
    ``stop_interval`` [p05, p95], which the road frame also holds. A user law
    (``res.user_law`` set) has no paper gains: the facts name the law, its reference,
    shares and parameters (and what its ``design`` hook said, from ``report``), and its
    stop point is its own ``predict``'s (None, shown as "no prediction", without one).
    """
    topo, des = res.topology, res.design
    user = getattr(res, "user_law", None) is not None
    # a user law's own predict (leader or not), the paper's leaderless stop point, else none
    predicted = res.predicted_stop if user or res.has_stop_point else None
    xs = [float(a) for a in res.initial.x]
    if predicted is not None and np.isfinite(predicted):
        xs.append(float(predicted))
    else:
        predicted = None
    if res.profile is not None:
        xs += [float(x) for _, x in res.profile.steps]
    dist = stop_interval(res, report) if predicted is not None else None
    interval = [float(dist["p05"]), float(dist["p95"])] if dist is not None else None
    xs += interval or []
    xs += _envelope(res)
    lo, hi = min(xs), max(xs)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    design: dict[str, Any]
    if user:
        design = _user_law_design(res, report)
    else:
        design = {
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
    if dist is not None and interval is not None:
        design["stop point, 90 % interval"] = (
            f"[{interval[0]:.6g}, {interval[1]:.6g}] under the configured random faults "
            f"({dist.get('policy')}, mean {float(dist['mean']):.6g}, "
            f"{dist.get('samples')} lockstep runs)"
        )
    return {
        "edges": [(i + 1, j + 1, float(w)) for i, j, w in topo.edges],
        "absolute": [i + 1 for i, b in enumerate(topo.b) if b > 0],
        "controller": res.law_name if user else des.controller.value,
        "C_d": [float(a) for a in des.shape.C_d],
        "predicted_stop": predicted,
        "x_range": [lo, hi],
        "design": design,
        "stop_interval": interval,
    }


def _shown(value: Any) -> Any:
    """A parameter as the design table shows it: a number or a text (JSON-able)."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, int | float | str):
        return value
    if isinstance(value, list | tuple):
        return "[" + ", ".join(str(_shown(v)) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_shown(v)}" for k, v in value.items()) + "}"
    return str(value)


def _user_law_design(res: Resolved, report: dict[str, Any] | None) -> dict[str, Any]:
    """The design facts of a user law: what it is and what it was built with, the graph's
    spectra, the disturbance model; no gains, nothing certified."""
    law, scn, des = res.user_law, res.scenario, res.design
    assert law is not None
    params = dict(getattr(scn, "law_params", {}) or {})
    design: dict[str, Any] = {
        "law": res.law_name,
        "law reference": str(getattr(scn, "law_ref", None) or scn.controller),
        "shares": ", ".join(str(s) for s in law.shares),
    }
    for key, value in params.items():
        design[f"[law] {key}"] = _shown(value)
    if not params:
        design["[law]"] = "empty (no parameters)"
    hook = ((report or {}).get("law") or {}).get("design")
    if isinstance(hook, dict):
        for key, value in hook.items():
            design[f"design: {key}"] = _shown(value)
    design["gains, certification"] = "none (a user law: the paper's design does not apply)"
    design["lambda2"] = float(des.spectra.lambda2)
    design["mu1"] = float(des.spectra.mu1)
    design["disturbance shape"] = des.shape.name
    return design


ENVELOPE_HORIZON_S = 20.0
"""Simulated seconds of the reference run whose positions frame the road view."""


def _envelope(res: Resolved) -> list[float]:
    """The lowest and highest position of the noise-free reference run's first seconds.

    Vehicles overshoot their start and the stop point on the way (paper-leaderless: to
    58 for a frame of −30..40), and a fixed road frame must hold them. The overshoot comes
    early, so a short horizon bounds the cost (~0.3 s for the shipped scenarios).
    """
    horizon = min(res.scenario.timing.duration, ENVELOPE_HORIZON_S)
    steps = max(1, round(horizon / res.law.sample_period))
    try:
        sim = _reference(res, horizon, max(1, steps // 400))
    except (ValueError, FloatingPointError):  # an unstable design: frame the start only
        return []  # (a user law that breaks its contract: a LawError, a ValueError)
    x = sim.trajectory.x
    x = x[np.isfinite(x)]
    if not x.size:
        return []
    lo, hi = float(x.min()), float(x.max())
    start = np.asarray(res.initial.x, dtype=np.float64)
    span = max(float(start.max() - start.min()), 1.0)
    # A design that diverges would shrink the fleet to a dot in an enormous frame.
    return [lo, hi] if hi - lo <= 10.0 * span else []


def _reference(res: Resolved, horizon: float, record_every: int) -> SimResult:
    """The reference run that frames the road, whichever law the fleet runs."""
    return reference_run(res, horizon, record_every=record_every)
