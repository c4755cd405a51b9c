"""The fault model of one directed link: what a scenario configures, a sweep varies and a
receiver injects — one definition for all three.

A message on link j → i is lost with probability ``loss`` (in bursts of mean length
``burst_length`` when > 1: a two-state Gilbert chain), else delivered after ``delay`` plus
``jitter`` drawn from ``jitter_distribution`` (uniform ±j, normal σ = j, or exponential of
mean j), duplicated with probability ``duplicate``, and held back one period so that the
next overtakes it with probability ``reorder``. Times are simulated seconds.
(``runtime/impairment.py`` draws them; docs/runtime.md, "Network impairment".)
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

__all__ = ["FAULT_FIELDS", "LinkFaults"]


@dataclass(frozen=True)
class LinkFaults:
    """The seven fault parameters of one directed link."""

    loss: float = 0.0
    burst_length: float = 1.0
    delay: float = 0.0
    jitter: float = 0.0
    jitter_distribution: str = "uniform"
    duplicate: float = 0.0
    reorder: float = 0.0

    def faults(self) -> dict[str, Any]:
        """Just the seven fault fields (of a subclass that carries more), by name."""
        return {name: getattr(self, name) for name in FAULT_FIELDS}

    @property
    def faulty(self) -> bool:
        """Whether any of the seven injects anything."""
        return bool(self.loss or self.delay or self.jitter or self.duplicate or self.reorder)


#: the fault fields' names, in order: the scenario's [network] keys, the sweep's axes' source
FAULT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(LinkFaults))
