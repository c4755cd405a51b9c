"""Did the fleet reach stationary consensus, where, and when (docs/algorithm.md §3, §4 goals)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.trajectory import Trajectory

__all__ = ["Outcome", "Tolerances", "assess", "settled_mask", "settling_time"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Tolerances:
    """What "at rest at one common point" means at the end of a run."""

    spread: float = 0.05
    speed: float = 1e-3
    stop_error: float = 0.05


@dataclass(frozen=True)
class Outcome:
    """The verdict on one run."""

    final_x: tuple[float, ...]
    final_v: tuple[float, ...]
    reached_agreement: float
    final_spread: float
    final_max_speed: float
    settling_time: float | None
    converged: bool
    stop_error: float | None


def settled_mask(traj: Trajectory, tol: Tolerances) -> NDArray[np.bool_]:
    """Per sample: spread, speed (and, for leader-follower, distance to x_0) within tolerance."""
    ok = (traj.spread <= tol.spread) & (traj.max_speed <= tol.speed)
    if traj.x0 is not None:
        ok &= np.abs(traj.x - traj.x0[:, None]).max(axis=1) <= tol.spread
    return np.asarray(ok)


def settling_time(traj: Trajectory, tol: Tolerances) -> float | None:
    """First time after which every later sample is settled; None if the last one is not."""
    ok = settled_mask(traj, tol)
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(traj.t[0] if bad.size == 0 else traj.t[min(bad[-1] + 1, ok.size - 1)])


def assess(traj: Trajectory, tol: Tolerances, predicted: float | None = None) -> Outcome:
    """Judge the run at its last sample: converged iff the fleet is in stationary consensus
    there (spread and speeds within tolerance; leader-follower: at the rally point).

    Where the fleet stopped relative to a prediction is reported (``stop_error``) but is not
    part of the verdict: delays, for instance, legitimately move the stop point
    (docs/algorithm.md §6), and the fleet is still at rest at one common point.
    """
    x, v = traj.x[-1], traj.v[-1]
    mean = float(x.mean())
    err = None if predicted is None else abs(mean - predicted)
    conv = bool(settled_mask(traj, tol)[-1])
    return Outcome(
        final_x=tuple(float(a) for a in x),
        final_v=tuple(float(a) for a in v),
        reached_agreement=mean,
        final_spread=float(x.max() - x.min()),
        final_max_speed=float(np.abs(v).max()),
        settling_time=settling_time(traj, tol),
        converged=conv,
        stop_error=err,
    )
