"""Each node's step as a function of its inputs: no Participant, no transport.

The vehicle's law seat (runtime/law_seat.py) takes a step's Inputs and returns the records
it publishes; the physics' step takes the state and the controls and returns its sensors and
truth; the leader's reference is its profile's value. Each is checked here against the
maths, with no network at all.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rallypoint.fleet.assemble import build_briefs
from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.law import Heard, Inputs
from rallypoint.runtime.briefs import BriefError, RunInfo
from rallypoint.runtime.law_seat import LawSeat
from rallypoint.runtime.physics_node import PhysicsNode
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from rallypoint.wire.fast import control_fields, sensor_fields, share_fields
from tests.fleet_run import config

RES = resolve(load_scenario(config("paper-leaderless")))
RUN = RunInfo("steps", 5, 0.01, 100, "lockstep", 1.0, {}, has_leader=False)
PHYSICS, VEHICLES, _ = build_briefs(RES, RUN)


def test_the_vehicle_step_is_the_paper_law_on_its_inputs() -> None:
    seat = LawSeat(VEHICLES[0], hears_leader=False)  # vehicle 1: neighbours 2 and 3, b = 1
    est = seat.share
    heard = [Heard(2, 1.0, (1.0, -2.0, 0.5, 3.0), 0), Heard(3, 1.0, (4.0, 1.0, -0.5, 2.0), 0)]
    records = seat.step(Inputs(0, 0.25, 0, heard, None))
    assert records is not None
    vehicle, k, _t, u = control_fields(records[0])
    kern = seat.law.kernel  # type: ignore[attr-defined]
    sx, sv, sy = kern.relative_terms(est[0], est[1], [(1.0, 1.0, -2.0), (1.0, 4.0, 1.0)], 1.0)
    u_ref = kern.control(est[1], (est[3],), sx, sv)
    assert (vehicle, k, u) == (1, 0, u_ref)
    k1, share = share_fields(records[1], 1, 4)
    e1 = kern.observer_step((est[0], est[1], est[3]), u_ref, sy - 0.25)
    assert k1 == 1 and share == (e1[0], e1[1], u_ref, e1[2])


class _Bad:
    shares = ("q",)

    def __init__(self, params: dict[str, object]) -> None:
        self.how = params.get("how", "nan")

    def initial(self, vehicle: object) -> tuple[tuple[float, ...], None]:
        if self.how == "initial":
            raise RuntimeError("no start")
        return (0.0,), None

    def step(self, vehicle: object, state: None, inputs: Inputs) -> tuple[object, object, None]:
        if self.how == "nan":
            return math.nan, (0.0,), state
        if self.how == "wide":
            return 0.0, (0.0, 1.0), state
        raise ZeroDivisionError("inside the law")


@pytest.mark.parametrize(
    ("how", "line"),
    [
        ("nan", "vehicle 1: law _Bad failed at step 7: returned u = nan, expected a finite float"),
        ("wide", "vehicle 1: law _Bad failed at step 7: returned a share of 2, expected a tuple"),
        ("raise", "vehicle 1: law _Bad failed at step 7: step raised ZeroDivisionError: inside"),
    ],
)
def test_a_law_breaking_the_contract_fails_once_in_one_line(
    how: str, line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    brief = replace(VEHICLES[0], law_ref=f"{__file__}:_Bad", law_params={"how": how})
    seat = LawSeat(brief, hears_leader=False)
    assert seat.step(Inputs(7, 0.1, 0, [], None)) is None
    seat.fail(8, "a second failure is not reported")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and line in err and "Traceback" not in err
    assert seat.failed_step == 7 and seat.counters()["law_failed_step"] == 7


def test_a_law_that_cannot_start_is_a_brief_error(tmp_path: Path) -> None:
    with pytest.raises(BriefError, match="initial raised RuntimeError: no start"):
        LawSeat(
            replace(VEHICLES[0], law_ref=f"{__file__}:_Bad", law_params={"how": "initial"}), False
        )
    with pytest.raises(BriefError, match="no file"):
        LawSeat(replace(VEHICLES[0], law_ref=f"{tmp_path}/none.py:X"), False)


def test_the_physics_step_senses_and_integrates_exactly() -> None:
    physics = PhysicsNode(PHYSICS)  # no transport is opened until run_async
    sensors, _truth = physics._messages(0)
    fm = FleetMatrices.build(RES.law.design, RES.topology)
    x, v = RES.initial.x, RES.initial.v
    yr = fm.sensor_readings(x, v, 0.0)
    assert [sensor_fields(p)[2] for p in sensors] == yr.tolist()
    u = np.array([1.0, -2.0, 0.5, 0.0, 3.0])
    physics.u[:] = u
    physics._advance_realtime()  # no switch this period: u held over it
    np.testing.assert_array_equal(physics.state, RES.law.plant_step(RES.initial.plant, u))
