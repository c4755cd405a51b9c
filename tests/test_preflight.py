"""Pre-flight checks (`rallypoint check`, and `up`/`sweep` refusing before they write).

The resource checks are tested against a made-up :class:`Machine`, the CLI against this
one: a 100 000-vehicle fleet is refused before a file is written, a 10 s delay is flagged
against the delay margin, a short run gets a settling warning with the numbers, a busy
port is a FAIL naming it, and ``--force`` lets each through.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rallypoint.cli.common import load_resolved
from rallypoint.cli.main import build_parser
from rallypoint.fleet.machine import Machine, dir_problem, port_problem
from rallypoint.fleet.preflight import FleetPlan, demand, port_checks, preflight, run_dir_check
from rallypoint.report.design_checks import (
    Check,
    delay_checks,
    duration_check,
    failed,
    forced,
    sample_period_check,
)

REPO = Path(__file__).resolve().parents[1]
LEADERLESS = REPO / "configs" / "paper-leaderless.toml"
RING = REPO / "configs" / "ring-20.toml"
TIMEOUT = 300.0
BIG = Machine(mem_available=64 << 30, cores=8.0, nofile=65536, nproc=1 << 20, user_tasks=100)


def run_cli(cwd: Path, *args: str | Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    # This checkout's package, whatever else is installed: an `up` without the pre-flight
    # would really start writing 100 000 briefs.
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "rallypoint.cli.main", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )


def by_name(checks: list[Check] | list[dict[str, Any]], name: str) -> Any:
    for c in checks:
        if (c["name"] if isinstance(c, dict) else c.name) == name:
            return c
    raise AssertionError(f"no check {name!r} in {checks}")


@pytest.fixture(scope="module")
def leaderless() -> Any:
    return load_resolved(str(LEADERLESS), {"timing.clock": "lockstep"})


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A port with a listener on 127.0.0.1 for the test's duration."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield int(sock.getsockname()[1])


# ---------------------------------------------------------------- resources, in process


def test_a_machine_too_small_for_the_fleet_fails_memory_with_the_numbers(leaderless: Any) -> None:
    tiny = Machine(mem_available=100 << 20, cores=1.0, nofile=1024, nproc=4096, user_tasks=10)
    checks = preflight(leaderless, FleetPlan(runs_root=Path("runs")), tiny, quick=True)
    mem = by_name(checks, "memory")
    assert mem.status == "FAIL"
    assert "MemAvailable 100 MiB" in mem.message and "vehicles 130 MiB" in mem.message
    assert mem.data["needed_bytes"] > mem.data["available_bytes"]
    ok = preflight(leaderless, FleetPlan(), BIG, quick=True)
    assert by_name(ok, "memory").status == "ok"
    assert not failed(ok)


def test_limits_on_threads_and_open_files_fail(leaderless: Any) -> None:
    low = Machine(mem_available=64 << 30, cores=8.0, nofile=32, nproc=40, user_tasks=10)
    checks = preflight(leaderless, FleetPlan(), low, quick=True)
    assert by_name(checks, "processes").status == "FAIL"
    assert "RLIMIT_NPROC 40" in by_name(checks, "processes").message
    assert by_name(checks, "open files").status == "FAIL"


@pytest.mark.slow
def test_realtime_cpu_beyond_the_cores_is_a_warning_and_lockstep_is_not() -> None:
    res = load_resolved(str(RING), {"vehicles": 200, "timing.clock": "realtime"})
    one = Machine(mem_available=64 << 30, cores=1.0, nofile=65536, nproc=1 << 20, user_tasks=1)
    cpu = by_name(preflight(res, FleetPlan(), one, quick=True), "cpu")
    assert cpu.status == "warn" and "1 usable" in cpu.message
    assert cpu.data["cpu_cores_needed"] > 1.0
    lock = load_resolved(str(RING), {"vehicles": 200, "timing.clock": "lockstep"})
    assert by_name(preflight(lock, FleetPlan(), one, quick=True), "cpu").status == "ok"


def test_concurrent_fleets_multiply_the_demand(leaderless: Any) -> None:
    one = demand(leaderless, FleetPlan())
    four = demand(leaderless, FleetPlan(concurrent=4))
    assert four.total_memory == 4 * one.total_memory
    assert four.total_processes == 4 * one.total_processes


def test_the_reference_memory_grows_with_n_times_steps() -> None:
    # up configs/ring-20.toml --vehicles 100000: one array of the reference was 1.68 GiB.
    res_small = load_resolved(str(RING), {"timing.clock": "lockstep"})
    per_vehicle = demand(res_small, FleetPlan()).memory["reference"] / res_small.topology.n
    assert per_vehicle * 100_000 / 7 == pytest.approx(1.68 * (1 << 30), rel=0.01)


# ---------------------------------------------------------------- ports and run directory


def test_a_busy_port_fails_naming_it(leaderless: Any, busy_port: int) -> None:
    plan = FleetPlan(listen=(f"tcp/127.0.0.1:{busy_port}",))
    (check,) = port_checks(leaderless, plan)
    assert check.status == "FAIL" and check.name == f"port {busy_port}"
    assert f"127.0.0.1:{busy_port} in use" in check.message
    assert port_problem("127.0.0.1", busy_port) == "in use"


def test_rerun_serve_ports_are_checked(leaderless: Any, busy_port: int) -> None:
    plan = FleetPlan(rerun="serve", web_port=busy_port, grpc_port=busy_port)
    checks = port_checks(leaderless, plan, probe=lambda h, p: "in use" if p == busy_port else None)
    assert [c.status for c in checks] == ["FAIL", "FAIL"]
    assert "Rerun web viewer" in checks[0].message
    no_dash = port_checks(leaderless, FleetPlan(rerun="serve", web_port=busy_port, dashboard=False))
    assert [c.status for c in no_dash] == ["ok"]


def test_run_directory_not_writable_fails(leaderless: Any, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    check = run_dir_check(leaderless, FleetPlan(runs_root=blocker / "runs"))
    assert check.status == "FAIL" and "not a directory" in check.message
    problem, checked, free = dir_problem(tmp_path / "a" / "b")
    assert problem is None and checked == tmp_path and free is not None
    assert not (tmp_path / "a").exists()  # nothing made


def test_force_turns_fails_into_warnings() -> None:
    checks = [Check("memory", "FAIL", "needs 2 GiB"), Check("cpu", "ok", "fine")]
    out = forced(checks)
    assert [c.status for c in out] == ["warn", "ok"]
    assert out[0].message.endswith("(forced)") and not failed(out)


# ---------------------------------------------------------------- the maths checks


def test_a_ten_second_delay_is_flagged_against_the_margin() -> None:
    res = load_resolved(str(LEADERLESS), {"network.delay": "10s"})
    quick = delay_checks(res, quick=True)[0]
    assert quick.status == "warn" and "1000 periods" in quick.message
    full = delay_checks(res, margins={"hold": 41}, policies=("hold",))[0]
    assert full.status == "warn"
    assert "1000 periods" in full.message and "margin 41 periods (410 ms)" in full.message
    small = load_resolved(str(LEADERLESS), {"network.delay": "20ms"})
    assert delay_checks(small, quick=True)[0].status == "ok"


def test_jitter_counts_at_its_worst() -> None:
    res = load_resolved(
        str(LEADERLESS),
        {
            "network.delay": "20ms",
            "network.jitter": "10ms",
            "network.jitter_distribution": "normal",
        },
    )
    check = delay_checks(res, margins={"hold": 41}, policies=("hold",))[0]
    assert check.data["worst_delay_s"] == pytest.approx(0.05)
    assert check.data["delay_periods"] == 5


def test_a_run_too_short_to_settle_is_a_warning_with_the_numbers() -> None:
    short = duration_check(load_resolved(str(LEADERLESS), {"timing.duration": 2.0}))
    assert short.status == "warn" and "timing.duration = 2 s" in short.message
    assert short.data["settling_s"] > 2.0
    assert "τ = 3.08 s" in short.message  # the observer's slowest mode, T_s = 10 ms
    assert duration_check(load_resolved(str(LEADERLESS), {})).status == "ok"  # 40 s


def test_sample_period_close_to_the_limit_is_a_warning() -> None:
    res = load_resolved(str(LEADERLESS), {"timing.sample_period": 0.07})
    check = sample_period_check(res)
    assert check.status == "warn" and "largest stable 76.9" in check.message
    assert sample_period_check(load_resolved(str(LEADERLESS), {})).status == "ok"


# ---------------------------------------------------------------- the command line


def _options(parser: argparse.ArgumentParser, cmd: str) -> set[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return {o for a in action.choices[cmd]._actions for o in a.option_strings}
    raise AssertionError


def test_check_takes_every_flag_of_up() -> None:
    parser = build_parser()
    assert _options(parser, "up") <= _options(parser, "check")
    assert "--force" in _options(parser, "up") and "--force" in _options(parser, "sweep")


@pytest.mark.slow
def test_a_hundred_thousand_vehicles_are_refused_before_anything_is_written(
    tmp_path: Path,
) -> None:
    runs = tmp_path / "runs"
    runs.mkdir()
    run = run_cli(
        tmp_path, "up", RING, "--vehicles", "100000", "--clock", "lockstep", "--runs", runs
    )
    assert run.returncode == 2, run.stderr
    assert list(runs.iterdir()) == [], "up wrote into the runs folder before refusing"
    assert "Traceback" not in run.stderr
    assert "FAIL  memory:" in run.stderr and "MemAvailable" in run.stderr
    assert "pre-flight failed (memory" in run.stderr


def test_check_cli_busy_port_fails_delay_warns_and_force_lets_it_through(
    tmp_path: Path, busy_port: int
) -> None:
    listen = f"tcp/127.0.0.1:{busy_port}"
    args = (
        "check", LEADERLESS, "--clock", "lockstep", "--duration", "2", "--listen", listen,
        "--delay", "10s",
    )  # fmt: skip
    bad = run_cli(tmp_path, *args, "--json")
    assert bad.returncode == 2, bad.stderr
    doc = json.loads(bad.stdout)
    port = by_name(doc["checks"], f"port {busy_port}")
    assert port["status"] == "FAIL" and port["port"] == busy_port
    hold = by_name(doc["checks"], "delay (hold)")
    assert hold["status"] == "warn" and hold["margin_periods"] == 41  # docs/algorithm.md §7
    assert hold["delay_periods"] == 1000 and "beyond the margin" in hold["message"]
    dur = by_name(doc["checks"], "duration")
    assert dur["status"] == "warn" and dur["duration"] == 2.0
    forced_run = run_cli(tmp_path, *args, "--force")
    assert forced_run.returncode == 0, forced_run.stderr
    assert f"warn  port {busy_port}:" in forced_run.stdout and "(forced)" in forced_run.stdout
    assert list(tmp_path.iterdir()) == []  # check writes nothing


def test_up_refuses_a_busy_port_before_writing_and_force_would_run(
    tmp_path: Path, busy_port: int
) -> None:
    runs = tmp_path / "runs"
    listen = f"tcp/127.0.0.1:{busy_port}"
    run = run_cli(
        tmp_path, "up", LEADERLESS, "--clock", "lockstep", "--duration", "1", "--no-dashboard",
        "--listen", listen, "--runs", runs,
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert f"FAIL  port {busy_port}" in run.stderr and not runs.exists()


def test_design_prints_the_same_warnings(tmp_path: Path) -> None:
    run = run_cli(tmp_path, "design", LEADERLESS, "--no-delay-margin", "--sample-period", "0.07")
    assert run.returncode == 0, run.stderr
    assert "rallypoint design: warn  sample period:" in run.stderr


def test_sweep_refuses_before_writing_when_its_runs_folder_cannot_be_made(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rallypoint.cli.main import main

    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "sweep"
    code = main(["sweep", str(LEADERLESS), "--loss", "0", "--delay", "0", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "FAIL  run directory" in err and "not a directory" in err
    assert "pre-flight failed (run directory)" in err


def test_check_reports_the_rerun_sink(leaderless: Any) -> None:
    checks = preflight(leaderless, FleetPlan(rerun="connect"), BIG, quick=True)
    sink = by_name(checks, "rerun sink")
    assert sink.status == "FAIL" and "--rerun connect" in sink.message
    assert by_name(preflight(leaderless, FleetPlan(), BIG, quick=True), "rerun sink").status == "ok"
