"""The realtime physics' actuation arithmetic, without processes (docs/algorithm.md §6).

A control that arrives part-way through a period is applied from its arrival instant: the
plant is the old control held for τ, then the new one for T_s − τ, exactly. The vectorised
path (one switch per vehicle per period) must equal the sequential exact propagation, and a
control arriving after its own period must be counted late.
"""

from __future__ import annotations

import time

import numpy as np

from rallypoint.fleet.assemble import build_briefs
from rallypoint.model.sampled import zoh_blocks
from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.clock import RealtimeClock
from rallypoint.runtime.physics_node import QUANTA, PhysicsNode
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import resolve
from tests.fleet_run import config


class _Part:
    """Test double for the participant: only its lock is used here."""

    def __init__(self) -> None:
        import threading

        self.lock = threading.Lock()


def _physics() -> PhysicsNode:
    res = resolve(load_scenario(config("paper-leaderless")))
    t = res.scenario.timing
    run = RunInfo(
        fleet="unit",
        n=res.topology.n,
        sample_period=t.sample_period,
        steps=t.steps,
        clock="realtime",
        time_scale=1.0,
        zenoh={},
        has_leader=False,
        dashboard=False,
    )
    physics, _, _ = build_briefs(res, run)
    node = PhysicsNode(physics)
    node._part = _Part()  # type: ignore[assignment]
    return node


def _exact(
    node: PhysicsNode, s: np.ndarray, u_old: float, switches: list[tuple[int, float]]
) -> np.ndarray:
    a, b = node.law.design.A_o, node.law.design.B_u
    ts = node.run.sample_period
    pos, u = 0, u_old
    for q, u_new in [*switches, (QUANTA, u_old)]:
        if q > pos:
            phi, integ = zoh_blocks(a, ts * (q - pos) / QUANTA)
            s = phi @ s + (integ @ b) * u
            pos = q
        u = u_new
    return s


def test_one_switch_per_period_equals_the_exact_piecewise_propagation() -> None:
    node = _physics()
    rng = np.random.default_rng(7)
    node.state = rng.normal(size=node.state.shape)
    node.u = rng.normal(size=node.n)
    start, u0 = node.state.copy(), node.u.copy()
    plan = {0: [(0, 1.5)], 1: [(17, -0.25)], 2: [], 3: [(64, 2.0)], 4: [(5, 0.5), (40, -1.0)]}
    for i, sw in plan.items():
        node.switches[i] = list(sw)
    node._advance_realtime()
    for i, sw in plan.items():
        want = _exact(node, start[i], float(u0[i]), sw)
        np.testing.assert_allclose(node.state[i], want, rtol=0, atol=1e-12)
        assert node.u[i] == (sw[-1][1] if sw else u0[i])
        assert node.switches[i] == []


def test_a_control_after_its_own_period_is_applied_late_and_counted() -> None:
    node = _physics()
    ts = node.run.sample_period
    # Period 10 opened a quarter period ago.
    now = time.monotonic_ns()
    epoch = time.time_ns() - round((10 + 0.25) * ts * 1e9)
    node._clock = RealtimeClock(epoch, ts)
    node._period_k = 10
    node._apply_realtime(1, 10, 1.0, now)  # its own period: on time, switched at ~q = 16
    node._apply_realtime(2, 9, 1.0, now)  # the previous period's control: late
    node._apply_realtime(2, 8, 5.0, now)  # older than the control in force: ignored
    assert node.late_controls == 1
    ((q1, u1),) = node.switches[0]
    assert abs(q1 - QUANTA // 4) <= 2 and u1 == 1.0
    assert [u for _, u in node.switches[1]] == [1.0]


def test_a_period_some_vehicle_sent_no_control_in_counts_as_a_missed_input() -> None:
    node = _physics()
    node.switches = [[(0, 1.0)] for _ in range(node.n)]
    node._advance_realtime()  # every control came in its period
    assert node.missed_inputs == 0
    node.switches = [[(0, 1.0)] for _ in range(node.n)]
    node.switches[2] = []  # vehicle 3's did not: its last control held
    node._advance_realtime()
    assert node.missed_inputs == 1
    node.lost[3] = 5  # a vehicle dropped from the fleet sends none: not a miss
    node.switches = [[(0, 1.0)] for _ in range(node.n)]
    node.switches[2] = []
    node._advance_realtime()
    assert node.missed_inputs == 1


def test_the_physics_health_reports_its_measured_period_and_missed_inputs() -> None:
    from rallypoint.runtime.clock import LoopStats
    from rallypoint.runtime.physics_health import physics_health

    class _Rejects:
        total = 0

    class _Counted(_Part):
        rejects = _Rejects()
        resent = 0
        handler_errors = 0

        def rejects_by_key(self) -> dict[str, int]:
            return {}

    node = _physics()
    node.missed_inputs = 2
    stats = LoopStats(None)
    ms = 1_000_000
    for k, start in enumerate((0, 10 * ms, 20 * ms, 32 * ms)):
        stats.record(k, start, start + ms)
    h = physics_health(node, stats, _Counted())  # type: ignore[arg-type]
    assert h.period_p50 == 0.010 and h.period_max == 0.012
    assert 0.010 < h.period_p99 < 0.012
    assert h.missed_inputs == 2
