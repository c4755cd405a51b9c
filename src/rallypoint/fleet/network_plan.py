"""Which faults each receiver injects on which of its input links (from `[network]`)."""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from rallypoint.runtime.impairment import LinkParams

if TYPE_CHECKING:
    from rallypoint.scenario.schema import Scenario


def _params(scn: Scenario, src: int, dst: int, outages: list[tuple[float, float]]) -> LinkParams:
    imp = scn.network.impairment(src, dst)
    return LinkParams(
        loss=imp.loss,
        burst_length=imp.burst_length,
        delay=imp.delay,
        jitter=imp.jitter,
        jitter_distribution=imp.jitter_distribution,
        duplicate=imp.duplicate,
        reorder=imp.reorder,
        outages=tuple(outages),
    )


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
