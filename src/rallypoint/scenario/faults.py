"""``[[faults]]``: process faults scripted at simulated times.

Each entry::

    [[faults]]
    process = "vehicle-3"   # vehicle-<i>, physics or leader
    action = "kill"         # kill | exit | hang | restart (runtime/fault_script.py)
    at = 10.0               # simulated seconds into the run (0 <= at < timing.duration)
    for = 3.0               # hang only: seconds stopped (simulated, realtime; wall, lockstep)

The target process carries the fault out itself at the step ``round(at / T_s)``, so a
scripted fault lands at the same step in every run and in both clocks. ``restart`` needs
the realtime clock (docs/runtime.md "Supervision").
"""

from __future__ import annotations

from typing import Any

from rallypoint.scenario.schema import ProcessFault
from rallypoint.scenario.validate import Table, describe

__all__ = ["parse_faults"]

FAULT_ACTIONS = ("kill", "exit", "hang", "restart")


def _process(t: Table, n: int, has_leader: bool) -> str:
    name = t.string("process")
    if name == "physics" or (name == "leader" and has_leader):
        return name
    role, _, index = name.partition("-")
    if role == "vehicle" and index.isdigit() and 1 <= int(index) <= n:
        return name
    leader = ", leader" if has_leader else ""
    raise t.fail("process", f"vehicle-1 .. vehicle-{n}, physics{leader}", repr(name))


def parse_faults(
    top: Table, *, n: int, has_leader: bool, duration: float, clock: str
) -> tuple[ProcessFault, ...]:
    """Read the ``[[faults]]`` array of tables (absent: none)."""
    data: Any = top.raw("faults", [])
    if not isinstance(data, list):
        raise top.fail("faults", "an array of tables ([[faults]])", describe(data))
    out = []
    for i, raw in enumerate(data):
        t = Table(raw, top.source, f"faults[{i}]", ("process", "action", "at", "for"))
        process = _process(t, n, has_leader)
        action = t.choice("action", FAULT_ACTIONS)
        at = t.number("at", ge=0.0)
        if at >= duration:
            raise t.fail("at", f"a time before the end of the run (< {duration:g} s)", f"{at:g}")
        hold = t.number("for", 0.0, ge=0.0)
        if action == "hang" and hold <= 0.0:
            raise t.fail("for", "the seconds the process stays stopped (> 0) for a hang", "0")
        if action == "restart" and clock != "realtime":
            raise t.fail("action", "kill, exit or hang with the lockstep clock", "'restart'")
        if action == "restart" and not process.startswith("vehicle-"):
            raise t.fail("action", f"kill, exit or hang for {process} (only vehicles restart)")
        t.done()
        out.append(ProcessFault(process=process, action=action, at=at, hold=hold))
    return tuple(out)
