"""The virtual clock for in-process node tests (rallypoint.runtime.virtual_clock), with
pytest's monkeypatch for the time patch."""

from __future__ import annotations

from collections.abc import Coroutine
from typing import Any, TypeVar

import pytest

from rallypoint.runtime.virtual_clock import (
    RUNTIME_TIME_MODULES,
    FakeTime,
    VirtualClock,
    VirtualLoop,
    run_on,
)

__all__ = ["FakeTime", "VirtualClock", "VirtualLoop", "patch_runtime_time", "run_virtual"]

T = TypeVar("T")


def patch_runtime_time(monkeypatch: pytest.MonkeyPatch, clock: VirtualClock) -> None:
    """Point every runtime module's ``time`` at ``clock`` (undone with ``monkeypatch``)."""
    fake = FakeTime(clock)
    for name in RUNTIME_TIME_MODULES:
        monkeypatch.setattr(f"{name}.time", fake)


def run_virtual(
    monkeypatch: pytest.MonkeyPatch, main: Coroutine[Any, Any, T], clock: VirtualClock
) -> T:
    """Run ``main`` to completion on a fresh :class:`VirtualLoop`, then close the loop."""
    patch_runtime_time(monkeypatch, clock)
    return run_on(VirtualLoop(clock), main)
