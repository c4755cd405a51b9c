"""Which faults each receiver injects on which of its input links (from `[network]`)."""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from rallypoint.model.stationary_law import MARGIN_PERIODS, MAX_HISTORY
from rallypoint.runtime.impairment import LinkParams

if TYPE_CHECKING:
    from rallypoint.scenario.schema import LinkImpairment, NetworkSpec, Scenario

__all__ = [
    "JITTER_SPAN",
    "aligned_fields",
    "control_links",
    "history_size",
    "vehicle_links",
    "worst_delay_periods",
]


def _params(scn: Scenario, src: int, dst: int, outages: list[tuple[float, float]]) -> LinkParams:
    return LinkParams(**scn.network.impairment(src, dst).faults(), outages=tuple(outages))


def _outages(scn: Scenario, src: int, dst: int) -> list[tuple[float, float]]:
    """Scripted outages on the estimate link src → dst (a vehicle's outage cuts both ways)."""
    out = []
    for o in scn.network.outages:
        whole_vehicle = o.vehicle is not None and o.vehicle in (src, dst)
        this_link = o.link is not None and tuple(o.link) == (src, dst)
        if whole_vehicle or this_link:
            out.append((o.start, o.end))
    return out


def vehicle_links(scn: Scenario, vid: int, neighbours: list[int]) -> dict[str, dict[str, Any]]:
    """Vehicle ``vid``'s impaired inputs: ``estimate:<j>`` for each neighbour j, and
    ``sensor`` when ``network.impair_sensor``; only links with a fault are listed."""
    links: dict[str, dict[str, Any]] = {}
    for j in neighbours:
        p = _params(scn, j, vid, _outages(scn, j, vid))
        if p.active:
            links[f"estimate:{j}"] = asdict(p)
    if scn.network.impair_sensor:
        p = _params(scn, 0, vid, [])
        if p.active:
            links["sensor"] = asdict(p)
    return links


def control_links(scn: Scenario, n: int) -> dict[str, dict[str, Any]]:
    """The physics' impaired inputs: ``control:<i>`` when ``network.impair_control``."""
    if not scn.network.impair_control:
        return {}
    links = {}
    for i in range(1, n + 1):
        p = _params(scn, i, 0, [])
        if p.active:
            links[f"control:{i}"] = asdict(p)
    return links


#: Jitter as a bound: uniform ±j is bounded; normal σ = j and exponential mean j are not,
#: so cover all but ~1e-4 of their mass.
JITTER_SPAN = {"uniform": 1.0, "normal": 4.0, "exponential": 9.0}


def worst_delay_periods(network: NetworkSpec, sample_period: float) -> int:
    """The configured worst-case estimate delay over every link, in whole periods (as a
    lockstep run rounds a delay: the next step boundary at or after it)."""
    worst = 0.0
    sources: list[NetworkSpec | LinkImpairment] = [network, *network.links]
    for imp in sources:
        span = JITTER_SPAN.get(imp.jitter_distribution, 4.0) * imp.jitter
        worst = max(worst, imp.delay + span + (sample_period if imp.reorder else 0.0))
    return math.ceil(worst / sample_period - 1e-9)


def history_size(network: NetworkSpec, sample_period: float) -> int:
    """Stamps of own history an aligned vehicle keeps for this network configuration."""
    return min(MAX_HISTORY, worst_delay_periods(network, sample_period) + 1 + MARGIN_PERIODS)


def aligned_fields(network: NetworkSpec, sample_period: float, clock: str) -> dict[str, int]:
    """The vehicle brief's ``aligned_history`` and ``aligned_lag`` (zeros unless aligned).

    Realtime adds one period to the lag: a message also spends the real network's latency
    and the sender's step in flight, so stamp k − d is not reliably there at step k.
    """
    if network.staleness != "aligned":
        return {"aligned_history": 0, "aligned_lag": 0}
    lag = worst_delay_periods(network, sample_period)
    if lag and clock == "realtime":
        lag += 1
    return {
        "aligned_history": history_size(network, sample_period),
        "aligned_lag": min(lag, MAX_HISTORY - 1 - MARGIN_PERIODS),
    }
