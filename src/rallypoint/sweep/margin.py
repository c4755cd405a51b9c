"""The predicted delay margin a sweep draws on its heatmaps, and where it comes from.

:class:`Margin` is the delay margin of ``rallypoint design``: hold-last, and every staleness
policy's (``delay_margins``), since a sweep over the policy draws each policy's own margin on
its heatmaps (:meth:`Margin.for_policy`); a :class:`MarginSource` yields it, either
:class:`DesignProbe` (``rallypoint design --json`` in a subprocess, running alongside the
grid) or :class:`FixedMargin` (known up front).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from rallypoint.fleet.procs import stop_all
from rallypoint.sweep.results import finite_or_none
from rallypoint.sweep.run import last_log_line

__all__ = ["DesignProbe", "FixedMargin", "Margin", "MarginSource"]


@dataclass(frozen=True)
class Margin:
    """The predicted delay margin of ``rallypoint design``: ``periods`` hold-last,
    ``by_policy`` per staleness policy (None where design did not compute one)."""

    periods: int | None
    sample_period: float | None
    error: str | None = None
    by_policy: dict[str, int | None] = field(default_factory=dict)

    def for_policy(self, policy: str) -> Margin:
        """The margin of ``policy`` alone (``periods`` is that policy's)."""
        if policy in self.by_policy:
            return Margin(self.by_policy[policy], self.sample_period, self.error)
        if policy == "hold":
            return Margin(self.periods, self.sample_period, self.error)
        return Margin(None, self.sample_period, self.error or f"design gave no {policy} margin")

    @property
    def seconds(self) -> float | None:
        """periods × T_s, or None if either is unknown."""
        if self.periods is None or self.sample_period is None:
            return None
        return self.periods * self.sample_period


def _periods(x: object) -> int | None:
    return x if isinstance(x, int) and not isinstance(x, bool) else None


class MarginSource(Protocol):
    """Where the margin comes from (a `design` subprocess, or a constant in tests)."""

    def poll(self) -> Margin | None:
        """The margin once known, else None."""

    def stop(self) -> None:
        """Give up (Ctrl-C): stop whatever is computing it."""


@dataclass
class FixedMargin:
    """A margin known up front."""

    margin: Margin

    def poll(self) -> Margin | None:
        return self.margin

    def stop(self) -> None:
        pass


class DesignProbe:
    """``rallypoint design CONFIG --json`` in a subprocess, read when it finishes."""

    def __init__(self, config: str, log_dir: Path, env: dict[str, str] | None = None) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self._out_path = log_dir / "design.json"
        self._err_path = log_dir / "design.log"
        with self._out_path.open("wb") as out, self._err_path.open("wb") as err:
            self.proc: subprocess.Popen[bytes] = subprocess.Popen(
                [sys.executable, "-m", "rallypoint.cli.main", "design", config, "--json"],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                env=env,
            )
        self._result: Margin | None = None

    def poll(self) -> Margin | None:
        if self._result is not None:
            return self._result
        code = self.proc.poll()
        if code is None:
            return None
        if code != 0:
            self._result = Margin(None, None, error=last_log_line(self._err_path) or f"exit {code}")
            return self._result
        try:
            doc = json.loads(self._out_path.read_text())
        except (OSError, ValueError) as exc:
            self._result = Margin(None, None, error=f"unreadable design JSON: {exc}")
            return self._result
        margins = doc.get("delay_margins")
        by_policy = (
            {str(k): _periods(v) for k, v in margins.items()} if isinstance(margins, dict) else {}
        )
        self._result = Margin(
            periods=_periods(doc.get("delay_margin_periods")),
            sample_period=finite_or_none(doc.get("sample_period")),
            by_policy=by_policy,
        )
        return self._result

    def stop(self) -> None:
        stop_all([self.proc], grace_s=2.0)
