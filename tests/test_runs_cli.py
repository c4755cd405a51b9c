"""`rallypoint ps`, `logs` and `command` without --fleet, against a fleet started here.

One lockstep leader-follower fleet with a long duration runs while ``ps`` lists it, ``logs
--process physics`` prints its log, ``logs -f`` follows it and ``command`` (no --fleet)
finds it; the launcher is stopped by pid at the end. With no fleet running each command
says so in one line and exits 1. The run lookup itself is tested on made-up run folders.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rallypoint.fleet.runs import RunLookupError, find_run, list_runs, running_runs

REPO = Path(__file__).resolve().parents[1]
LEADER_FOLLOWER = REPO / "configs" / "paper-leader-follower.toml"
TIMEOUT = 120.0


def _env() -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), env.get("PYTHONPATH", "")])
    return env


def cli(cwd: Path, *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rallypoint.cli.main", *map(str, args)],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )


# ---------------------------------------------------------------- made-up run folders


def _sleeper() -> subprocess.Popen[bytes]:
    # argv names rallypoint: a live pid only counts as a launcher if it is one of ours
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "rallypoint"])


def _fake_run(root: Path, run_id: str, pid: int, *, started: float, done: bool = False) -> Path:
    path = root / run_id
    (path / "logs").mkdir(parents=True)
    (path / "logs" / "physics.log").write_text("physics up\n")
    (path / "logs" / "vehicle-10.log").write_text("v10\n")
    (path / "logs" / "vehicle-2.log").write_text("v2\n")
    info = {"fleet": f"fleet-{run_id}", "connect": [], "pid": pid, "started": started}
    (path / "run.json").write_text(json.dumps(info))
    if done:
        (path / "summary.json").write_text("{}")
    return path


def test_running_means_a_live_launcher_and_no_summary(tmp_path: Path) -> None:
    proc = _sleeper()
    try:
        _fake_run(tmp_path, "a-1", proc.pid, started=1.0)
        _fake_run(tmp_path, "a-2", proc.pid, started=2.0, done=True)
        _fake_run(tmp_path, "b-1", 2**22 + 12345, started=3.0)  # no such pid
        _fake_run(tmp_path, "c-1", os.getpid(), started=4.0)  # alive, but not rallypoint
        assert [r.run_id for r in list_runs(tmp_path)] == ["c-1", "b-1", "a-2", "a-1"]
        assert [r.run_id for r in running_runs(tmp_path)] == ["a-1"]
        assert find_run(tmp_path, running=True).run_id == "a-1"
        assert find_run(tmp_path).run_id == "c-1"  # the newest, running or not
        assert find_run(tmp_path, "b").run_id == "b-1"
        assert find_run(tmp_path, "fleet-a-2").run_id == "a-2"
        with pytest.raises(RunLookupError, match="matches 2 runs"):
            find_run(tmp_path, "a-")
        with pytest.raises(RunLookupError, match="no run 'zz'"):
            find_run(tmp_path, "zz")
        assert list(find_run(tmp_path, "a-1").logs) == ["physics", "vehicle-2", "vehicle-10"]
    finally:
        proc.kill()
        proc.wait()
    assert running_runs(tmp_path) == []


def test_logs_of_a_finished_run_and_bad_names(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    _fake_run(runs, "r-1", 2**22 + 12345, started=1.0, done=True)
    one = cli(tmp_path, "logs", "--process", "vehicle-2")
    assert one.returncode == 0 and one.stdout == "v2\n", one.stderr
    every = cli(tmp_path, "logs", "r-")
    assert every.returncode == 0 and "==> physics" in every.stdout and "v10" in every.stdout
    follow = cli(tmp_path, "logs", "-f", "-p", "physics")  # the run is over: prints, ends
    assert follow.returncode == 0 and follow.stdout == "physics up\n", follow.stderr
    bad = cli(tmp_path, "logs", "--process", "vehicle-99")
    assert bad.returncode == 2 and "--process" in bad.stderr and "Traceback" not in bad.stderr
    assert cli(tmp_path, "logs", "nope").returncode == 2


# ---------------------------------------------------------------- a real fleet


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, subprocess.Popen[str]]]:
    """A lockstep leader-follower fleet with a long duration; stopped by pid at the end."""
    cwd = tmp_path_factory.mktemp("ps")
    for cmd in (("ps",), ("logs",), ("command", "--rally-point", "1")):
        idle = cli(cwd, *cmd)
        assert idle.returncode == 1, (cmd, idle.stderr)
        assert len(idle.stderr.strip().splitlines()) == 1 and "no run" in idle.stderr
    # Its output goes to a file, not a pipe: a pipe nobody reads could fill up and block the
    # launcher, and one left open after the module is a ResourceWarning in a later test.
    with (cwd / "up.out").open("w") as out:  # the child keeps its own copy
        proc = subprocess.Popen(
            [sys.executable, "-m", "rallypoint.cli.main", "up", str(LEADER_FOLLOWER),
             "--clock", "lockstep", "--duration", "1200", "--no-dashboard", "--quiet"],
            cwd=cwd, env=_env(), stdout=out, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + TIMEOUT
        log = None
        while time.monotonic() < deadline and proc.poll() is None:
            # spawned once the leader's log exists (the processes write only when they stop)
            found = list((cwd / "runs").glob("*/logs/leader.log"))
            if found:
                log = found[0]
                break
            time.sleep(0.2)
        assert log is not None, f"the fleet did not start: {proc.poll()}"
        yield cwd, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)  # the launcher stops its children by pid
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_ps_logs_and_command_find_the_running_fleet(
    fleet: tuple[Path, subprocess.Popen[str]],
) -> None:
    cwd, proc = fleet
    (run_dir,) = (cwd / "runs").iterdir()
    ps = cli(cwd, "ps", "--json")
    assert ps.returncode == 0, ps.stderr
    (row,) = json.loads(ps.stdout)
    assert row["run_id"] == run_dir.name and row["pid"] == proc.pid and row["running"]
    assert row["scenario"] == "paper-leader-follower" and row["clock"] == "lockstep"
    assert row["processes"] >= 2 and row["processes_alive"] >= 1
    table = cli(cwd, "ps")
    assert table.returncode == 0 and run_dir.name in table.stdout and str(proc.pid) in table.stdout

    logs = cli(cwd, "logs", "--process", "physics")
    assert logs.returncode == 0, logs.stderr
    assert (run_dir / "logs" / "physics.log").read_text().startswith(logs.stdout)

    # a loaded machine can take long to bring the leader up: the command waits for it
    command = cli(cwd, "command", "--rally-point", "3", "--timeout", "90")
    assert command.returncode == 0, (command.stderr, cli(cwd, "ps", "--all").stdout)
    assert f"fleet {row['fleet']} (run {run_dir.name})" in command.stderr
    assert "set to 3" in command.stdout
    by_prefix = cli(
        cwd, "command", "--fleet", run_dir.name[:25], "--rally-point", "4", "--timeout", "90"
    )
    assert by_prefix.returncode == 0, by_prefix.stderr

    follow = subprocess.Popen(
        [sys.executable, "-m", "rallypoint.cli.main", "logs", "-f", "-p", "physics"],
        cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(2.0)
        assert follow.poll() is None, "logs -f ended while the run was still going"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        out, _err = follow.communicate(timeout=30)
    finally:
        if follow.poll() is None:
            follow.kill()
            follow.wait()
        for pipe in (follow.stdout, follow.stderr):  # closed already after communicate()
            if pipe is not None:
                pipe.close()
    # The physics writes its last words when it stops: -f printed them, then ended.
    assert follow.returncode == 0 and "stopped" in out, out
    after = cli(cwd, "ps")
    assert after.returncode == 1 and "no running fleet" in after.stderr
    logs = cli(cwd, "logs", "--process", "physics")
    assert logs.returncode == 0 and logs.stdout == (run_dir / "logs" / "physics.log").read_text()
    assert logs.stdout
