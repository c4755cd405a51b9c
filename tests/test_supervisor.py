"""The supervisor's decisions, on fake processes (no fleet): policy, backoff, hangs, who may
be respawned (one test stops a real `sleep`). The fleets are in tests/test_supervision.py."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import cast

from rallypoint.fleet.supervisor import HUNG_GRACE_S, Supervisor, describe_exit
from rallypoint.scenario.schema import SupervisionSpec

PREFIX = "rallypoint/f"


class FakeProc:
    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.code: int | None = None

    def poll(self) -> int | None:
        return self.code


def _sup(policy: str = "fail", **kw: float) -> tuple[Supervisor, io.StringIO]:
    out = io.StringIO()
    sup = Supervisor(SupervisionSpec(vehicle=policy, **kw), out=out, sim_time=lambda: 1.5)  # type: ignore[arg-type]
    return sup, out


def _proc(pid: int) -> subprocess.Popen[bytes]:
    return cast("subprocess.Popen[bytes]", FakeProc(pid))


def test_exit_codes_are_named() -> None:
    assert describe_exit(-9) == "killed by SIGKILL"
    assert describe_exit(-19) == "killed by SIGSTOP"
    assert describe_exit(1) == "exited with code 1"


def test_a_failure_before_the_start_always_ends_the_run() -> None:
    sup, _ = _sup("restart")
    p = _proc(10)
    sup.add("vehicle-2", p)
    cast(FakeProc, p).code = 1
    assert sup.poll() == []
    assert sup.failure == "vehicle-2 exited with code 1 (detected by exit code)"


def test_a_killed_vehicle_fails_the_run_by_default_and_says_so() -> None:
    sup, out = _sup()
    p = _proc(11)
    sup.add("vehicle-3", p)
    sup.epoch_mono = time.monotonic()
    sup.on_alive(f"{PREFIX}/alive/vehicle/3")
    sup.on_lost(f"{PREFIX}/alive/vehicle/3")
    cast(FakeProc, p).code = -9
    sup.poll()
    assert sup.failure == "vehicle-3 killed by SIGKILL (detected by liveliness)"
    (event,) = sup.timeline()
    assert event["action"] == "stop the run" and event["sim_time_s"] == 1.5
    assert "vehicle-3 killed by SIGKILL at t=1.50 s: stop the run" in out.getvalue()
    sup.poll()
    assert len(sup.timeline()) == 1  # reported once


def test_restart_backs_off_doubling_and_gives_up_after_max() -> None:
    sup, _ = _sup("restart", max_restarts=2, backoff=0.0)
    sup.epoch_mono = time.monotonic()
    actions = []
    for attempt in range(3):
        p = _proc(20 + attempt)
        sup.add("vehicle-1", p)
        if attempt:
            assert sup.on_ready(f"{PREFIX}/ready/vehicle/1") is not None  # rejoined
        cast(FakeProc, p).code = -9
        sup.poll()
        actions.append(sup.timeline()[-1]["action"])
        due = sup.poll()  # the respawn is due from the next poll on
        if attempt < 2:
            assert [m.name for m in due] == ["vehicle-1"]
    assert actions == [
        "restart in 0 s",
        "restart in 0 s",
        "stop the run (gave up after 2 restarts)",
    ]
    assert sup.failure is not None and sup.timeline()[0]["rejoined_at_s"] is not None


def test_restart_delay_doubles() -> None:
    sup, _ = _sup("restart", max_restarts=5, backoff=0.5)
    sup.epoch_mono = time.monotonic()
    delays = []
    for attempt in range(3):
        p = _proc(30 + attempt)
        sup.add("vehicle-4", p)
        sup.members["vehicle-4"].down = False
        cast(FakeProc, p).code = 1
        sup.poll()
        delays.append(sup.timeline()[-1]["action"])
        sup.members["vehicle-4"].restart_due = None
    assert delays == ["restart in 0.5 s", "restart in 1 s", "restart in 2 s"]


def test_a_hand_started_vehicle_is_supervised_by_liveliness_and_never_respawned() -> None:
    sup, _ = _sup("restart")
    sup.add("vehicle-5")  # no process: started by hand on another host
    sup.epoch_mono = time.monotonic()
    sup.on_alive(f"{PREFIX}/alive/vehicle/5")
    sup.on_lost(f"{PREFIX}/alive/vehicle/5")
    (event,) = sup.timeline()
    assert event["detected_by"] == "liveliness"
    assert event["action"] == "stop the run (started by hand: cannot respawn it)"
    assert sup.failure is not None


def test_a_spawned_process_whose_token_went_but_that_still_runs_is_hung() -> None:
    sup, _ = _sup()
    p = _proc(40)
    sup.add("vehicle-2", p)
    sup.epoch_mono = time.monotonic()
    sup.on_lost(f"{PREFIX}/alive/vehicle/2")
    sup.poll()
    assert sup.timeline() == []  # not yet: it may be dying
    time.sleep(HUNG_GRACE_S + 0.05)
    sup.poll()
    (event,) = sup.timeline()
    assert event["what"].startswith("hung") and sup.failure is not None


def test_a_lost_dashboard_is_reported_and_the_fleet_goes_on() -> None:
    sup, _ = _sup()
    p = _proc(50)
    sup.add("dashboard", p)
    sup.epoch_mono = time.monotonic()
    cast(FakeProc, p).code = 1
    sup.poll()
    assert sup.timeline()[0]["action"] == "continue" and sup.failure is None


def test_physics_loss_ends_the_run_whatever_the_policy() -> None:
    sup, _ = _sup("restart")
    p = _proc(60)
    sup.add("physics", p)
    sup.epoch_mono = time.monotonic()
    cast(FakeProc, p).code = -9
    sup.poll()
    assert sup.failure == "physics killed by SIGKILL (detected by exit code)"


def test_exits_after_the_run_is_over_are_not_failures() -> None:
    sup, _ = _sup()
    p = _proc(70)
    sup.add("vehicle-1", p)
    sup.epoch_mono = time.monotonic()
    sup.closing = True
    cast(FakeProc, p).code = 130
    sup.on_lost(f"{PREFIX}/alive/vehicle/1")
    sup.poll()
    assert sup.timeline() == [] and sup.failure is None


def test_a_loss_right_after_the_launcher_itself_stalled_is_the_hosts_fault() -> None:
    sup, _ = _sup()
    sup.add("vehicle-2")  # hand-started: judged by liveliness alone
    sup.epoch_mono = time.monotonic()
    sup.poll()
    time.sleep(0.6)  # the launcher did not run for more than half a 1 s lease
    sup.poll()
    sup.on_lost(f"{PREFIX}/alive/vehicle/2")
    (event,) = sup.timeline()
    assert "host overloaded" in event["what"] and sup.failure_is_host
    assert sup.worst_gap_s >= 0.6


def test_a_loss_while_the_launcher_keeps_time_is_the_processs_fault() -> None:
    sup, _ = _sup()
    sup.add("vehicle-2")
    sup.epoch_mono = time.monotonic()
    for _ in range(3):
        sup.poll()
        time.sleep(0.1)
    sup.on_lost(f"{PREFIX}/alive/vehicle/2")
    assert not sup.failure_is_host and "host" not in sup.timeline()[0]["what"]


def test_in_lockstep_a_starved_process_is_waited_for_not_failed() -> None:
    out = io.StringIO()
    sup = Supervisor(SupervisionSpec(), out=out, sim_time=lambda: 9.6, lockstep=True)
    p = _proc(80)
    sup.add("vehicle-40", p)
    sup.epoch_mono = time.monotonic()
    sup.on_lost(f"{PREFIX}/alive/vehicle/40")
    time.sleep(HUNG_GRACE_S + 0.05)
    sup.poll()
    sup.poll()
    (event,) = sup.timeline()
    assert event["action"] == "wait (lockstep: no deadline to miss)" and sup.failure is None
    cast(FakeProc, p).code = -9  # but if it does die, that still fails the run
    sup.on_alive(f"{PREFIX}/alive/vehicle/40")
    sup.on_lost(f"{PREFIX}/alive/vehicle/40")
    sup.poll()
    assert sup.failure == "vehicle-40 killed by SIGKILL (detected by liveliness)"


def test_children_that_lost_the_launcher_make_it_the_hosts_fault_and_are_not_respawned() -> None:
    from rallypoint.runtime.participant import EXIT_LAUNCHER_LOST

    sup, _ = _sup("restart")
    p = _proc(90)
    sup.add("vehicle-5", p)
    sup.epoch_mono = time.monotonic()
    cast(FakeProc, p).code = EXIT_LAUNCHER_LOST
    assert sup.poll() == [] and sup.poll() == []  # no respawn is ever due
    (event,) = sup.timeline()
    assert event["what"].startswith("lost the launcher") and "host overloaded" in event["what"]
    assert event["action"].startswith("stop the run (host overloaded")
    assert sup.failure_is_host


def test_continue_goes_on_without_a_survivable_vehicle_and_stops_for_the_others() -> None:
    out = io.StringIO()
    went: list[str] = []
    sup = Supervisor(
        SupervisionSpec(vehicle="continue"),
        out=out,
        sim_time=lambda: 4.0,
        survivable=lambda name: "N−1 verdict disconnects" if name == "vehicle-4" else None,
        on_continue=lambda m: went.append(m.name),
    )
    procs = {i: _proc(20 + i) for i in (3, 4)}
    for i, p in procs.items():
        sup.add(f"vehicle-{i}", p)
    sup.epoch_mono = time.monotonic()
    cast(FakeProc, procs[3]).code = -9
    sup.poll()
    assert went == ["vehicle-3"] and sup.failure is None
    assert sup.timeline()[0]["action"] == "go on without it (continue)"
    assert "vehicle-3 killed by SIGKILL at t=4.00 s: go on without it" in out.getvalue()
    sup.poll()
    assert went == ["vehicle-3"]  # decided once
    cast(FakeProc, procs[4]).code = 1
    sup.poll()
    assert went == ["vehicle-3"]
    assert sup.failure == "vehicle-4 exited with code 1 (detected by exit code)"
    assert sup.timeline()[1]["action"] == (
        "stop the run (the fleet cannot go on without it: N−1 verdict disconnects)"
    )


def test_continue_checks_a_second_loss_against_the_graph_the_first_left() -> None:
    from rallypoint.fleet.going_on import GoingOn
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve
    from tests.fleet_run import config

    res = resolve(load_scenario(config("paper-leaderless"), {"supervision.vehicle": "continue"}))
    going = GoingOn(res)
    # paper-leaderless: edges 1–2, 1–3, 2–4, 3–4, 4–5; losing 4 cuts 5 off (N−1 table)
    assert going.why_not("vehicle-3") is None
    assert going.why_not("vehicle-4") is not None and "cuts off 5" in going.why_not("vehicle-4")
    going.pending.add(3)
    second = {i: going.why_not(f"vehicle-{i}") for i in (1, 2, 4, 5)}
    # without 3 the fleet is the path 1–2–4–5: its inner vehicles now split it, its ends not
    assert second == {
        1: None,
        2: "after vehicle-3, its loss is disconnects",
        4: "after vehicle-3, its loss is disconnects",
        5: None,
    }


def test_a_process_found_stopped_when_its_token_goes_is_hung_at_once() -> None:
    """SIGSTOP: known the moment its token goes (the lease), not after the exit grace."""
    proc = subprocess.Popen(["sleep", "30"])
    try:
        os.kill(proc.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 5
        while not _is_stopped(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        sup, out = _sup()
        sup.add("vehicle-2", proc)
        sup.epoch_mono = time.monotonic()
        sup.on_alive(f"{PREFIX}/alive/vehicle/2")
        sup.on_lost(f"{PREFIX}/alive/vehicle/2")  # no poll: decided in the callback
        assert sup.failure == "vehicle-2 hung (stopped, liveliness lost) (detected by liveliness)"
        assert "vehicle-2 hung (stopped, liveliness lost) at t=1.50 s" in out.getvalue()
    finally:
        proc.kill()  # by its pid
        proc.wait()


def _is_stopped(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rfind(")") + 2 :].startswith("T")
