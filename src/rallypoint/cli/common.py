"""Argument helpers shared by the sub-commands."""

from __future__ import annotations

import argparse
from typing import Any

from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (val > 0 and val != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return val


def load_resolved(config: str, overrides: dict[str, Any]) -> Resolved:
    """Load, validate and resolve a scenario with CLI overrides (dotted keys)."""
    scn = load_scenario(config, {k: v for k, v in overrides.items() if v is not None})
    return resolve(scn)
