"""The predicted delay margin a sweep draws on its heatmaps, and where it comes from.

:class:`Margin` is the hold-last delay margin of ``rallypoint design``; a
:class:`MarginSource` yields it, either :class:`DesignProbe` (``rallypoint design --json``
in a subprocess, running alongside the grid) or :class:`FixedMargin` (known up front).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from rallypoint.fleet.procs import stop_all
from rallypoint.sweep.results import finite_or_none
from rallypoint.sweep.run import last_log_line

__all__ = ["DesignProbe", "FixedMargin", "Margin", "MarginSource"]


@dataclass(frozen=True)
class Margin:
    """The predicted delay margin (hold-last) of ``rallypoint design``."""

    periods: int | None
    sample_period: float | None
    error: str | None = None

    @property
    def seconds(self) -> float | None:
        """periods × T_s, or None if either is unknown."""
        if self.periods is None or self.sample_period is None:
            return None
        return self.periods * self.sample_period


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
        periods = doc.get("delay_margin_periods")
        self._result = Margin(
            periods=periods if isinstance(periods, int) and not isinstance(periods, bool) else None,
            sample_period=finite_or_none(doc.get("sample_period")),
        )
        return self._result

    def stop(self) -> None:
        stop_all([self.proc], grace_s=2.0)
