"""The verdict on a fleet run: did it reach stationary consensus, and if not, why.

A run that did not converge says which criterion failed by how much (``max|v| 6.5e-03 >
1e-03``). A realtime run on a host that could not keep time says that the result is the
host's, not the algorithm's: the sampled law is designed for a period T_s, and a loop
whose periods stretch past the largest stable one (docs/algorithm.md §6), or that misses
many deadlines, is no longer the system that was designed.

A run in which some key carried two different payloads for one stamp — a second sender,
which an open fleet cannot keep out — fails, naming the key, the count and the remedy, ahead
of every convergence criterion: where such a fleet stopped says nothing about the algorithm.
A lockstep process that gave up waiting (a stall) is reported with the step it stalled at
and the conflicts and rejects that explain it, not only with its exit code.

Statuses and exit codes (``rallypoint up``, docs/runtime.md "Exit codes"):

=================  ====  ==========================================================
status             exit  meaning
=================  ====  ==========================================================
converged          0     at rest at one common point (leader-follower: the rally point)
not converged      1     the fleet kept time and still did not settle
failed             1     a process died or hung (the cause is in ``died``), or a key
                         carried two different payloads for one stamp (``conflicts_by_key``)
interrupted        1     Ctrl-C / SIGTERM
host overloaded    3     realtime, not converged, and the host did not keep time
=================  ====  ==========================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from rallypoint.model.metrics import Tolerances

__all__ = [
    "HOST_MISS_LIMIT",
    "Verdict",
    "cause_of",
    "conflicts_note",
    "judge",
    "rejects_note",
]

#: a realtime run missing more deadlines than this did not run the designed loop
HOST_MISS_LIMIT = 0.05
EXIT_CODES = {
    "converged": 0,
    "not converged": 1,
    "failed": 1,
    "interrupted": 1,
    "host overloaded": 3,
}


@dataclass(frozen=True)
class Verdict:
    """A run's status, the one-line reason, and ``rallypoint up``'s exit code."""

    status: str
    reason: str

    @property
    def exit_code(self) -> int:
        """0 converged, 1 not / failed / interrupted, 3 host overloaded."""
        return EXIT_CODES[self.status]


#: what a key's leaf carries: (one, many), for "37 conflicting controls on vehicle/3/control"
_CARRIES = {
    "control": ("control", "controls"),
    "estimate": ("estimate", "estimates"),
    "sensor": ("sensor reading", "sensor readings"),
    "reference": ("rally point", "rally points"),
    "truth": ("truth", "truths"),
}
#: keys named one by one in a note; the rest are counted
_KEYS_SHOWN = 3


def _counted(n: int, key: str, adjective: str) -> str:
    one, many = _CARRIES.get(key.rsplit("/", 1)[-1], ("message", "messages"))
    return f"{n} {adjective} {one if n == 1 else many} on {key}"


def _by_count(by_key: dict[str, int] | None) -> list[tuple[str, int]]:
    return sorted(((k, int(n)) for k, n in (by_key or {}).items() if n), key=lambda t: -t[1])


def _listed(items: list[tuple[str, int]], adjective: str) -> str:
    text = ", ".join(_counted(n, key, adjective) for key, n in items[:_KEYS_SHOWN])
    rest = len(items) - _KEYS_SHOWN
    return text + (f" and {rest} more key{'s' if rest > 1 else ''}" if rest > 0 else "")


def conflicts_note(summary: dict[str, Any]) -> str | None:
    """``37 conflicting controls on vehicle/3/control (a second sender on an open fleet: run
    with --secure)`` from ``conflicts_by_key``; None without a conflict."""
    items = _by_count(summary.get("conflicts_by_key"))
    if not items:
        return None
    if summary.get("security") == "mtls":
        remedy = "a second sender on a key the fleet's access control gives to one process"
    else:
        remedy = "a second sender on an open fleet: run with --secure"
    return f"{_listed(items, 'conflicting')} ({remedy})"


def rejects_note(summary: dict[str, Any]) -> str | None:
    """``22 rejected sensor readings on vehicle/3/sensor`` from ``rejects_by_key``; None
    without a reject."""
    items = _by_count(summary.get("rejects_by_key"))
    return _listed(items, "rejected") if items else None


def _process_health(summary: dict[str, Any], name: str) -> dict[str, Any] | None:
    procs = summary.get("processes") or {}
    if name == "physics":
        found = procs.get("physics")
    elif name.startswith("vehicle-"):
        found = (procs.get("vehicles") or {}).get(name.removeprefix("vehicle-"))
    else:
        found = None
    return found if isinstance(found, dict) else None


#: how the supervisor names a process that exited with code 1: ``physics exited with code 1
#: (detected by exit code)``, a pack with its vehicles: ``vehicles-3-4 (vehicle-3, vehicle-4)``
_EXITED_1 = re.compile(
    r"(?P<name>[\w-]+)(?: \((?P<members>vehicle-\d+(?:, vehicle-\d+)*)\))?"
    r" exited with code 1(?: \(detected by [^)]*\))?"
)


def _stalled(summary: dict[str, Any], died: str) -> str | None:
    """``physics stalled at step 116 (exited with code 1)`` when ``died`` is a lockstep
    process that gave up waiting for its inputs: its final health says where, and that no
    handler of it raised and no law of it failed (those exit 1 too). None otherwise."""
    m = _EXITED_1.fullmatch(died)
    if summary.get("clock") != "lockstep" or m is None:
        return None
    members = m.group("members")
    names = members.split(", ") if members else [m.group("name")]
    found = [_process_health(summary, name) for name in names]
    healths = [h for h in found if h is not None and h.get("last_step") is not None]
    if len(healths) != len(names) or any(_failed_itself(h) for h in healths):
        return None
    step = min(int(h["last_step"]) for h in healths)
    label = died[: m.start("members") - 2] if members else m.group("name")
    return f"{label} stalled at step {step} (exited with code 1)"


def _failed_itself(health: dict[str, Any]) -> bool:
    """A handler of the process raised, or its law failed: exit 1 for a reason of its own."""
    law_failed = health.get("law_failed_step")
    return (health.get("handler_errors") or 0) > 0 or (law_failed is not None and law_failed >= 0)


def cause_of(summary: dict[str, Any]) -> str | None:
    """What ended or spoilt the run, in one line (summary.json's ``cause``): the first
    process lost (a lockstep stall with its step, and the rejects and conflicts that explain
    it), with the conflicts of the run; the conflicts alone if nothing died; else None."""
    conflicts = conflicts_note(summary)
    died = summary.get("died") or []
    if not died:
        return conflicts
    head = str(died[0])
    stall = _stalled(summary, head)
    if stall is not None:
        notes = [n for n in (conflicts, rejects_note(summary)) if n]
        return stall + (": " + "; ".join(notes) if notes else "")
    return head + (f"; {conflicts}" if conflicts else "")


def _criteria(summary: dict[str, Any], tol: Tolerances) -> list[str]:
    """What failed, by how much (empty: every criterion holds)."""
    out = []
    spread, speed = summary.get("final_spread"), summary.get("final_max_speed")
    if spread is not None and spread > tol.spread:
        out.append(f"spread {spread:.3g} m > {tol.spread:g} m")
    if speed is not None and speed > tol.speed:
        out.append(f"max|v| {speed:.3g} m/s > {tol.speed:g} m/s")
    if spread is None or speed is None:
        out.append("no truth was received")
    return out


def host_trouble(
    summary: dict[str, Any], *, max_stable_period: float | None, time_scale: float
) -> list[str]:
    """Why the host, not the algorithm, decided a realtime run (empty: it kept time)."""
    out = []
    rate = summary.get("deadline_miss_rate")
    if rate is not None and rate > HOST_MISS_LIMIT:
        out.append(f"{rate * 100:.1f} % deadline misses > {HOST_MISS_LIMIT * 100:g} %")
    worst = (summary.get("vehicle_period_p99_ms") or {}).get("max")
    if worst is not None and max_stable_period is not None:
        simulated = worst / 1e3 * time_scale  # a period in the plant's time
        if simulated > max_stable_period:
            out.append(
                f"period p99 {simulated * 1e3:.1f} ms > largest stable "
                f"{max_stable_period * 1e3:.1f} ms"
            )
    return out


def judge(
    summary: dict[str, Any],
    tol: Tolerances,
    *,
    max_stable_period: float | None,
    time_scale: float = 1.0,
) -> Verdict:
    """The verdict on a finished ``up`` run from its summary fields."""
    if summary.get("interrupted"):
        return Verdict("interrupted", "interrupted (Ctrl-C or SIGTERM)")
    conflicts = summary.get("truth_conflicts") or 0
    if conflicts:
        return Verdict(
            "failed",
            f"{conflicts} truth message(s) contradicted earlier ones for the same step: a "
            "second publisher on the truth key, so the record cannot be trusted",
        )
    if summary.get("conflicts_total") or conflicts_note(summary):
        # A second sender: what the fleet did is not the algorithm's, whatever else happened.
        return Verdict("failed", cause_of(summary) or "conflicting messages")
    died = summary.get("died") or []
    if died and summary.get("failure_is_host"):
        return Verdict("host overloaded", f"{died[0]}: the result is the host's, not the fleet's")
    if died:
        return Verdict(
            "failed", "; ".join([cause_of(summary) or str(died[0]), *map(str, died[1:])])
        )
    host = []
    if summary.get("clock") == "realtime":
        host = host_trouble(summary, max_stable_period=max_stable_period, time_scale=time_scale)
    if summary.get("converged"):
        note = f" (although the host struggled: {'; '.join(host)})" if host else ""
        return Verdict(
            "converged",
            f"at rest at one point: spread {summary['final_spread']:.3g} m, "
            f"max|v| {summary['final_max_speed']:.3g} m/s{note}",
        )
    failed = "; ".join(_criteria(summary, tol)) or "not settled"
    if host:
        return Verdict(
            "host overloaded",
            f"{'; '.join(host)}: the result is the host's, not the algorithm's "
            f"(not converged: {failed})",
        )
    return Verdict("not converged", failed)
