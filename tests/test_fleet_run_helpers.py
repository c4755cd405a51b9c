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


HUNG = "hung (liveliness lost, still running)"
HOST = "lost the launcher (links timed out) — host overloaded"


@pytest.mark.parametrize(
    ("extra", "rate", "outcome", "match"),
    [
        # another process starved past its lease on a struggling host: the host's, skipped
        (_fault("vehicle-1", HUNG), 0.12, pytest.skip.Exception, r"12\.0 % .*vehicle-1 hung"),
        # a fault the launcher itself calls the host's: skipped at any miss rate
        (_fault("physics", HOST, "stop"), 0.0, pytest.skip.Exception, "physics lost the launcher"),
        # the same hang on a host that kept time: a real fault, listed
        (_fault("vehicle-1", HUNG), 0.01, AssertionError, "beyond the one on vehicle-3: vehicle-1"),
        # a death is never the host's, however loaded
        (_fault("vehicle-4", "exited with code 1"), 0.3, AssertionError, "vehicle-4 exited"),
        # a second fault of the process under test is the test's business, however loaded
        (_fault("vehicle-3", HUNG), 0.3, AssertionError, "beyond the one on vehicle-3: vehicle-3"),
    ],
    ids=["starved-skips", "host-skips", "hang-fails", "death-fails", "own-hang-fails"],
)
def test_a_fault_beyond_the_injected_one_skips_only_when_it_is_the_host_s(
    extra: dict[str, Any], rate: float, outcome: type[BaseException], match: str
) -> None:
    s = _summary(_fault("vehicle-3", "killed by SIGKILL"), extra, rate=rate)
    with pytest.raises(outcome, match=match):
        the_fault(s, "vehicle-3")
