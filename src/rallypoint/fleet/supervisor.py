"""The launcher as supervisor: notice every process that fails, decide, say so, record it.

In the spirit of an Erlang/OTP supervisor or ROS 2 launch's ``respawn``: each process of a
run is a *member*; the launcher learns of a failure two ways and reacts by one policy.

Detection:
- **exit code** of a process it spawned (polled every 0.1 s): ``exited with code 1``,
  ``killed by SIGKILL``;
- **liveliness**: every process holds an ``alive`` token; a killed process's token goes
  within milliseconds (its link closes), a hung one's after its Zenoh lease. This is the
  only way to notice a process started by hand (``rallypoint vehicle --connect ...``). A
  spawned process whose token went but that is still running after a short grace is *hung*.

Policy (``[supervision]``, docs/runtime.md "Supervision"):
- physics or leader lost: the run ends (exit 1, the cause in summary.json);
- dashboard lost: reported, the fleet goes on;
- vehicle lost: ``fail`` (default) ends the run; ``restart`` respawns a vehicle the launcher
  spawned, after ``backoff`` seconds (doubled per restart, at most ``max_restarts``), and the
  launcher hands the respawned process the run's start so it rejoins with a fresh observer.

Every event is a :class:`FaultEvent` in summary.json's ``faults`` timeline and a line on the
console as it happens (``vehicle-3 killed by SIGKILL at t=10.02 s: restarting in 0.5 s``).
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, TextIO

from rallypoint.scenario.schema import SupervisionSpec

__all__ = ["FaultEvent", "Member", "Supervisor", "describe_exit"]

#: a spawned process whose token went is hung (not dead) if still running after this
HUNG_GRACE_S = 0.3


def describe_exit(code: int) -> str:
    """``exited with code 1`` or ``killed by SIGKILL`` (Popen's negative code)."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


@dataclass
class FaultEvent:
    """One failure of one process, and what the launcher did about it."""

    process: str
    what: str  # "killed by SIGKILL", "exited with code 1", "hung (liveliness lost)", …
    detected_by: str  # "exit code" | "liveliness"
    detected_at_s: float  # wall seconds since the run's start (the epoch)
    sim_time_s: float | None  # simulated time of the newest truth then
    action: str  # "stop the run" | "restart" | "continue" | "give up: …"
    rejoined_at_s: float | None = None


@dataclass
class Member:
    """One process of the run, as the supervisor sees it."""

    name: str  # "physics", "leader", "dashboard", "vehicle-3"
    role: str
    proc: subprocess.Popen[bytes] | None = None  # None: started by hand
    alive: bool = False
    ready: bool = False
    restarts: int = 0
    down: bool = False  # failed and not back (yet)
    lost_at: float | None = None  # monotonic time its token went, if it did
    lost_reported: bool = False
    restart_due: float | None = None  # monotonic time of a scheduled respawn
    events: list[FaultEvent] = field(default_factory=list)


class Supervisor:
    """Decides about failures; the launcher feeds it and carries out what it asks."""

    def __init__(
        self,
        policy: SupervisionSpec,
        *,
        out: TextIO | None,
        sim_time: Callable[[], float | None],
    ) -> None:
        self.policy = policy
        self.out = out
        self.sim_time = sim_time
        self.members: dict[str, Member] = {}
        self.events: list[FaultEvent] = []
        #: set when a failure ends the run: the cause, for summary.json's ``died``
        self.failure: str | None = None
        self.epoch_mono: float | None = None  # when the run started (monotonic)
        self.closing = False  # the run is over: exits are expected now

    # --- members -------------------------------------------------------------------------

    def add(self, name: str, proc: subprocess.Popen[bytes] | None = None) -> Member:
        """Expect ``name`` (spawned as ``proc``, or by hand if None)."""
        member = self.members.get(name)
        if member is None:
            member = self.members[name] = Member(name, name.split("-")[0])
        member.proc = proc
        if proc is not None:
            self.say(f"started {name} (pid {proc.pid})")
        return member

    @staticmethod
    def name_of(key: str) -> str | None:
        """``.../alive/vehicle/3`` or ``.../ready/vehicle/3`` -> ``vehicle-3``."""
        parts = key.rsplit("/", 3)
        if len(parts) < 3:
            return None
        role, index = parts[-2], parts[-1]
        if role == "vehicle":
            return f"vehicle-{index}"
        return role if role in ("physics", "leader", "dashboard", "launcher") else None

    def on_alive(self, key: str) -> None:
        name = self.name_of(key)
        member = self.members.get(name or "")
        if member is not None:
            member.alive, member.lost_at, member.lost_reported = True, None, False

    def on_ready(self, key: str) -> Member | None:
        """A ready token appeared; returns the member if it is a restarted one rejoining."""
        name = self.name_of(key)
        member = self.members.get(name or "")
        if member is None:
            return None
        member.ready = True
        self.say(f"{member.name} ready")
        if member.down and member.restarts > 0:
            member.down = False
            if member.events:
                member.events[-1].rejoined_at_s = self._since_start()
            self.say(f"{member.name} rejoined at {self._when()}")
            return member
        return None

    def on_lost(self, key: str) -> None:
        name = self.name_of(key)
        member = self.members.get(name or "")
        if member is None or self.closing or member.down:
            return
        member.alive = False
        member.lost_at = time.monotonic()
        if member.proc is None:  # started by hand: liveliness is all we will ever know
            self._failed(member, "liveliness lost", "liveliness")

    # --- the poll ------------------------------------------------------------------------

    def poll(self) -> list[Member]:
        """Exit codes and hung processes (every 0.1 s); returns members due for a respawn."""
        now = time.monotonic()
        due: list[Member] = []
        for member in self.members.values():
            proc = member.proc
            if proc is not None and not member.down and not self.closing:
                code = proc.poll()
                if code is not None:
                    by = "liveliness" if member.lost_at is not None else "exit code"
                    if code == 0 and self.epoch_mono is None:
                        continue  # a clean exit before the run: reported as not ready
                    self._failed(member, describe_exit(code), by)
                elif member.lost_at is not None and now - member.lost_at >= HUNG_GRACE_S:
                    self._failed(member, "hung (liveliness lost, still running)", "liveliness")
            if member.restart_due is not None and now >= member.restart_due:
                member.restart_due = None
                due.append(member)
        return due

    def _failed(self, member: Member, what: str, by: str) -> None:
        if member.lost_reported:
            return
        member.lost_reported = True
        member.down = True
        action = self._decide(member)
        event = FaultEvent(
            process=member.name,
            what=what,
            detected_by=by,
            detected_at_s=self._since_start(),
            sim_time_s=self.sim_time(),
            action=action,
        )
        member.events.append(event)
        self.events.append(event)
        self.say(f"{member.name} {what} at {self._when()}: {action}")
        if action.startswith("restart"):
            member.restarts += 1
            delay = self.policy.backoff * 2 ** (member.restarts - 1)
            member.restart_due = time.monotonic() + delay
        elif action != "continue" and self.failure is None:
            self.failure = f"{member.name} {what} (detected by {by})"

    def _decide(self, member: Member) -> str:
        if member.role == "dashboard":
            return "continue"
        if member.role != "vehicle" or self.epoch_mono is None:
            return "stop the run"
        if self.policy.vehicle != "restart":
            return "stop the run"
        if member.proc is None:
            return "stop the run (started by hand: cannot respawn it)"
        if member.restarts >= self.policy.max_restarts:
            return f"stop the run (gave up after {member.restarts} restarts)"
        delay = self.policy.backoff * 2**member.restarts
        return f"restart in {delay:g} s"

    # --- reporting -----------------------------------------------------------------------

    def _since_start(self) -> float:
        if self.epoch_mono is None:
            return 0.0
        return time.monotonic() - self.epoch_mono

    def _when(self) -> str:
        sim = self.sim_time()
        if self.epoch_mono is None:
            return "start-up"
        return f"t={sim:.2f} s" if sim is not None else f"{self._since_start():.2f} s in"

    def say(self, line: str) -> None:
        """One status line on the console (not with ``--quiet``)."""
        if self.out is not None:
            self.out.write(f"rallypoint up: {line}\n")
            self.out.flush()

    def timeline(self) -> list[dict[str, Any]]:
        """The fault timeline for summary.json."""
        return [asdict(e) for e in self.events]
