"""The grid of `rallypoint sweep`: its axes, its runs, and the description of the whole.

A *cell* is one (loss, delay) point of the grid; a *run* is one cell at one seed, i.e. one
real fleet started as ``rallypoint up`` in a subprocess with its own ``--fleet`` name and its
own runs folder. This module parses the loss and delay lists of the command line, expands
the grid into :class:`RunSpec` runs, and holds :class:`SweepMeta`, what the sweep was.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rallypoint.scenario.durations import parse_duration

__all__ = [
    "RunSpec",
    "SweepMeta",
    "expand_grid",
    "format_delay",
    "parse_delay",
    "parse_delays",
    "parse_losses",
]

# ---------------------------------------------------------------- parsing the axes


def parse_delay(text: str) -> float:
    """Seconds >= 0 from ``"20ms"``, ``"0.05s"``, ``"250us"`` or ``"0"`` (the unit is required).

    Raises ``ValueError`` with a one-line message otherwise.
    """
    return parse_duration(text)


def _items(text: str, what: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise ValueError(f"expected a comma-separated list of {what}, got {text!r}")
    return items


def _sorted_unique(values: list[float], what: str, text: str) -> list[float]:
    if len(set(values)) != len(values):
        raise ValueError(f"{what} list {text!r} has a repeated value")
    return sorted(values)


def parse_losses(text: str) -> list[float]:
    """``"0,0.1,0.3"`` as sorted loss probabilities, each in [0, 1); ``ValueError`` if not."""
    out: list[float] = []
    for item in _items(text, "loss probabilities in [0, 1)"):
        try:
            val = float(item)
        except ValueError:
            raise ValueError(f"expected a loss probability in [0, 1), got {item!r}") from None
        if not (0.0 <= val < 1.0):
            raise ValueError(f"expected a loss probability in [0, 1), got {item!r}")
        out.append(val)
    return _sorted_unique(out, "loss", text)


def parse_delays(text: str) -> list[float]:
    """``"0,20ms,0.05s"`` as sorted delays in seconds; ``ValueError`` if not."""
    out = [parse_delay(item) for item in _items(text, "delays like 0, 20ms or 0.05s")]
    return _sorted_unique(out, "delay", text)


def format_delay(seconds: float) -> str:
    """A delay for a command line or a label: ``"0"``, ``"20ms"``, ``"1.5s"``."""
    if seconds == 0:
        return "0"
    if seconds < 1.0:
        return f"{seconds * 1e3:.6g}ms"
    return f"{seconds:.9g}s"


# ---------------------------------------------------------------- the grid


@dataclass(frozen=True)
class RunSpec:
    """One run: a grid cell at one seed. ``cell`` indexes (loss, delay) in the grid."""

    index: int
    loss: float
    delay_s: float
    seed: int
    loss_index: int
    delay_index: int

    @property
    def tag(self) -> str:
        """A file-name-safe name, unique within the sweep."""
        return f"loss{self.loss:g}_delay{format_delay(self.delay_s)}_seed{self.seed}"


def expand_grid(
    losses: Sequence[float], delays_s: Sequence[float], seeds: Sequence[int]
) -> list[RunSpec]:
    """Every (loss, delay, seed), cell by cell (loss outer, delay inner), seeds innermost."""
    specs: list[RunSpec] = []
    for li, loss in enumerate(losses):
        for di, delay in enumerate(delays_s):
            for seed in seeds:
                specs.append(RunSpec(len(specs), loss, delay, seed, li, di))
    return specs


# ---------------------------------------------------------------- what the sweep was


@dataclass
class SweepMeta:
    """What the sweep was: written at the top of sweep.json."""

    scenario: str
    config: str
    clock: str
    duration: float | None
    losses: list[float]
    delays_s: list[float]
    seeds: list[int]
    jitter_s: float
    jobs: int
    sample_period: float | None = None
