"""The one-process reference of a resolved scenario, whichever law it runs.

The paper's law runs the vectorised kernel (:func:`rallypoint.model.reference.simulate_sampled`,
which also knows vehicle losses and restarts); a user law runs through the per-vehicle
reference (:func:`rallypoint.model.law_reference.simulate_law`: the calls every vehicle
process makes, over the same sampled physics), so a lockstep fleet equals it either way
(docs/algorithm.md §6, docs/laws.md).
"""

from __future__ import annotations

from rallypoint.model.law_reference import simulate_law
from rallypoint.model.reference import SimResult, simulate_sampled
from rallypoint.model.stationary_law import vehicles_of
from rallypoint.scenario.resolve import Resolved

__all__ = ["reference_run"]


def reference_run(
    res: Resolved, duration: float | None = None, *, record_every: int = 1
) -> SimResult:
    """The reference run of ``res`` for ``duration`` (default: the scenario's). A user law
    breaking its contract raises :class:`~rallypoint.model.law.LawError`."""
    horizon = res.scenario.timing.duration if duration is None else duration
    if res.user_law is not None:
        return simulate_law(
            res.user_law,
            vehicles_of(res.topology, res.law, res.initial, leader=res.profile is not None),
            res.law,
            res.topology,
            res.initial,
            horizon,
            profile=res.profile,
            record_every=record_every,
        )
    return simulate_sampled(
        res.law,
        res.topology,
        res.initial,
        horizon,
        profile=res.profile,
        record_every=record_every,
    )
