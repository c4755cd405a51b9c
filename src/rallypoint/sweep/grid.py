"""The grid of `rallypoint sweep`: its axes, its runs, and the description of the whole.

A *cell* is one (policy, loss, delay) point of the grid; a *run* is one cell at one seed,
i.e. one real fleet started as ``rallypoint up`` in a subprocess with its own ``--fleet`` name
and its own runs folder. The staleness policy is an axis only when ``--staleness`` is given;
without it every run keeps the scenario's own policy (``RunSpec.policy`` None) and the
sweep is the loss × delay grid it always was. This module parses the axes of the command
line, expands the grid into :class:`RunSpec` runs, and holds :class:`SweepMeta`, what the
sweep was.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rallypoint.model.delayed import POLICIES
from rallypoint.scenario.durations import parse_duration

__all__ = [
    "RunSpec",
    "SweepMeta",
    "expand_grid",
    "format_delay",
    "parse_delay",
    "parse_delays",
    "parse_losses",
    "parse_policies",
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


def parse_policies(text: str) -> list[str]:
    """``"hold,aligned"`` as staleness policies, in the order given; ``ValueError`` if not."""
    out = _items(text, f"staleness policies ({', '.join(POLICIES)})")
    for item in out:
        if item not in POLICIES:
            raise ValueError(f"expected a staleness policy ({', '.join(POLICIES)}), got {item!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"staleness list {text!r} has a repeated value")
    return out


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
    """One run: a grid cell at one seed. The indexes place it on the grid's axes.

    ``policy`` is the ``--staleness`` the run gets, None when the policy is not swept (the
    run keeps the scenario's).
    """

    index: int
    loss: float
    delay_s: float
    seed: int
    loss_index: int
    delay_index: int
    policy: str | None = None
    policy_index: int = 0

    @property
    def cell(self) -> tuple[int, int, int]:
        """(policy, loss, delay) indexes: the cell this run belongs to."""
        return (self.policy_index, self.loss_index, self.delay_index)

    @property
    def tag(self) -> str:
        """A file-name-safe name, unique within the sweep."""
        tag = f"loss{self.loss:g}_delay{format_delay(self.delay_s)}_seed{self.seed}"
        return tag if self.policy is None else f"{self.policy}_{tag}"


def expand_grid(
    losses: Sequence[float],
    delays_s: Sequence[float],
    seeds: Sequence[int],
    policies: Sequence[str] | None = None,
) -> list[RunSpec]:
    """Every (policy, loss, delay, seed), cell by cell (policy outer, then loss, then delay),
    seeds innermost. ``policies`` None: the policy is not an axis."""
    axis: Sequence[str | None] = [None] if policies is None else policies
    specs: list[RunSpec] = []
    for pi, policy in enumerate(axis):
        for li, loss in enumerate(losses):
            for di, delay in enumerate(delays_s):
                for seed in seeds:
                    specs.append(RunSpec(len(specs), loss, delay, seed, li, di, policy, pi))
    return specs


# ---------------------------------------------------------------- what the sweep was


@dataclass
class SweepMeta:
    """What the sweep was: written at the top of sweep.json.

    ``staleness`` is the scenario's own policy; ``policies`` the swept ones (None: not
    swept, every run keeps ``staleness``).
    """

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
    staleness: str = "hold"
    policies: list[str] | None = None

    @property
    def policy_axis(self) -> list[str]:
        """The policies the runs use: the swept ones, else just the scenario's."""
        return list(self.policies) if self.policies is not None else [self.staleness]

    def run_count(self) -> int:
        """How many runs the grid has."""
        return len(self.policy_axis) * len(self.losses) * len(self.delays_s) * len(self.seeds)

    def specs(self) -> list[RunSpec]:
        """The grid's runs (:func:`expand_grid`)."""
        return expand_grid(self.losses, self.delays_s, self.seeds, self.policies)
