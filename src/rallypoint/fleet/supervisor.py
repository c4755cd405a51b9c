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
  launcher hands the respawned process the run's start so it rejoins with a fresh observer;
  ``continue`` goes on without it where the design's N−1 table says the survivors still
  converge (``survivable``), and stops the run, saying why, where it does not.

Every event is a :class:`FaultEvent` in summary.json's ``faults`` timeline and a line on the
console as it happens (``vehicle-3 killed by SIGKILL at t=10.02 s: restarting in 0.5 s``).

A member is a *process*: with ``--pack K`` one member holds K vehicles (``vehicles-1-4``,
:mod:`rallypoint.fleet.packing`). Each of its vehicles still holds its own tokens; the
member is alive and ready when all of them are, lost (and, still running after the grace,
hung) when any of them goes, and every decision — fail, go on without, respawn — is about
all of its vehicles at once. A ``[[faults]]`` entry aimed at one of them acts on the process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rallypoint.fleet.packing import process_label
from rallypoint.runtime.participant import EXIT_LAUNCHER_LOST
from rallypoint.scenario.schema import ProcessFault, SupervisionSpec

__all__ = ["CONTINUE_WITHOUT", "FaultEvent", "Member", "Supervisor", "describe_exit"]

#: a spawned process whose token went is hung (not dead) if still running after this (a
#: process exiting after an error closes its session first and may take this long to go);
#: one found stopped (SIGSTOP) when its token goes is hung at once
HUNG_GRACE_S = 0.3
#: the action of the ``continue`` policy
CONTINUE_WITHOUT = "go on without it (continue)"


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
    action: str  # "stop the run" | "restart in 0.5 s" | "continue" | …
    #: CLOCK_MONOTONIC seconds at detection: comparable with other processes on this host
    detected_monotonic: float = 0.0
    rejoined_at_s: float | None = None
    #: a pack's vehicles, all lost with it (summary.json has the key only for a pack)
    vehicles: list[int] = field(default_factory=list)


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
    #: a pack's vehicles (``vehicles-1-4``: 1..4); () for every other process
    vehicles: tuple[int, ...] = ()
    #: a pack: its vehicles whose alive / ready tokens are there now (``vehicle-3``)
    tokens: set[str] = field(default_factory=set)
    readies: set[str] = field(default_factory=set)

    @property
    def label(self) -> str:
        """``vehicles-3-4 (vehicle-3, vehicle-4)`` for a pack, the name otherwise."""
        return process_label(self.name, self.vehicles)

    @property
    def names(self) -> set[str]:
        """The process's name and, for a pack, each of its vehicles' (``vehicle-3``)."""
        return {self.name, *(f"vehicle-{i}" for i in self.vehicles)}


class Supervisor:
    """Decides about failures; the launcher feeds it and carries out what it asks."""

    def __init__(
        self,
        policy: SupervisionSpec,
        *,
        out: TextIO | None,
        sim_time: Callable[[], float | None],
        faults: Sequence[ProcessFault] = (),
        hang_scale: float = 1.0,
        lease_s: float = 1.0,
        lockstep: bool = False,
        survivable: Callable[[str], str | None] | None = None,
        on_continue: Callable[[Member], None] | None = None,
    ) -> None:
        self.policy = policy
        #: ``continue``: why the fleet cannot go on without a vehicle (None: it can)
        self.survivable = survivable or (lambda _name: None)
        #: ``continue``: the launcher's part (tell the physics, kill a hung process)
        self.on_continue = on_continue
        self.out = out
        self.sim_time = sim_time
        #: ``[[faults]]``: the launcher resumes scripted hangs and respawns scripted restarts
        self.script = [ScriptedFault(f) for f in faults]
        self.hang_scale = hang_scale
        self.members: dict[str, Member] = {}
        #: a packed vehicle (``vehicle-3``) -> the name of the process holding it
        self.owner: dict[str, str] = {}
        self.events: list[FaultEvent] = []
        #: set when a failure ends the run: the cause, for summary.json's ``died``
        self.failure: str | None = None
        self.epoch_mono: float | None = None  # when the run started (monotonic)
        self.closing = False  # the run is over: exits are expected now
        #: the Zenoh lease: a launcher that did not run for that long cannot judge liveliness
        self.lease_s = lease_s
        #: lockstep has no deadline to miss: a process that stopped answering but still runs
        #: (starved by a loaded host) is waited for; the fleet's no-progress watchdog, or its
        #: exit, decides
        self.lockstep = lockstep
        self._last_tick: float | None = None
        self._starved_at: float | None = None
        self.worst_gap_s = 0.0
        #: the failure that ended the run was the host's (a starved launcher), not a process's
        self.failure_is_host = False

    # --- members -------------------------------------------------------------------------

    def add(
        self,
        name: str,
        proc: subprocess.Popen[bytes] | None = None,
        vehicles: tuple[int, ...] = (),
    ) -> Member:
        """Expect ``name`` (spawned as ``proc``, or by hand if None); ``vehicles``: the
        vehicles a pack process holds."""
        member = self.members.get(name)
        if member is None:
            role = "vehicle" if vehicles else name.split("-")[0]
            member = self.members[name] = Member(name, role, vehicles=vehicles)
            for i in vehicles:
                self.owner[f"vehicle-{i}"] = name
        member.proc = proc
        # A respawned process starts with a clean slate: should it die before its token
        # ever appears, it must still be noticed (and respawned or failed).
        member.lost_at, member.lost_reported, member.alive = None, False, False
        member.tokens, member.readies = set(), set()
        if proc is not None:
            held = f": {', '.join(f'vehicle-{i}' for i in vehicles)}" if vehicles else ""
            self.say(f"started {name} (pid {proc.pid}){held}")
        return member

    def member_of(self, name: str | None) -> Member | None:
        """The member a process or vehicle name belongs to (a packed vehicle: its pack)."""
        if name is None:
            return None
        return self.members.get(self.owner.get(name, name))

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
        member = self.member_of(name)
        if member is None:
            return
        if member.vehicles:  # a pack is alive when every one of its vehicles is
            member.tokens.add(name or "")
            if len(member.tokens) < len(member.vehicles):
                return
        member.alive, member.lost_at, member.lost_reported = True, None, False

    def on_ready(self, key: str) -> Member | None:
        """A ready token appeared; returns the member if it is a restarted one rejoining."""
        name = self.name_of(key)
        member = self.member_of(name)
        if member is None:
            return None
        if member.vehicles:  # ready when every one of its vehicles is
            member.readies.add(name or "")
            if len(member.readies) < len(member.vehicles):
                return None
        member.ready = True
        self.say(f"{member.label} ready")
        if member.down and member.restarts > 0:
            member.down = False
            if member.events:
                member.events[-1].rejoined_at_s = self._since_start()
            self.say(f"{member.label} rejoined at {self._when()}")
            return member
        return None

    def on_lost(self, key: str) -> None:
        name = self.name_of(key)
        member = self.member_of(name)
        if member is None:
            return
        member.tokens.discard(name or "")
        member.alive = False  # kept true to the tokens even once the run is over
        if self.closing or member.down:
            return
        if member.lost_at is None or not member.vehicles:  # a pack: its first token gone
            member.lost_at = time.monotonic()
        if member.proc is None:  # started by hand: liveliness is all we will ever know
            self._failed(member, "liveliness lost", "liveliness")
        elif member.proc.poll() is None and _stopped(member.proc.pid):
            # Stopped (SIGSTOP, a debugger): hung for sure, and known now — no need to wait
            # out the grace that tells a process still exiting from one that hangs.
            self._hung(member, "hung (stopped, liveliness lost)")

    def _hung(self, member: Member, what: str) -> None:
        if self.lockstep:
            self._starved(member)
        else:
            self._failed(member, what, "liveliness")

    def hand_started_alive(self) -> list[str]:
        """Processes started by hand whose token is still there (the end of a run waits)."""
        return [m.name for m in self.members.values() if m.proc is None and m.alive]

    # --- the poll ------------------------------------------------------------------------

    def poll(self) -> list[Member]:
        """Exit codes and hung processes (every 0.1 s); returns members due for a respawn."""
        now = time.monotonic()
        due: list[Member] = []
        self._note_tick(now)
        self._resume_scripted_hangs(now)
        for member in self.members.values():
            proc = member.proc
            if proc is not None and not member.down and not self.closing:
                code = proc.poll()
                if code is not None:
                    by = "liveliness" if member.lost_at is not None else "exit code"
                    if code == 0 and self.epoch_mono is None:
                        continue  # a clean exit before the run: reported as not ready
                    if code == EXIT_LAUNCHER_LOST:
                        # It lost *us*: our links timed out both ways, so the host starved
                        # one side past the lease. Not this process's failure.
                        self._failed(member, "lost the launcher (links timed out)", "exit code")
                        continue
                    self._failed(member, describe_exit(code), by)
                elif member.lost_at is not None and now - member.lost_at >= HUNG_GRACE_S:
                    self._hung(member, "hung (liveliness lost, still running)")
            if member.restart_due is not None and now >= member.restart_due:
                member.restart_due = None
                due.append(member)
        return due

    def _note_tick(self, now: float) -> None:
        """The poll runs every 0.1 s: a much longer gap means the launcher itself starved."""
        if self._last_tick is not None:
            gap = now - self._last_tick
            self.worst_gap_s = max(self.worst_gap_s, gap)
            if gap > self.lease_s / 2:
                self._starved_at = now
        self._last_tick = now

    def _host_starved(self) -> bool:
        """Whether the launcher went unscheduled for half a lease within the last lease + 1 s:
        then a lost token may be its own starvation (links time out both ways), not a hang."""
        return self._starved_at is not None and time.monotonic() - self._starved_at < (
            self.lease_s + 1.0
        )

    def _starved(self, member: Member) -> None:
        """Lockstep: its token went but it runs — starved, most likely. Say so once, wait."""
        if member.lost_reported:
            return
        member.lost_reported = True
        event = FaultEvent(
            process=member.name,
            what="liveliness lost, still running (starved?)",
            detected_by="liveliness",
            detected_at_s=self._since_start(),
            sim_time_s=self.sim_time(),
            action="wait (lockstep: no deadline to miss)",
            detected_monotonic=time.monotonic(),
            vehicles=list(member.vehicles),
        )
        member.events.append(event)
        self.events.append(event)
        self.say(f"{member.label} {event.what} at {self._when()}: {event.action}")

    def _failed(self, member: Member, what: str, by: str) -> None:
        if member.lost_reported:
            return
        lost_us = what.startswith("lost the launcher")
        host = lost_us or (
            by == "liveliness"
            and what.startswith(("hung", "liveliness"))
            and (self._host_starved())
        )
        if lost_us:
            what += f" — the launcher's worst stall {self.worst_gap_s:.1f} s: host overloaded"
        elif host:
            what += f" — the launcher itself stalled {self.worst_gap_s:.1f} s: host overloaded"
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
            detected_monotonic=time.monotonic(),
            vehicles=list(member.vehicles),
        )
        member.events.append(event)
        self.events.append(event)
        self.say(f"{member.label} {what} at {self._when()}: {action}")
        if action.startswith("restart"):
            member.restarts += 1
            delay = self.policy.backoff * 2 ** (member.restarts - 1)
            member.restart_due = time.monotonic() + delay
        elif action == CONTINUE_WITHOUT:
            if self.on_continue is not None:
                self.on_continue(member)
        elif action != "continue" and self.failure is None:
            self.failure = f"{member.label} {what} (detected by {by})"
            self.failure_is_host = host

    def _decide(self, member: Member) -> str:
        if member.role == "dashboard":
            return "continue"
        if member.proc is not None and member.proc.poll() == EXIT_LAUNCHER_LOST:
            return "stop the run (host overloaded: a respawn would lose us again)"
        scripted = self._take(member.names, "restart")
        if scripted is not None:
            return f"restart in {self.policy.backoff * 2**member.restarts:g} s (scripted)"
        if member.role != "vehicle" or self.epoch_mono is None:
            return "stop the run"
        if self.policy.vehicle == "continue":
            why_not = self.survivable(member.name)
            if why_not is not None:
                return f"stop the run (the fleet cannot go on without it: {why_not})"
            return CONTINUE_WITHOUT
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
        """The fault timeline for summary.json (``vehicles`` only for a pack's events)."""
        out = []
        for e in self.events:
            row = asdict(e)
            if not e.vehicles:
                del row["vehicles"]
            out.append(row)
        return out

    # --- scripted faults ([[faults]]) ----------------------------------------------------

    def _take(self, names: set[str], action: str) -> ScriptedFault | None:
        for s in self.script:
            if s.fault.process in names and s.fault.action == action and not s.seen:
                s.seen = True
                return s
        return None

    def _resume_scripted_hangs(self, now: float) -> None:
        """A process that stopped itself for a scripted hang gets SIGCONT when it is over."""
        for s in self.script:
            if s.fault.action != "hang" or s.resumed:
                continue
            member = self.member_of(s.fault.process)  # a packed vehicle's: its process
            if member is None or member.proc is None or member.proc.poll() is not None:
                continue
            if s.stopped_at is None:
                if _stopped(member.proc.pid):
                    s.seen, s.stopped_at = True, now
                continue
            if now - s.stopped_at >= s.fault.hold * self.hang_scale:
                os.kill(member.proc.pid, signal.SIGCONT)
                s.resumed = True
                self.say(f"{member.label} resumed after its scripted hang of {s.fault.hold:g} s")

    def scripted(self) -> list[dict[str, Any]]:
        """``[[faults]]`` and whether each was seen to happen, for summary.json."""
        return [
            {
                "process": s.fault.process,
                "action": s.fault.action,
                "at": s.fault.at,
                "for": s.fault.hold,
                "happened": s.seen
                or any(
                    e.process == self.owner.get(s.fault.process, s.fault.process)
                    and e.sim_time_s is not None
                    for e in self.events
                ),
            }
            for s in self.script
        ]


@dataclass
class ScriptedFault:
    """One ``[[faults]]`` entry as the launcher follows it."""

    fault: ProcessFault
    seen: bool = False
    stopped_at: float | None = None
    resumed: bool = False


def _stopped(pid: int) -> bool:
    """Whether ``pid`` is stopped (state T in /proc): a scripted hang has begun."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2 :].startswith("T")
