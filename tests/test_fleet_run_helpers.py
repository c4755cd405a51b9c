"""The realtime tests' reading of a fault timeline (tests/fleet_run.py): what passes, what
skips as the host's, what fails."""

from __future__ import annotations

from typing import Any

import pytest

from tests.fleet_run import the_fault


def _fault(process: str, what: str, action: str = "restart in 0.5 s") -> dict[str, Any]:
    return {"process": process, "what": what, "action": action}


def _summary(*faults: dict[str, Any], rate: float = 0.0) -> dict[str, Any]:
    return {"faults": list(faults), "deadline_miss_rate": rate}


def test_the_one_injected_fault_is_returned() -> None:
    kill = _fault("vehicle-3", "killed by SIGKILL")
    assert the_fault(_summary(kill), "vehicle-3") is kill


def test_no_fault_on_the_process_fails() -> None:
    with pytest.raises(AssertionError, match="no fault on vehicle-3"):
        the_fault(_summary(_fault("vehicle-2", "killed by SIGKILL")), "vehicle-3")


def test_another_process_starved_on_a_struggling_host_skips_naming_it() -> None:
    s = _summary(
        _fault("vehicle-3", "killed by SIGKILL"),
        _fault("vehicle-1", "hung (liveliness lost, still running)"),
        rate=0.12,
    )
    with pytest.raises(pytest.skip.Exception, match=r"12\.0 % .*vehicle-1 hung"):
        the_fault(s, "vehicle-3")


def test_a_fault_the_launcher_calls_the_host_s_skips_at_any_miss_rate() -> None:
    lost = _fault("physics", "lost the launcher (links timed out) — host overloaded", "stop")
    with pytest.raises(pytest.skip.Exception):
        the_fault(_summary(_fault("vehicle-3", "killed by SIGKILL"), lost), "vehicle-3")


def test_an_extra_hang_on_a_host_that_kept_time_fails_listing_it() -> None:
    s = _summary(
        _fault("vehicle-3", "killed by SIGKILL"),
        _fault("vehicle-1", "hung (liveliness lost, still running)"),
        rate=0.01,
    )
    with pytest.raises(AssertionError, match="beyond the one on vehicle-3: vehicle-1 hung"):
        the_fault(s, "vehicle-3")


def test_an_extra_death_fails_even_on_a_struggling_host() -> None:
    s = _summary(
        _fault("vehicle-3", "killed by SIGKILL"),
        _fault("vehicle-4", "exited with code 1"),
        rate=0.3,
    )
    with pytest.raises(AssertionError, match="vehicle-4 exited with code 1"):
        the_fault(s, "vehicle-3")
