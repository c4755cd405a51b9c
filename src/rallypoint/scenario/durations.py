"""The one duration parser: scenario keys, command-line flags and the sweep grid.

A duration is text with a unit, ``"30ms"``, ``"0.5s"``, ``"250us"`` (``µs`` too), read
as seconds ≥ 0. The unit is required: ``--jitter 10`` could mean 10 s or 10 ms, and
silently taking seconds is a thousandfold mistake. ``0`` is the one exception, the same
in every unit (and what ``rallypoint sweep`` writes for "no delay").

Command-line flags use :func:`duration_arg`; scenario keys
(``rallypoint.scenario.validate.to_duration``) use :func:`parse_duration` for strings and
keep TOML *numbers* as seconds, the documented form of the shipped files.
"""

from __future__ import annotations

import argparse
import math
import re

from rallypoint.model.errors import RallypointError

__all__ = ["UNITS", "DurationError", "duration_arg", "parse_duration"]

#: Seconds per unit.
UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}

_DURATION = re.compile(
    r"^\s*([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us|µs)?\s*$"
)
_EXAMPLE = "e.g. 10ms or 0.01s"


class DurationError(ValueError, RallypointError):
    """A duration that cannot be read; ``expected`` says what would have been accepted.

    ``str(err)`` is one line: ``expected <expected>, got '<text>'``. ``unit`` tells a
    missing or unknown unit from a number out of range.
    """

    def __init__(self, expected: str, text: str, *, unit: bool = False) -> None:
        self.expected = expected
        self.text = text
        self.unit = unit
        super().__init__(f"expected {expected}, got {text!r}")


def parse_duration(text: str) -> float:
    """Seconds ≥ 0 from ``"30ms"``, ``"0.5s"``, ``"250us"`` or ``"0"``; a bare number other
    than zero, a negative or a non-finite value raise :class:`DurationError`."""
    match = _DURATION.match(text)
    if match is None:
        raise DurationError(f"a duration with a unit (s, ms, us), {_EXAMPLE}", text, unit=True)
    number, unit = match.group(1), match.group(2)
    value = float(number)
    if unit is None and value != 0:
        raise DurationError(f"a duration with a unit, {_EXAMPLE}", text, unit=True)
    seconds = value * UNITS[unit or "s"]
    if not math.isfinite(seconds):
        raise DurationError("a finite duration", text)
    if seconds < 0:
        raise DurationError("a duration >= 0 (it cannot be negative)", text)
    return seconds + 0.0  # -0ms is 0.0, not -0.0


def duration_arg(text: str) -> float:
    """argparse ``type=`` for a duration flag: :func:`parse_duration` with the unit required.

    argparse prefixes the message with the flag: ``argument --jitter: expected a duration
    with a unit, e.g. 10ms or 0.01s, got '10'``.
    """
    try:
        return parse_duration(text)
    except DurationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
