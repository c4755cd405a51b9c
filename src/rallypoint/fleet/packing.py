"""Which vehicles share an OS process: ``[processes] vehicles_per_process`` / ``up --pack K``.

The vehicles ``up`` spawns are packed in id order, K to a process: vehicles 1..K in the
first (``vehicles-1-4`` for K = 4), the next K in the second, and so on; the last may hold
fewer. A process of one vehicle is the ordinary vehicle process (``vehicle-5``), so K = 1 is
exactly a process per vehicle. A pack runs ``python -m rallypoint.fleet.pack`` with each of
its vehicles' briefs (:mod:`rallypoint.fleet.pack`; docs/runtime.md, "Hosts").

A pack's name lists its first and last vehicle when its ids run without a gap, every id
otherwise (``vehicles-1_2_4``, when ``--spawn`` left vehicle 3 to be started by hand):
the name never claims a vehicle the process does not hold. ``run.json`` and summary.json
(``processes.packs``) carry the map itself.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence

__all__ = [
    "PACK_PREFIX",
    "is_pack",
    "owners",
    "pack_name",
    "pack_vehicles",
    "process_label",
]

#: the name of a process holding several vehicles begins with this
PACK_PREFIX = "vehicles-"
_PACK = re.compile(r"vehicles-[1-9][0-9]*(-[1-9][0-9]*|(_[1-9][0-9]*)+)")


def pack_name(ids: Sequence[int]) -> str:
    """``vehicle-3`` for one vehicle, ``vehicles-1-4`` for 1..4, ``vehicles-1_2_4`` with a gap."""
    if not ids:
        raise ValueError("a pack holds at least one vehicle")
    if len(ids) == 1:
        return f"vehicle-{ids[0]}"
    if list(ids) == list(range(ids[0], ids[0] + len(ids))):
        return f"{PACK_PREFIX}{ids[0]}-{ids[-1]}"
    return PACK_PREFIX + "_".join(str(i) for i in ids)


def pack_vehicles(ids: Iterable[int], k: int) -> dict[str, tuple[int, ...]]:
    """Process name -> its vehicles: ``ids`` sorted, ``k`` to a process, in order."""
    if k < 1:
        raise ValueError(f"vehicles per process: expected an integer >= 1, got {k}")
    order = sorted(set(ids))
    groups = [tuple(order[a : a + k]) for a in range(0, len(order), k)]
    return {pack_name(g): g for g in groups}


def is_pack(name: str) -> bool:
    """Whether process ``name`` holds several vehicles (``vehicles-1-4``)."""
    return _PACK.fullmatch(name) is not None


def owners(packs: Mapping[str, Sequence[int]]) -> dict[int, str]:
    """Vehicle id -> the name of the process that holds it."""
    return {i: name for name, ids in packs.items() for i in ids}


def process_label(name: str, ids: Sequence[int]) -> str:
    """``vehicles-3-4 (vehicle-3, vehicle-4)`` for a pack; the name alone otherwise."""
    if len(ids) < 2:
        return name
    return f"{name} ({', '.join(f'vehicle-{i}' for i in ids)})"
