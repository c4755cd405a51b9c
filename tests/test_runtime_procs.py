"""Child-process helpers: logs, escalating stop by pid, liveness checks, cleanup."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rallypoint.fleet.procs import ChildProcesses, alive_pids, spawn, stop_all

pytestmark = pytest.mark.timeout(60)

IGNORE_INT = """
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("ready", flush=True)
time.sleep(120)
"""

IGNORE_INT_TERM = """
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("ready", flush=True)
time.sleep(120)
"""

POLITE = """
import time
try:
    print("ready", flush=True)
    time.sleep(120)
except KeyboardInterrupt:
    print("bye", flush=True)
    raise SystemExit(3)
"""


def wait_ready(log: Path, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and "ready" in log.read_text():
            return
        time.sleep(0.01)
    raise AssertionError(
        f"child never became ready; log: {log.read_text() if log.exists() else ''}"
    )


def assert_gone(pid: int) -> None:
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_spawn_logs_stdout_and_stderr(tmp_path: Path) -> None:
    log = tmp_path / "logs" / "child.log"
    code = "import sys; print('to-out', flush=True); print('to-err', file=sys.stderr)"
    proc = spawn([sys.executable, "-c", code], log, env={"RALLYPOINT_TEST": "1"})
    assert proc.wait(timeout=20) == 0
    text = log.read_text()
    assert "to-out" in text and "to-err" in text
    env_log = tmp_path / "env.log"
    code = "import os; print(os.environ['RALLYPOINT_TEST'], 'PATH' in os.environ)"
    assert spawn([sys.executable, "-c", code], env_log, env={"RALLYPOINT_TEST": "x7"}).wait(20) == 0
    assert env_log.read_text().split() == ["x7", "True"]  # added to, not replacing, the env


def test_spawn_missing_program_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no-such-rallypoint-binary"):
        spawn(["no-such-rallypoint-binary"], tmp_path / "x.log")
    with pytest.raises(ValueError, match="argv is empty"):
        spawn([], tmp_path / "x.log")


def test_stop_all_escalates_per_pid(tmp_path: Path) -> None:
    scripts = {"polite": POLITE, "ignore_int": IGNORE_INT, "ignore_both": IGNORE_INT_TERM}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for name, code in scripts.items():
        procs[name] = spawn([sys.executable, "-c", code], tmp_path / f"{name}.log")
    for name in scripts:
        wait_ready(tmp_path / f"{name}.log")
    t0 = time.monotonic()
    codes = stop_all(procs.values(), grace_s=0.5)
    elapsed = time.monotonic() - t0
    assert codes == {
        procs["polite"].pid: 3,  # handled SIGINT itself
        procs["ignore_int"].pid: -signal.SIGTERM,
        procs["ignore_both"].pid: -signal.SIGKILL,
    }
    assert "bye" in (tmp_path / "polite.log").read_text()
    assert 1.0 <= elapsed < 5.0  # two grace periods, then the kill
    pids = [p.pid for p in procs.values()]
    assert alive_pids(pids) == set()
    for pid in pids:
        assert_gone(pid)
    assert stop_all(procs.values(), grace_s=0.1) == codes  # idempotent, no signals sent


def test_child_processes_cleans_up_on_exception(tmp_path: Path) -> None:
    kids = ChildProcesses(grace_s=0.3)
    with pytest.raises(RuntimeError, match="launcher failed"), kids:
        kids.spawn([sys.executable, "-c", IGNORE_INT], tmp_path / "a.log")
        kids.spawn([sys.executable, "-c", POLITE], tmp_path / "b.log")
        wait_ready(tmp_path / "a.log")
        wait_ready(tmp_path / "b.log")
        assert alive_pids(kids.pids) == set(kids.pids)
        raise RuntimeError("launcher failed")
    assert kids.running() == []
    assert kids.exit_codes == {kids.pids[0]: -signal.SIGTERM, kids.pids[1]: 3}
    for pid in kids.pids:
        assert_gone(pid)


def test_alive_pids_counts_zombies_as_dead(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 20
    # Not reaped yet (no poll/wait): it lingers as a zombie, which must count as dead.
    while proc.pid in alive_pids([proc.pid]) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert alive_pids([proc.pid]) == set()
    assert Path(f"/proc/{proc.pid}").exists()  # still a zombie entry until reaped
    assert proc.wait(timeout=5) == 0
    assert alive_pids([os.getpid()]) == {os.getpid()}


SLOW_EXIT = """
import sys, time
from rallypoint.fleet.programs import exit_as_decided
exit_as_decided(int(sys.argv[1]))
print("decided", flush=True)
time.sleep(30)  # an interpreter exit that outlasts the launcher's grace
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_after_the_exit_is_decided_exits_with_that_code(sig: int) -> None:
    # Before: the launcher's SIGINT during a slow exit raised KeyboardInterrupt in it, and
    # the same lockstep run reported 0 one time and -2 the next.
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW_EXIT, "3"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "decided\n"
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 3
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
