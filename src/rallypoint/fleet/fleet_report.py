"""What the launcher hears during a run (truth, references, health) and what it reports."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np

from rallypoint.model.trajectory import Trajectory
from rallypoint.runtime.clock import percentile
from rallypoint.runtime.mailbox import link_loss
from rallypoint.wire.messages import HealthMsg, ReferenceMsg, TruthMsg

__all__ = ["FleetReport"]


def _pcts(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    ordered = sorted(values)
    return {"p50": percentile(ordered, 0.50), "p99": percentile(ordered, 0.99), "max": ordered[-1]}


def _per_key(extra: dict[str, float | int], prefix: str) -> dict[str, int]:
    """A health extra's ``<prefix><key>`` counters as ``{key: count}`` (``rejected:``,
    ``conflicts:``)."""
    return {key.removeprefix(prefix): int(n) for key, n in extra.items() if key.startswith(prefix)}


def _physics(h: HealthMsg) -> dict[str, Any]:
    """The physics' fields of summary.json: its health extra, loop timing and misses, and
    its rejects and conflicts per key."""
    flat = {k: v for k, v in h.extra.items() if not k.startswith(("rejected:", "conflicts:"))}
    return flat | {
        "deadline_misses": h.late_steps,
        "period_p50_ms": h.period_p50 * 1e3,
        "period_p99_ms": h.period_p99 * 1e3,
        "period_max_ms": h.period_max * 1e3,
        "steps_with_missing_inputs": h.missed_inputs,
        "rejects": h.rejects,
        "rejected_by_key": _per_key(h.extra, "rejected:"),
        "conflicts_by_key": _per_key(h.extra, "conflicts:"),
    }


def _add(into: dict[str, int], counts: dict[str, int]) -> None:
    for key, n in counts.items():
        if n:
            into[key] = into.get(key, 0) + n


class FleetReport:
    """Collects the run as the launcher sees it, over Zenoh (so it works across hosts)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.truth: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.references: dict[int, float] = {}
        self.health: dict[int, HealthMsg] = {}
        self.physics_health: HealthMsg | None = None
        self.rejects = 0
        #: the launcher's rejects per key (relative to the fleet: ``physics/truth``)
        self.rejects_by_key: dict[str, int] = {}
        #: second copies of truth[k] that differ from the first: a forger on the truth key
        self.truth_conflicts = 0
        #: vehicles dropped from the fleet (``continue``): no final health is waited for
        self.lost: set[int] = set()
        self._final = asyncio.Event()

    def add_truth(self, msg: TruthMsg) -> None:
        """Record truth[k] (first copy wins; a different second copy is a conflict)."""
        if len(msg.x) != self.n:
            return
        x, v, d = msg.as_arrays()
        held = self.truth.get(msg.k)
        if held is None:
            self.truth[msg.k] = (x, v, d)
        elif not (np.array_equal(held[0], x) and np.array_equal(held[1], v)):
            # Two publishers on the truth key: the record cannot say which one is the physics.
            self.truth_conflicts += 1

    def add_reference(self, msg: ReferenceMsg) -> None:
        """Record the rally point of step k."""
        self.references[msg.k] = msg.x0

    def add_health(self, msg: HealthMsg, *, physics: bool) -> None:
        """Keep each process's newest health; note when every vehicle sent its final one."""
        if physics:
            self.physics_health = msg
        elif 1 <= msg.vehicle <= self.n:
            self.health[msg.vehicle] = msg
        vehicles_done = all(
            i in self.health and self.health[i].extra.get("final")
            for i in range(1, self.n + 1)
            if i not in self.lost
        )
        physics_done = self.physics_health is not None and self.physics_health.extra.get("final")
        if vehicles_done and physics_done:
            self._final.set()

    def expect_without(self, vehicle: int) -> None:
        """``continue``: a vehicle dropped from the fleet sends no final health."""
        self.lost.add(vehicle)

    async def wait_final(self, n: int, timeout: float) -> bool:
        """Wait (up to ``timeout``) until every vehicle's final health arrived."""
        del n
        try:
            await asyncio.wait_for(self._final.wait(), timeout)
        except TimeoutError:
            return False
        return True

    def trajectory(self, sample_period: float) -> Trajectory | None:
        """The true motion at every step seen, as a Trajectory (estimates unknown: NaN)."""
        if not self.truth:
            return None
        ks = sorted(self.truth)
        x = np.stack([self.truth[k][0] for k in ks])
        v = np.stack([self.truth[k][1] for k in ks])
        d = np.stack([self.truth[k][2] for k in ks])
        nan = np.full_like(x, np.nan)
        x0 = None
        if self.references:
            rk = sorted(self.references)
            idx = np.searchsorted(rk, ks, side="right") - 1
            vals = np.array([self.references[r] for r in rk])
            x0 = vals[np.clip(idx, 0, len(rk) - 1)]
        return Trajectory(
            t=np.asarray(ks, dtype=np.float64) * sample_period,
            x=x,
            v=v,
            x_hat=nan,
            v_hat=nan,
            d=d,
            d_hat=nan,
            u=nan,
            x0=x0,
        )

    def final_reference(self) -> float | None:
        """The last rally point published, if any."""
        return self.references[max(self.references)] if self.references else None

    def save_truth(self, path: Path) -> None:
        """truth.npz: k, x, v, d (and x0 for leader-follower)."""
        if not self.truth:
            return
        ks = np.array(sorted(self.truth))
        arrays: dict[str, Any] = {
            "k": ks,
            "x": np.stack([self.truth[k][0] for k in ks]),
            "v": np.stack([self.truth[k][1] for k in ks]),
            "d": np.stack([self.truth[k][2] for k in ks]),
        }
        np.savez_compressed(path, **arrays)

    @staticmethod
    def _network(healths: list[HealthMsg], links: dict[str, Any]) -> dict[str, Any]:
        """Injected faults per impaired link (from the receivers' ``imp:<link>:<field>``
        counters) and their totals; age of information at use from the link health."""
        per: dict[str, dict[str, float]] = {}
        for h in healths:
            for key, val in h.extra.items():
                if key.startswith("imp:"):
                    _, name, fld = key.split(":", 2)
                    per.setdefault(name, {})[fld] = val
        for name, row in per.items():
            if name in links:
                row["age_p50_s"] = links[name]["age_p50_ms"] / 1e3
                row["age_p99_s"] = links[name]["age_p99_ms"] / 1e3
        per = dict(sorted(per.items()))  # a stable order: sums are then bit-reproducible
        fields = (
            "sent",
            "delivered",
            "dropped",
            "outage_dropped",
            "delayed",
            "duplicated",
            "reordered",
        )
        totals: dict[str, float] = {f: sum(r.get(f, 0) for r in per.values()) for f in fields}
        delivered = totals["delivered"]
        totals["measured_loss"] = totals["dropped"] / totals["sent"] if totals["sent"] else 0.0
        totals["mean_delay_s"] = (
            sum(r.get("mean_delay_s", 0.0) * r.get("delivered", 0) for r in per.values())
            / delivered
            if delivered
            else 0.0
        )
        return {"links": per, "totals": totals}

    def process_stats(self) -> dict[str, Any]:
        """Per-process loop timing and per-link counts for summary.json."""
        vehicles: dict[str, Any] = {}
        links: dict[str, Any] = {}
        periods: list[float] = []
        misses = steps_total = 0
        for i, h in sorted(self.health.items()):
            e = h.extra
            vehicles[str(i)] = {
                "final": bool(e.get("final")),
                "period_p50_ms": h.period_p50 * 1e3,
                "period_p99_ms": h.period_p99 * 1e3,
                "period_max_ms": h.period_max * 1e3,
                "work_p50_ms": e.get("work_p50_ms"),
                "work_p99_ms": e.get("work_p99_ms"),
                "work_max_ms": e.get("work_max_ms"),
                "lateness_p50_ms": e.get("lateness_p50_ms"),
                "lateness_p99_ms": e.get("lateness_p99_ms"),
                "deadline_misses": h.late_steps,
                "steps_skipped": e.get("skipped_steps"),
                "steps_with_stale_inputs": e.get("stale_steps"),
                "aligned_fallbacks": e.get("aligned_fallbacks"),
                "steps_with_missing_inputs": h.missed_inputs,
                "window_steps": e.get("window_steps"),
                "rejects": h.rejects,
                "sensor_missing": e.get("sensor_missing"),
                "cpu_s": e.get("cpu_s"),
                "maxrss_mb": e.get("maxrss_mb"),
                "rss_mb": e.get("rss_mb"),
                "pss_mb": e.get("pss_mb"),
                "numpy_loaded": e.get("numpy_loaded"),
                "rejected_by_key": _per_key(e, "rejected:"),
                "handler_errors": e.get("handler_errors"),
                "law_failed_step": e.get("law_failed_step"),
                "conflicts": e.get("conflicts"),
                "conflicts_by_key": _per_key(e, "conflicts:"),
                # where it stopped: the next step it would have run
                "last_step": h.k,
            }
            periods.append(h.period_p99 * 1e3)
            # A step skipped because its period was over (an overloaded host) missed its
            # deadline as surely as one that finished late.
            misses += h.late_steps + int(e.get("skipped_steps") or 0)
            # A respawned vehicle's steps before its join are the outage's: in neither count.
            steps_total += h.k - int(e.get("first_step") or 0)
            for link in h.links:
                links[f"{link.peer}->{i}"] = {
                    "received": link.received,
                    "lost": link.lost,
                    "late": link.late,
                    "loss": link_loss(link.received, link.lost),
                    "age_p50_ms": link.age_p50 * 1e3,
                    "age_p99_ms": link.age_p99 * 1e3,
                }
        ph = self.physics_health
        rejects = sum(h.rejects for h in self.health.values()) + (ph.rejects if ph else 0)
        # Every process's rejects and conflicts, summed per key (the launcher's own too).
        rejects_by_key: dict[str, int] = {}
        conflicts_by_key: dict[str, int] = {}
        for h in [*self.health.values(), *([ph] if ph else [])]:
            _add(rejects_by_key, _per_key(h.extra, "rejected:"))
            _add(conflicts_by_key, _per_key(h.extra, "conflicts:"))
        _add(rejects_by_key, self.rejects_by_key)
        _add(conflicts_by_key, {"physics/truth": self.truth_conflicts})
        network = self._network([*self.health.values(), *([ph] if ph else [])], links)
        return {
            "processes": {
                "vehicles": vehicles,
                "physics": _physics(ph) if ph else None,
            },
            "links": links,
            "network": network,
            "deadline_misses": misses,
            "deadline_miss_rate": misses / steps_total if steps_total else None,
            "vehicle_period_p99_ms": _pcts(periods),
            "rejects_total": rejects + self.rejects,
            "rejects_by_key": dict(sorted(rejects_by_key.items())),
            "truth_conflicts": self.truth_conflicts,
            "launcher_rejects": self.rejects,
            # two different payloads for one stamp of one key: a second sender on that key
            "conflicts_by_key": dict(sorted(conflicts_by_key.items())),
            "conflicts_total": sum(conflicts_by_key.values()),
        }
