"""Scripted process faults (``[[faults]]``), carried out by the target process itself.

A fault is "process P does A at step k". The process checks its script at the start of
every step and does it to itself, so the fault lands at exactly step k in both clocks —
a lockstep run with a scripted kill is as reproducible as one without:

- ``kill``: SIGKILL to itself (a crash: no clean-up, the token vanishes with the link);
- ``exit``: leaves at once with exit code 1 (a fatal error, without closing anything);
- ``hang``: SIGSTOP to itself; the launcher sends SIGCONT ``for`` seconds later;
- ``restart``: like ``kill``; the launcher respawns it whatever the supervision policy.

What the launcher then notices and does is the supervisor's business
(:mod:`rallypoint.fleet.supervisor`); this module only pulls the trigger.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["ACTIONS", "INCARNATION_ENV", "FaultScript", "is_respawned"]

ACTIONS = ("kill", "exit", "hang", "restart")
#: set by the launcher for a respawned process: how many times it was started before
INCARNATION_ENV = "RALLYPOINT_INCARNATION"


def is_respawned() -> bool:
    """Whether the launcher started this process again after its predecessor was lost."""
    return os.environ.get(INCARNATION_ENV, "0") not in ("", "0")


class FaultScript:
    """The scripted faults of one process, in step order."""

    def __init__(self, faults: Iterable[Mapping[str, Any]], process: str) -> None:
        self.process = process
        self._due = sorted(
            (int(f["at_step"]), str(f["action"])) for f in faults if f["process"] == process
        )
        # A respawned process joins mid-run: the faults before its first step were its
        # predecessor's (one of them is why it exists), not its own.
        self._respawned = is_respawned()
        self._first = True

    def __bool__(self) -> bool:
        return bool(self._due)

    def check(self, k: int) -> None:
        """At the start of step ``k``: carry out every fault due by then."""
        if self._first:
            self._first = False
            if self._respawned:
                self._due = [(s, a) for s, a in self._due if s >= k]
        while self._due and self._due[0][0] <= k:
            _, action = self._due.pop(0)
            print(f"{self.process}: scripted {action} at step {k}", flush=True)
            sys.stderr.flush()
            if action in ("kill", "restart"):
                os.kill(os.getpid(), signal.SIGKILL)
            elif action == "hang":
                os.kill(os.getpid(), signal.SIGSTOP)  # resumed by the launcher's SIGCONT
            elif action == "exit":
                os._exit(1)
