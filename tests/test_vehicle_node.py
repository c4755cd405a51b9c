"""VehicleNode's state machine: one real node on a MemoryBus, the test playing the rest.

The rig (``tests/vehicle_rig.py``) runs vehicle 1 and plays its physics and neighbours 2
and 3: alive tokens, the start, sensor[k] and estimate[k] in, control/estimate/health out.
The tests check what the node publishes and the counters it reports, not its private
state, so they survive a rewrite of ``_step``. Every expected control is recomputed from the
same inputs with ``SampledLaw``/``relative_terms`` (docs/algorithm.md §6), to 1e-12.

Time is virtual (``tests/virtual_clock.py``), for determinism: the loop's clock moves only
when every ready callback has run, and then straight to the next timer; the runtime's
``time`` functions read the same clock. So a test says at which instant each input arrives
(``rig.until(rig.t(k))``), the node's deadline timer fires exactly at t_k + input_wait·T_s,
and a host that did not schedule the node is a jump of the clock with nothing run
(``clock.stall``). Results do not depend on the host's load, and each test takes well
under a second of wall time.
"""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np
import pytest

from rallypoint.runtime.fault_script import INCARNATION_ENV
from tests.vehicle_rig import (
    ME,
    TOL,
    TS,
    Inputs,
    Rig,
    Used,
    assert_estimate,
    brief,
    carried,
    drive,
    expected,
    law_step,
    link,
)

# --- 1. lockstep --------------------------------------------------------------------------


def test_lockstep_step_runs_only_with_all_inputs_and_computes_the_law(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("lockstep", steps=3)
    inputs = Inputs(b)
    us, ests = expected(b, inputs, inputs.fresh())
    law = b.gains.law(TS)
    # Each step completed by a different input; in step 1 estimate 3[2] overtakes 3[1] and
    # must not stand in for it. ("s": the sensor, j: neighbour j, (j, k): a given stamp.)
    orders: dict[int, list[str | int | tuple[int, int]]] = {
        0: ["s", 2, 3],
        1: [(3, 2), "s", 2, 3],
        2: [2, "s"],
    }

    async def scenario(rig: Rig) -> None:
        await rig.start()
        for k, order in orders.items():
            for n, item in enumerate(order):
                if isinstance(item, str):
                    rig.sensor(k, inputs.yr[k])
                else:
                    j, stamp = item if isinstance(item, tuple) else (item, k)
                    rig.estimate(inputs.est[j][stamp])
                await rig.settle()
                done = n == len(order) - 1
                assert rig.control_ks() == list(range(k + done)), (k, item)
            assert rig.u(k) == pytest.approx(us[k], abs=TOL)
            assert_estimate(rig.estimate_at(k + 1), ests[k + 1], us[k])
        # Step 0 once more by hand, docs/algorithm.md §3 (4), leaderless (no b in sx, sv).
        e, d = ests[0], law.design
        nb = [(w, inputs.est[j][0]) for j, w in b.neighbours]
        sx = sum(w * (e[0] - m.x) for w, m in nb)
        sv = sum(w * (e[1] - m.v) for w, m in nb)
        by_hand = -d.alpha_v * e[1] + d.k_cx * sx + d.k_cv * sv + float(e[2:] @ law.K_cd)
        assert rig.u(0) == pytest.approx(by_hand, abs=1e-9)
        h = await rig.finish()
        assert h.extra["stale_steps"] == 0 and h.missed_inputs == 0

    drive(monkeypatch, b, scenario)


def _arrivals(steps: int, order: str) -> list[tuple[str | int, int]]:
    """(source, stamp) of every input of a run, in arrival ``order``."""
    if order == "overtaking":  # every source's stamp k+1 ahead of its stamp k (k even)
        return [(s, k ^ 1) for k in range(steps) for s in ("s", 2, 3)]
    items: list[tuple[str | int, int]] = [(s, k) for k in range(steps) for s in ("s", 2, 3)]
    if order == "reversed":
        items.reverse()
    elif order == "shuffled-duplicated":
        rnd = random.Random(7)
        items += [items[i] for i in rnd.sample(range(len(items)), 8)]
        rnd.shuffle(items)
    return items


@pytest.mark.parametrize("order", ["in-order", "reversed", "overtaking", "shuffled-duplicated"])
def test_lockstep_controls_do_not_depend_on_arrival_order_or_duplicates(
    monkeypatch: pytest.MonkeyPatch, order: str
) -> None:
    b = brief("lockstep", steps=6)
    inputs = Inputs(b)
    us, _ = expected(b, inputs, inputs.fresh())
    items = _arrivals(6, order)
    assert set(items) == set(_arrivals(6, "in-order"))

    async def scenario(rig: Rig) -> None:
        await rig.start()
        for source, k in items:
            if source == "s":
                rig.sensor(k, inputs.yr[k])
            else:
                rig.estimate(inputs.est[int(source)][k])
        h = await rig.finish()
        assert rig.control_ks() == list(range(6))
        np.testing.assert_allclose([rig.u(k) for k in range(6)], us, rtol=0, atol=TOL)
        # Each stamp a step needed counts once, however often it came; none is stale.
        for j in (2, 3):
            assert (link(h, j).received, link(h, j).lost) == (6, 0)
        assert h.extra["sensor_received"] == sum(s == "s" for s, _ in items)
        assert h.extra["stale_steps"] == 0

    drive(monkeypatch, b, scenario)


# --- 2. realtime: neighbours ahead, late or missing ---------------------------------------


def test_realtime_neighbour_a_step_ahead_is_used_at_its_own_stamp(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Neighbours that already ran step k publish estimate[k+1] before our sensor[k] comes:
    # the normal case in realtime. Step k must still use their estimates stamped k.
    b = brief("realtime", steps=3)
    inputs = Inputs(b)
    us, _ = expected(b, inputs, inputs.fresh())

    async def scenario(rig: Rig) -> None:
        await rig.start()
        await rig.until(rig.t(0))
        await rig.inputs(0, inputs)
        await rig.until(rig.t(1))
        for k in (1, 2):
            for msg in inputs.at(k).values():
                rig.estimate(msg)
        await rig.until(rig.t(1.2))
        await rig.inputs(1, inputs)
        await rig.until(rig.t(2))
        rig.sensor(2, inputs.yr[2])
        h = await rig.finish()
        np.testing.assert_allclose([rig.u(k) for k in range(3)], us, rtol=0, atol=TOL)
        assert rig.control_at(1)[0] == pytest.approx(rig.t(1.2), abs=1e-5)
        assert h.extra["stale_steps"] == 0 and h.missed_inputs == 0

    drive(monkeypatch, b, scenario)


def test_realtime_overtaking_estimate_does_not_run_the_step_before_its_deadline(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("realtime", steps=3)
    inputs = Inputs(b)
    us, _ = expected(b, inputs, inputs.fresh())

    async def scenario(rig: Rig) -> None:
        await rig.start()
        await rig.until(rig.t(0))
        await rig.inputs(0, inputs)
        await rig.until(rig.t(1))
        rig.estimate(inputs.est[3][2])  # reordered on the way: 3[2] ahead of 3[1]
        await rig.inputs(1, inputs, skip=(3,))
        await rig.until(rig.t(1.2))  # inside the 0.5 T_s wait
        rig.estimate(inputs.est[3][1])
        await rig.settle()
        await rig.until(rig.t(2))
        await rig.inputs(2, inputs, skip=(3,))
        await rig.finish()
        assert rig.u(1) == pytest.approx(us[1], abs=TOL)

    drive(monkeypatch, b, scenario)


async def _neighbour_3_misses_step_1(rig: Rig, inputs: Inputs) -> None:
    """Step 1 without estimate 3[1], which then arrives 0.7 T_s late; a run of 3 steps."""
    await rig.start()
    await rig.until(rig.t(0))
    await rig.inputs(0, inputs)
    await rig.until(rig.t(1))
    await rig.inputs(1, inputs, skip=(3,))
    await rig.until(rig.t(1.5) - 1e-6)  # input_wait = 0.5: just before the deadline
    assert rig.control_ks() == [0]
    await rig.until(rig.t(1.5) + 5e-6)
    assert rig.control_ks() == [0, 1]
    await rig.until(rig.t(1.7))
    rig.estimate(inputs.est[3][1])
    await rig.settle()
    assert rig.control_ks() == [0, 1]
    await rig.until(rig.t(2))
    await rig.inputs(2, inputs)


def test_realtime_missing_estimate_runs_at_the_deadline_with_hold_last(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("realtime", steps=3)
    inputs = Inputs(b)

    def held(k: int) -> dict[int, tuple[float, float]]:
        out = inputs.fresh()(k)
        if k == 1:
            out[3] = (inputs.est[3][0].x, inputs.est[3][0].v)
        return out

    us, ests = expected(b, inputs, held)
    assert abs(us[1] - expected(b, inputs, inputs.fresh())[0][1]) > 1e-3  # holding shows

    async def scenario(rig: Rig) -> None:
        await _neighbour_3_misses_step_1(rig, inputs)
        h = await rig.finish()
        assert rig.t(1.5) - 1e-8 <= rig.control_at(1)[0] <= rig.t(1.5) + 5e-6
        # The late 3[1] changed neither step 1 nor step 2 (which had 3[2]).
        np.testing.assert_allclose([rig.u(k) for k in range(3)], us, rtol=0, atol=TOL)
        assert_estimate(rig.estimate_at(3), ests[3], us[2])
        assert h.missed_inputs == 1 and h.extra["stale_steps"] == 1
        # 3[1] came after its step: late (and received), not lost (issue 15.6).
        assert (link(h, 2).lost, link(h, 3).lost) == (0, 0)
        assert (link(h, 2).received, link(h, 3).received) == (3, 3)
        assert h.extra["sensor_missing"] == 0

    drive(monkeypatch, b, scenario)


def test_realtime_estimate_after_the_deadline_is_counted_late(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("realtime", steps=3)
    inputs = Inputs(b)

    async def scenario(rig: Rig) -> None:
        await _neighbour_3_misses_step_1(rig, inputs)
        h = await rig.finish()
        assert (link(h, 2).late, link(h, 3).late) == (0, 1)

    drive(monkeypatch, b, scenario)


# --- 3. catch-up --------------------------------------------------------------------------


def test_realtime_node_that_falls_periods_behind_skips_to_the_current_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("realtime", steps=5)
    inputs = Inputs(b)
    us, ests = expected(b, inputs, inputs.fresh())
    law = b.gains.law(TS)

    async def scenario(rig: Rig) -> None:
        await rig.start()
        await rig.until(rig.t(0))
        await rig.inputs(0, inputs)
        await rig.until(rig.t(1))
        # Step 1's inputs are queued, then the host does not run the node for 3.5 periods.
        await rig.stalled_with(1, inputs, 3.5)
        # It skipped to step 4, carrying ê[1] open loop with u[0] held (ε = 0), and told
        # its neighbours with one estimate stamped 4.
        est4 = ests[1]
        for _ in range(3):
            est4 = law.observer_step(est4, us[0], 0.0)
        assert [m.k for m in rig.estimates] == [0, 1, 4]
        assert_estimate(rig.estimate_at(4), est4, us[0])
        assert rig.control_ks() == [0]
        await rig.inputs(4, inputs)
        u4, est5 = law_step(b, est4, inputs.yr[4], inputs.fresh()(4))
        h = await rig.finish()
        assert rig.control_ks() == [0, 4]
        assert rig.u(4) == pytest.approx(u4, abs=TOL)
        assert [m.k for m in rig.estimates] == [0, 1, 4, 5]
        assert_estimate(rig.estimate_at(5), est5, u4)
        assert all(t < rig.t(m.k + 1) for t, m in rig.controls)  # none for a period over
        assert h.extra["skipped_steps"] == 3

    drive(monkeypatch, b, scenario)


def test_realtime_a_step_complete_before_its_predecessor_s_timer_runs_after_the_skip(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Only stamp next_k starts step next_k from an input: a step whose inputs all came while
    # the step before it still waited must run when the deadline timer's catch-up reaches
    # it, not wait for a later stamp (found in review; a physics clock a little ahead of the
    # vehicle's, on another host, and a late loop: input_wait 1.2 stands in for both).
    b = brief("realtime", steps=6)
    b = replace(b, run=replace(b.run, input_wait=1.2))
    inputs = Inputs(b)

    async def scenario(rig: Rig) -> None:
        await rig.start()
        await rig.until(rig.t(0))
        await rig.inputs(0, inputs)
        await rig.until(rig.t(1))
        await rig.inputs(1, inputs, skip=(2,))  # step 1 waits for neighbour 2's estimate[1]
        await rig.until(rig.t(1.9))
        await rig.inputs(2, inputs)  # step 2 complete while step 1 still waits
        await rig.until(rig.t(2.3))  # step 1's timer fired at t_2.2: step 1 skipped
        assert rig.control_ks() == [0, 2]  # and step 2 ran then, in its own period
        for k in (3, 4, 5):
            await rig.until(rig.t(k))
            await rig.inputs(k, inputs)
        h = await rig.finish()
        assert rig.control_ks() == [0, 2, 3, 4, 5]
        assert h.extra["skipped_steps"] == 1

    drive(monkeypatch, b, scenario)


@pytest.mark.parametrize("respawned", [False, True])
def test_realtime_a_late_start_counts_its_lost_periods_as_skipped_unless_respawned(
    monkeypatch: pytest.MonkeyPatch, respawned: bool
) -> None:
    # A respawned vehicle joins at the current step: the steps before it are the outage's
    # (summary.json's restart_outages), and counted as skipped they made every restart
    # test's run read "host overloaded". A first start heard late is the host's, and counts.
    if respawned:
        monkeypatch.setenv(INCARNATION_ENV, "1")
    else:
        monkeypatch.delenv(INCARNATION_ENV, raising=False)
    b = brief("realtime", steps=6)
    inputs = Inputs(b)

    async def scenario(rig: Rig) -> None:
        await rig.start_late(3.5)
        assert [m.k for m in rig.estimates] == [0, 3]  # joined at the current step
        await rig.inputs(3, inputs)
        await rig.until(rig.t(4))
        # After the join a period lapses as any would: step 4's inputs are queued, and the
        # host does not run the node until step 5's period. That skip counts either way.
        await rig.stalled_with(4, inputs, 1.5)
        await rig.inputs(5, inputs)
        h = await rig.finish()
        assert rig.control_ks() == [3, 5]
        assert h.extra["first_step"] == 3
        assert h.extra["skipped_steps"] == (1 if respawned else 3 + 1)

    drive(monkeypatch, b, scenario)


# --- 4. staleness policies ----------------------------------------------------------------


@pytest.mark.parametrize("policy", ["hold", "predict"])
def test_stale_neighbour_estimate_is_held_or_predicted(
    monkeypatch: pytest.MonkeyPatch, policy: str
) -> None:
    b = brief("realtime", steps=4, staleness=policy)
    inputs = Inputs(b)
    law = b.gains.law(TS)
    last3 = inputs.est[3][0]  # neighbour 3 falls silent after its estimate stamped 0

    def used(policy: str) -> Used:
        def at(k: int) -> dict[int, tuple[float, float]]:
            out = inputs.fresh()(k)
            if k > 0:  # 3[0] is k periods old at step k
                out[3] = (last3.x, last3.v) if policy == "hold" else carried(law, last3, k)
            return out

        return at

    us, _ = expected(b, inputs, used(policy))
    other, _ = expected(b, inputs, used("predict" if policy == "hold" else "hold"))
    assert min(abs(a - c) for a, c in zip(us[1:], other[1:], strict=True)) > 1e-6

    async def scenario(rig: Rig) -> None:
        await rig.start()
        for k in range(4):
            await rig.until(rig.t(k))
            await rig.inputs(k, inputs, skip=(3,) if k else ())
        h = await rig.finish()
        np.testing.assert_allclose([rig.u(k) for k in range(4)], us, rtol=0, atol=TOL)
        assert h.extra["predicted_uses"] == (3 if policy == "predict" else 0)
        assert h.extra["stale_steps"] == 3 and h.missed_inputs == 3
        assert link(h, 3).lost == 3

    drive(monkeypatch, b, scenario)


# --- 5. garbage and mismatched ids --------------------------------------------------------


def test_estimate_whose_vehicle_differs_from_its_key_is_rejected_not_used(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = brief("lockstep", steps=2)
    inputs = Inputs(b)
    us, _ = expected(b, inputs, inputs.fresh())
    genuine = inputs.est[2][0]
    impostor = replace(genuine, vehicle=5, x=genuine.x + 50.0)

    async def scenario(rig: Rig) -> None:
        await rig.start()
        rig.estimate(impostor, on=2)  # vehicle 5's estimate on vehicle 2's key
        rig.raw_estimate(3, b"\x93not msgpack at all")
        rig.sensor(0, inputs.yr[0])
        rig.estimate(inputs.est[3][0])
        await rig.settle()
        assert rig.control_ks() == []  # the impostor did not complete step 0
        rig.estimate(genuine)
        await rig.settle()
        assert rig.u(0) == pytest.approx(us[0], abs=TOL)
        await rig.inputs(1, inputs)
        h = await rig.finish()
        assert h.rejects == 2
        assert (link(h, 2).received, link(h, 3).received) == (2, 2)

    drive(monkeypatch, b, scenario)


# --- 6. health ----------------------------------------------------------------------------


def test_final_health_reports_what_happened(monkeypatch: pytest.MonkeyPatch) -> None:
    b = brief("realtime", steps=6)
    inputs = Inputs(b)

    async def scenario(rig: Rig) -> None:
        await rig.start()
        for k in range(6):
            await rig.until(rig.t(k))
            if k == 3:
                rig.sensor(3, inputs.yr[3])  # a duplicate sensor reading
                rig.raw_estimate(2, b"")  # and an empty payload
            await rig.inputs(k, inputs, skip=(3,) if k == 2 else ())
        h = await rig.finish()
        assert (h.vehicle, h.k, h.extra["final"]) == (ME, 6, 1)
        assert rig.control_ks() == list(range(6))
        assert h.missed_inputs == 1 and h.extra["stale_steps"] == 1
        assert h.rejects == 1
        assert [(lk.peer, lk.received, lk.lost) for lk in h.links] == [(2, 6, 0), (3, 5, 1)]
        assert (h.extra["sensor_received"], h.extra["sensor_missing"]) == (7, 0)
        assert h.extra["skipped_steps"] == 0 and h.extra["predicted_uses"] == 0
        assert h.extra["window_steps"] == 6  # the age percentiles cover all 6 steps' uses
        assert h.late_steps == 0
        # Steps start at t_k but step 2, at its deadline 0.5 T_s on: periods T_s, 1.5, 0.5 T_s.
        assert h.period_p50 == pytest.approx(TS, abs=1e-8)
        assert h.period_max == pytest.approx(1.5 * TS, abs=1e-8)

    drive(monkeypatch, b, scenario)
