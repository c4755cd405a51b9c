"""``[processes]``: how many vehicles share one OS process.

Keys (all optional)::

    [processes]
    vehicles_per_process = 1   # K: vehicles 1..K in the first process, K+1..2K in the next, …

K vehicle nodes in one process share one Zenoh session and one event loop; each keeps its
own keys, liveliness token, impairment, health and log lines (docs/runtime.md, "Hosts").
1 (the default) is a process per vehicle. ``rallypoint up --pack K`` overrides it.
"""

from __future__ import annotations

from rallypoint.scenario.schema import ProcessesSpec
from rallypoint.scenario.validate import Table, describe

__all__ = ["parse_processes"]


def parse_processes(top: Table, n: int) -> ProcessesSpec:
    """Read ``[processes]``: ``vehicles_per_process`` an integer from 1 to N."""
    t = top.sub("processes", ("vehicles_per_process",))
    k = t.raw("vehicles_per_process", 1)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= n:
        raise t.fail(
            "vehicles_per_process",
            f"an integer from 1 to {n} (vehicles per process; the fleet has {n})",
            describe(k),
        )
    t.done()
    return ProcessesSpec(vehicles_per_process=k)
