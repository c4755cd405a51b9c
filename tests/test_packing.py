"""Several vehicles per process in `up` (`[processes] vehicles_per_process`, `up --pack K`),
without a fleet: the packing, the scenario key and the flag, the supervisor's view of a
pack process, `continue` against the graph without all of a pack, the pre-flight for the
packing chosen, the ACL of a pack's certificate, and `logs` finding a packed vehicle's log.
The fleets are in tests/test_fleet_packed_up.py.
"""

from __future__ import annotations

import io
import json
import subprocess
import time
from pathlib import Path
from typing import Any, cast

import pytest

from rallypoint.cli.common import load_resolved
from rallypoint.cli.main import main
from rallypoint.fleet.going_on import GoingOn
from rallypoint.fleet.machine import Machine
from rallypoint.fleet.packing import is_pack, owners, pack_name, pack_vehicles, process_label
from rallypoint.fleet.preflight import FleetPlan, demand, pack_suggestion, preflight
from rallypoint.fleet.runs import load_run
from rallypoint.fleet.supervisor import HUNG_GRACE_S, Supervisor
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.load import load_scenario, scenario_from_dict, scenario_to_dict
from rallypoint.scenario.resolve import resolve
from rallypoint.scenario.schema import ProcessFault, SupervisionSpec
from tests.fleet_run import config, scenario_with

PREFIX = "rallypoint/f"
BIG = Machine(mem_available=64 << 30, cores=8.0, nofile=65536, nproc=1 << 20, user_tasks=100)


# ---------------------------------------------------------------- the packing


def test_vehicles_are_packed_in_id_order_and_a_lone_vehicle_is_an_ordinary_process() -> None:
    assert pack_vehicles(range(1, 6), 2) == {
        "vehicles-1-2": (1, 2),
        "vehicles-3-4": (3, 4),
        "vehicle-5": (5,),
    }
    assert pack_vehicles([5, 1, 2, 3, 4], 4) == {"vehicles-1-4": (1, 2, 3, 4), "vehicle-5": (5,)}
    assert pack_vehicles(range(1, 4), 1) == {
        "vehicle-1": (1,),
        "vehicle-2": (2,),
        "vehicle-3": (3,),
    }
    # --spawn left vehicle 3 out: the name never claims a vehicle the process does not hold
    assert pack_vehicles([1, 2, 4, 5], 3) == {"vehicles-1_2_4": (1, 2, 4), "vehicle-5": (5,)}
    assert pack_name((1, 3)) == "vehicles-1_3" and pack_name((1, 2, 3)) == "vehicles-1-3"
    assert is_pack("vehicles-1-4") and is_pack("vehicles-1_3") and not is_pack("vehicle-4")
    assert owners({"vehicles-1-2": (1, 2)}) == {1: "vehicles-1-2", 2: "vehicles-1-2"}
    assert process_label("vehicles-3-4", (3, 4)) == "vehicles-3-4 (vehicle-3, vehicle-4)"
    assert process_label("vehicle-5", (5,)) == "vehicle-5"
    with pytest.raises(ValueError, match=">= 1"):
        pack_vehicles([1, 2], 0)


# ---------------------------------------------------------------- the scenario and the flag


@pytest.mark.parametrize(
    ("value", "got"),
    [
        ("0", "got 0"),
        ('"x"', "got the string 'x'"),
        ("6", "got 6"),
        ("2.0", "got 2.0"),
        ("true", "got true"),
    ],
)
def test_a_bad_vehicles_per_process_is_one_line_naming_the_key(
    tmp_path: Path, value: str, got: str
) -> None:
    scn = scenario_with(
        tmp_path, "paper-leaderless", f"[processes]\nvehicles_per_process = {value}"
    )
    with pytest.raises(ConfigError) as err:
        load_scenario(scn)
    text = str(err.value)
    assert "processes.vehicles_per_process: expected an integer from 1 to 5" in text
    assert got in text and "\n" not in text


def test_up_refuses_a_bad_packing_in_one_line_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scn = scenario_with(tmp_path, "paper-leaderless", "[processes]\nvehicles_per_process = 0")
    assert main(["up", scn, "--runs", str(tmp_path / "runs"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "processes.vehicles_per_process" in err
    # --pack beyond the fleet: the same check, from the flag
    assert main(["up", config("paper-leaderless"), "--pack", "9", "--runs", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "got 9 (from an override)" in err
    for bad in ("0", "x"):  # not even an integer >= 1: argparse's one line
        with pytest.raises(SystemExit) as exit_:
            main(["up", config("paper-leaderless"), "--pack", bad])
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--pack: expected an integer >= 1" in err
    assert not (tmp_path / "runs").exists()


def test_the_packing_defaults_to_one_round_trips_and_pack_beats_the_scenario(
    tmp_path: Path,
) -> None:
    plain = load_scenario(config("paper-leaderless"))
    assert plain.processes.vehicles_per_process == 1
    scn = scenario_with(tmp_path, "paper-leaderless", "[processes]\nvehicles_per_process = 2")
    two = load_scenario(scn)
    assert two.processes.vehicles_per_process == 2
    assert scenario_from_dict(scenario_to_dict(two), two.source) == two
    three = load_scenario(scn, {"processes.vehicles_per_process": 3})  # what up --pack 3 does
    assert three.processes.vehicles_per_process == 3
    # check --pack 3 (check takes it as a plan, not an override): 3 beats the scenario's 2
    res = resolve(two)
    assert demand(res, FleetPlan(pack=3)).pack == 3
    assert demand(res, FleetPlan()).pack == 2


# ---------------------------------------------------------------- supervision


class FakeProc:
    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.code: int | None = None

    def poll(self) -> int | None:
        return self.code


def _pack_sup(
    policy: str = "fail", faults: tuple[ProcessFault, ...] = (), **kw: Any
) -> tuple[Supervisor, io.StringIO, FakeProc]:
    out = io.StringIO()
    sup = Supervisor(
        SupervisionSpec(vehicle=policy, backoff=0.0),
        out=out,
        sim_time=lambda: 1.5,
        faults=faults,
        **kw,
    )
    proc = FakeProc(31)
    sup.add("vehicles-3-4", cast("subprocess.Popen[bytes]", proc), (3, 4))
    return sup, out, proc


def test_a_pack_process_is_alive_and_ready_when_all_its_vehicles_are() -> None:
    sup, out, _ = _pack_sup()
    member = sup.members["vehicles-3-4"]
    assert member.role == "vehicle" and sup.member_of("vehicle-4") is member
    assert "started vehicles-3-4 (pid 31): vehicle-3, vehicle-4" in out.getvalue()
    sup.on_alive(f"{PREFIX}/alive/vehicle/3")
    assert not member.alive
    sup.on_alive(f"{PREFIX}/alive/vehicle/4")
    assert member.alive
    sup.on_ready(f"{PREFIX}/ready/vehicle/3")
    assert not member.ready and "ready" not in out.getvalue().split("vehicle-4\n", 1)[1]
    sup.on_ready(f"{PREFIX}/ready/vehicle/4")
    assert member.ready and "vehicles-3-4 (vehicle-3, vehicle-4) ready" in out.getvalue()


def test_a_killed_pack_fails_the_run_naming_the_process_and_its_vehicles() -> None:
    sup, out, proc = _pack_sup()
    sup.epoch_mono = time.monotonic()
    for i in (3, 4):
        sup.on_alive(f"{PREFIX}/alive/vehicle/{i}")
    sup.on_lost(f"{PREFIX}/alive/vehicle/3")
    proc.code = -9
    sup.poll()
    assert sup.failure == (
        "vehicles-3-4 (vehicle-3, vehicle-4) killed by SIGKILL (detected by liveliness)"
    )
    (event,) = sup.timeline()
    assert event["process"] == "vehicles-3-4" and event["vehicles"] == [3, 4]
    assert "vehicles-3-4 (vehicle-3, vehicle-4) killed by SIGKILL at t=1.50 s" in out.getvalue()


def test_a_pack_whose_vehicles_tokens_went_but_that_still_runs_is_hung() -> None:
    sup, _, _ = _pack_sup()
    sup.epoch_mono = time.monotonic()
    for i in (3, 4):
        sup.on_alive(f"{PREFIX}/alive/vehicle/{i}")
    sup.on_lost(f"{PREFIX}/alive/vehicle/4")
    sup.on_lost(f"{PREFIX}/alive/vehicle/3")  # the first loss started the grace
    time.sleep(HUNG_GRACE_S + 0.05)
    sup.poll()
    assert sup.failure is not None and sup.failure.startswith(
        "vehicles-3-4 (vehicle-3, vehicle-4) hung (liveliness lost, still running)"
    )


def test_a_packed_vehicles_scripted_restart_respawns_its_process_and_all_rejoin() -> None:
    fault = ProcessFault(process="vehicle-4", action="restart", at=1.0)
    sup, out, proc = _pack_sup("fail", faults=(fault,))
    sup.epoch_mono = time.monotonic()
    proc.code = -9
    sup.poll()
    assert sup.failure is None
    (due,) = sup.poll()  # backoff 0: due at once
    assert due.name == "vehicles-3-4" and due.restarts == 1
    sup.add("vehicles-3-4", cast("subprocess.Popen[bytes]", FakeProc(32)), (3, 4))
    assert sup.on_ready(f"{PREFIX}/ready/vehicle/3") is None  # one of two back: not yet
    assert sup.on_ready(f"{PREFIX}/ready/vehicle/4") is due
    assert "vehicles-3-4 (vehicle-3, vehicle-4) rejoined" in out.getvalue()
    assert sup.scripted()[0]["happened"] is True


def test_continue_is_decided_for_all_of_a_packs_vehicles_at_once() -> None:
    res = resolve(load_scenario(config("paper-leaderless"), {"supervision.vehicle": "continue"}))
    going = GoingOn(res)
    # paper-leaderless: edges 1–2, 1–3, 2–4, 3–4, 4–5, vehicles 1 and 2 measure absolute
    # position. Without 4 alone, 5 is cut off; without 4 and 5 together the rest is whole.
    assert going.why_not_all([4]) == going.why_not("vehicle-4")
    assert "cuts off 5" in str(going.why_not_all([4]))
    assert going.why_not_all([4, 5]) is None
    split = going.why_not_all([3, 4])
    assert split is not None and split.startswith("without vehicle-3, vehicle-4: N−1 verdict")
    assert "cuts off 5" in split  # named by its own id, not the reduced graph's
    assert "cuts off 3, 4, 5" in str(going.why_not_all([1, 2]))  # no absolute reading left
    going.pending.add(5)  # after an earlier loss: the graph it left
    assert going.why_not_all([5]) is None  # already gone
    assert going.why_not_all([3, 4]) is None  # 1–2 remain, together
    assert going.why_not_all([1, 2]) == "after vehicle-5, its loss is disconnects"


# ---------------------------------------------------------------- pre-flight


@pytest.fixture(scope="module")
def ring_200() -> Any:
    return load_resolved(config("ring-20"), {"vehicles": 200, "timing.clock": "lockstep"})


def test_the_packing_counts_a_processs_overhead_once_per_pack(ring_200: Any) -> None:
    one, packed = demand(ring_200, FleetPlan()), demand(ring_200, FleetPlan(pack=25))
    assert one.processes["vehicle"] == 200 and one.processes["pack"] == 0
    assert packed.processes["vehicle"] == 0 and packed.processes["pack"] == 8
    assert packed.memory["vehicles"] < one.memory["vehicles"] / 5
    assert packed.threads < one.threads / 10 and packed.fds_per_process < one.fds_per_process
    odd = demand(ring_200, FleetPlan(pack=199))  # 199 + a process of one vehicle
    assert (odd.processes["pack"], odd.processes["vehicle"]) == (1, 1)
    # realtime CPU: the per-process part once per pack
    rt = load_resolved(config("ring-20"), {"vehicles": 200})
    assert demand(rt, FleetPlan(pack=25)).cpu_cores < demand(rt, FleetPlan()).cpu_cores / 2


@pytest.mark.slow
def test_a_fleet_that_does_not_fit_unpacked_is_told_a_packing_that_does(ring_200: Any) -> None:
    small = Machine(mem_available=3 << 30, cores=2.0, nofile=65536, nproc=1 << 20, user_tasks=10)
    checks = preflight(ring_200, FleetPlan(dashboard=False), small, quick=True)
    mem = next(c for c in checks if c.name == "memory")
    assert mem.status == "FAIL" and "--pack 3 fits" in mem.message, mem.message
    assert mem.data["suggested_pack"] == 3
    found = pack_suggestion(ring_200, FleetPlan(dashboard=False), small)
    assert found is not None and found[1].total_memory < 0.8 * (3 << 30)
    fits = preflight(ring_200, FleetPlan(dashboard=False, pack=3), small, quick=True)
    assert next(c for c in fits if c.name == "memory").status == "ok"
    tiny = Machine(mem_available=100 << 20, cores=1.0, nofile=65536, nproc=1 << 20, user_tasks=1)
    mem = next(c for c in preflight(ring_200, FleetPlan(), tiny, quick=True) if c.name == "memory")
    assert "no packing fits this machine either" in mem.message
    more = preflight(ring_200, FleetPlan(pack=201), BIG, quick=True)
    packing = next(c for c in more if c.name == "packing")
    assert packing.status == "FAIL" and "at most 200 vehicles per process" in packing.message


@pytest.mark.slow
def test_check_pack_prints_the_packed_fleets_needs(capsys: pytest.CaptureFixture[str]) -> None:
    """``check --pack K`` on a large fleet: preflight only, no fleet started (N > 200 skips
    the delay-margin search)."""
    argv = [
        "check",
        config("ring-20"),
        "--vehicles",
        "1000",
        "--clock",
        "lockstep",
        "--no-dashboard",
    ]
    main([*argv, "--pack", "50", "--json"])
    packed = {c["name"]: c for c in json.loads(capsys.readouterr().out)["checks"]}
    main([*argv, "--json"])
    plain = {c["name"]: c for c in json.loads(capsys.readouterr().out)["checks"]}
    assert packed["memory"]["pack"] == 50 and plain["memory"]["pack"] == 1
    assert packed["memory"]["vehicles"] < plain["memory"]["vehicles"] / 10
    assert "1000 vehicles in 20 processes (--pack 50)" in packed["memory"]["message"]
    assert "20 packs of 50 vehicles" in packed["processes"]["message"]
    assert packed["processes"]["processes"] == 21  # and the physics
    main([*argv, "--pack", "50"])
    text = capsys.readouterr().out
    assert "20 packs of 50 vehicles" in text and "(--pack 50)" in text


# ---------------------------------------------------------------- security


def test_a_packs_certificate_is_granted_exactly_its_vehicles_keys() -> None:
    from rallypoint.fleet.acl import access_control
    from rallypoint.fleet.secure_launch import access_plan

    res = load_resolved(config("paper-leaderless"), {})
    plan = access_plan(res, "f", packs={"vehicles-3-4": (3, 4)})
    g = plan.grants()
    pack, v3, v4 = g["vehicles-3-4"], g["vehicle-3"], g["vehicle-4"]
    for what in ("publish", "hear", "tokens"):
        assert set(getattr(pack, what)) == set(getattr(v3, what)) | set(getattr(v4, what))
    assert f"{PREFIX}/vehicle/5/estimate" in pack.hear  # 4's neighbour
    assert f"{PREFIX}/vehicle/1/estimate" in pack.hear  # 3's neighbour
    assert f"{PREFIX}/vehicle/2/estimate" in pack.hear  # 4's neighbour
    assert not any("vehicle/5/" in k or "vehicle/1/" in k for k in pack.publish)
    subjects = [s["id"] for s in access_control(plan)["subjects"]]
    assert "vehicles-3-4" in subjects


def test_a_packed_vehicles_brief_carries_its_packs_certificate() -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    from rallypoint.fleet.assemble import build_briefs
    from rallypoint.fleet.secure_launch import secure_fleet
    from rallypoint.runtime.briefs import RunInfo
    from rallypoint.runtime.tls import credentials_in

    res = load_resolved(config("paper-leaderless"), {})
    secure = secure_fleet(res, "f", ["tcp/127.0.0.1:7447"], False, {"vehicles-3-4": (3, 4)})
    run = RunInfo("f", 5, 0.01, 10, "lockstep", 1.0, {}, has_leader=False)
    _, vehicles, _ = build_briefs(res, run)

    def common_name(i: int) -> str:
        armed = secure.arm(vehicles[i - 1])
        creds = credentials_in(armed.run.zenoh["extra"])
        assert creds is not None
        cert = x509.load_pem_x509_certificate(creds.cert_pem.encode())
        return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)

    assert [common_name(i) for i in (1, 3, 4, 5)] == [
        "vehicle-1",
        "vehicles-3-4",
        "vehicles-3-4",
        "vehicle-5",
    ]


# ---------------------------------------------------------------- logs and ps


def test_logs_finds_a_packed_vehicles_log_in_its_packs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "runs" / "r-1"
    (run / "logs").mkdir(parents=True)
    (run / "logs" / "physics.log").write_text("physics\n")
    (run / "logs" / "vehicles-1-2.log").write_text("pack 1-2\n")
    (run / "logs" / "vehicle-3.log").write_text("v3\n")
    info = {"fleet": "f", "pid": 2**22 + 1, "started": 1.0, "packs": {"vehicles-1-2": [1, 2]}}
    (run / "run.json").write_text(json.dumps(info))
    (run / "summary.json").write_text("{}")
    rec = load_run(run)
    assert list(rec.logs) == ["physics", "vehicles-1-2", "vehicle-3"]
    assert rec.log_name("vehicle-2") == "vehicles-1-2" and rec.log_name("vehicle-3") == "vehicle-3"
    assert rec.log_name("vehicle-9") is None
    runs = str(tmp_path / "runs")
    assert main(["logs", "--runs", runs, "--process", "vehicle-2"]) == 0
    got = capsys.readouterr()
    assert got.out == "pack 1-2\n" and "vehicle-2 runs in process vehicles-1-2" in got.err
    assert main(["logs", "--runs", runs, "--process", "vehicles-1-2"]) == 0
    assert capsys.readouterr().out == "pack 1-2\n"
    assert main(["logs", "--runs", runs, "--process", "vehicle-9"]) == 2
    assert main(["ps", "--runs", runs, "--all", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["packs"] == {"vehicles-1-2": [1, 2]}
    assert main(["ps", "--runs", runs, "--all"]) == 0
    assert "PACKS" in capsys.readouterr().out
