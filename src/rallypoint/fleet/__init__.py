"""rallypoint.fleet: assembling and supervising a fleet of processes.

The launcher behind ``rallypoint up`` (:mod:`~rallypoint.fleet.launcher`), the process
programs it starts (:mod:`~rallypoint.fleet.programs`, ``python -m
rallypoint.fleet.programs ROLE``), the briefs it cuts out of a scenario
(:mod:`~rallypoint.fleet.assemble`, :mod:`~rallypoint.fleet.network_plan`), child
processes stopped by pid (:mod:`~rallypoint.fleet.procs`) and what it makes of a run
(:mod:`~rallypoint.fleet.fleet_report`).

Sits above ``runtime``, ``scenario``, ``report`` and ``dashboard``; only ``sweep`` and
``cli`` import it. Nothing is imported here: a vehicle process started through
``python -m rallypoint.fleet.programs`` must not load the launcher's scipy and matplotlib.
"""

__all__: list[str] = []
