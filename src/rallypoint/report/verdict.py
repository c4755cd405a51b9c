"""The verdict on a fleet run: did it reach stationary consensus, and if not, why.

A run that did not converge says which criterion failed by how much (``max|v| 6.5e-03 >
1e-03``). A realtime run on a host that could not keep time says that the result is the
host's, not the algorithm's: the sampled law is designed for a period T_s, and a loop
whose periods stretch past the largest stable one (docs/algorithm.md §6), or that misses
many deadlines, is no longer the system that was designed.

Statuses and exit codes (``rallypoint up``, docs/runtime.md "Exit codes"):

=================  ====  ==========================================================
status             exit  meaning
=================  ====  ==========================================================
converged          0     at rest at one common point (leader-follower: the rally point)
not converged      1     the fleet kept time and still did not settle
failed             1     a process died or hung (the cause is in ``died``)
interrupted        1     Ctrl-C / SIGTERM
host overloaded    3     realtime, not converged, and the host did not keep time
=================  ====  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rallypoint.model.metrics import Tolerances

__all__ = ["HOST_MISS_LIMIT", "Verdict", "judge"]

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
    died = summary.get("died") or []
    if died:
        return Verdict("failed", "; ".join(str(d) for d in died))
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
            f"host overloaded: {'; '.join(host)}: the result is the host's, not the "
            f"algorithm's (not converged: {failed})",
        )
    return Verdict("not converged", f"not converged: {failed}")
