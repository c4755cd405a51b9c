"""What the dashboard shows about a scenario besides the live data: graph, frame, design."""

from __future__ import annotations

from typing import Any

import numpy as np

from rallypoint.model.design import Controller
from rallypoint.model.reference import simulate_sampled
from rallypoint.scenario.resolve import Resolved

__all__ = ["dashboard_facts"]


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
    xs += _envelope(res)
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
        sim = simulate_sampled(
            res.law,
            res.topology,
            res.initial,
            horizon,
            profile=res.profile,
            record_every=max(1, steps // 400),
        )
    except (ValueError, FloatingPointError):  # an unstable design: frame the start only
        return []
    x = sim.trajectory.x
    x = x[np.isfinite(x)]
    if not x.size:
        return []
    lo, hi = float(x.min()), float(x.max())
    start = np.asarray(res.initial.x, dtype=np.float64)
    span = max(float(start.max() - start.min()), 1.0)
    # A design that diverges would shrink the fleet to a dot in an enormous frame.
    return [lo, hi] if hi - lo <= 10.0 * span else []
