"""Run `rallypoint up` as a real subprocess and read back what it wrote (test helper)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rallypoint.report.verdict import HOST_MISS_LIMIT

REPO = Path(__file__).resolve().parents[1]


@dataclass
class FleetRun:
    """One finished `up` run."""

    code: int
    stdout: str
    stderr: str
    run_dir: Path
    summary: dict[str, Any]

    def truth(self) -> dict[str, np.ndarray]:
        """truth.npz as arrays (k, x, v, d)."""
        with np.load(self.run_dir / "truth.npz") as data:
            return {k: data[k] for k in data.files}


def config(name: str) -> str:
    """Path of a shipped scenario (or ``name`` itself if it is a .toml path)."""
    if name.endswith(".toml"):
        return name
    return str(REPO / "configs" / f"{name}.toml")


def scenario_with(tmp: Path, base: str, extra: str) -> str:
    """A copy of a shipped scenario with TOML text appended (new sections only)."""
    path = tmp / f"{base}-custom.toml"
    path.write_text(Path(config(base)).read_text() + "\n" + extra + "\n")
    return str(path)


def _run_dir(runs: Path) -> Path:
    dirs = [d for d in runs.iterdir() if d.is_dir()]
    assert len(dirs) == 1, f"expected one run dir in {runs}, found {dirs}"
    return dirs[0]


def up_argv(runs: Path, scenario: str, *args: str) -> list[str]:
    """The `rallypoint up SCENARIO --runs RUNS --quiet ARGS...` command line."""
    cli = [sys.executable, "-m", "rallypoint.cli.main"]
    return [*cli, "up", config(scenario), "--runs", str(runs), "--quiet", *args]


def up(tmp: Path, scenario: str, *args: str, timeout: float = 240.0) -> FleetRun:
    """Run `up` to completion and read back what it wrote."""
    tmp.mkdir(parents=True, exist_ok=True)
    runs = tmp / "runs"
    cmd = up_argv(runs, scenario, *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp)
    run_dir = _run_dir(runs)
    summary = json.loads((run_dir / "summary.json").read_text())
    return FleetRun(proc.returncode, proc.stdout, proc.stderr, run_dir, summary)


def up_on_a_host_that_keeps_up(
    tmp: Path, scenario: str, *args: str, max_miss_rate: float, attempts: int = 2
) -> FleetRun:
    """Run a realtime fleet; retry, then skip, if the host could not keep its deadlines.

    A realtime run's verdict is about the controller only when the processes got the CPU
    they needed: on an overloaded host, steps are skipped or use stale neighbour estimates
    (counted as deadline misses) and the stop point moves for reasons outside rallypoint.
    Above ``max_miss_rate`` the run is repeated in a fresh folder; if every attempt is over
    it, the test is skipped naming the measured rates, never passed.
    """
    reasons: list[str] = []
    for attempt in range(attempts):
        run = up(tmp / f"attempt-{attempt + 1}", scenario, *args)
        rate = float(run.summary.get("deadline_miss_rate") or 0.0)
        print(f"attempt {attempt + 1}: {rate:.2%} of the steps missed their deadline")
        if run.summary.get("verdict") == "host overloaded":
            reasons.append(str(run.summary.get("verdict_reason")))
        elif rate > max_miss_rate:
            # A slow host is no excuse for a crash: only a run that stayed whole is the host's.
            assert run.summary.get("died") == [], (run.summary.get("died"), run.stderr)
            reasons.append(f"the fleet missed {rate:.1%} of its steps (> {max_miss_rate:.1%})")
        else:
            return run
        print(f"attempt {attempt + 1}: {reasons[-1]}")
    pytest.skip("; ".join(reasons))


def _miss_rate(summary: dict[str, Any]) -> str:
    rate = float(summary.get("deadline_miss_rate") or 0.0)
    return f"the fleet missed {rate:.1%} of its steps"


def skip_if_host_overloaded(summary: dict[str, Any]) -> None:
    """Skip (never pass) a realtime test whose run's verdict is the host's, not rallypoint's
    (the reason names the miss rate)."""
    if summary.get("verdict") == "host overloaded":
        pytest.skip(f"{summary.get('verdict_reason')} ({_miss_rate(summary)})")


def skip_if_host_missed(summary: dict[str, Any], max_miss_rate: float) -> None:
    """Skip (never pass) a realtime test whose run missed more than ``max_miss_rate`` of its
    steps: what it did is the host's, whatever its verdict (the reason names the rate)."""
    rate = float(summary.get("deadline_miss_rate") or 0.0)
    if rate > max_miss_rate:
        pytest.skip(f"{_miss_rate(summary)} (> {max_miss_rate:.1%})")


def the_fault(summary: dict[str, Any], process: str) -> dict[str, Any]:
    """The one fault a realtime test injected into ``process``, from summary.json.

    A loaded host can starve an untouched process past its Zenoh lease, and the launcher
    then reports it too (hung, respawned or left behind). Such a run cannot show what the
    test is about: the test is skipped naming the extra faults, never passed. Any other
    extra fault fails the test, listed in full: one on a host that kept time, a death, and
    any further fault of ``process`` itself (a respawn that hangs is the test's business).
    """
    faults: list[dict[str, Any]] = summary["faults"]
    mine = next((f for f in faults if f["process"] == process), None)
    assert mine is not None, f"no fault on {process}: {faults}"
    extra = [f for f in faults if f is not mine]
    if extra:
        rate = float(summary.get("deadline_miss_rate") or 0.0)
        struggled = rate > HOST_MISS_LIMIT
        starved = all(
            f["process"] != process
            and (
                "host overloaded" in f["what"]
                or (struggled and f["what"].startswith(("hung", "liveliness lost")))
            )
            for f in extra
        )
        listed = "; ".join(f"{f['process']} {f['what']}: {f['action']}" for f in extra)
        if starved:
            misses = f"{rate * 100:.1f} % deadline misses"
            pytest.skip(f"the host starved other processes ({misses}): {listed}")
        raise AssertionError(f"faults beyond the one on {process}: {listed}")
    return mine


def wait_for_file(path_glob: Path, pattern: str, timeout: float) -> Path:
    """Wait until a file matching pattern exists under path_glob."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = list(path_glob.glob(pattern)) if path_glob.exists() else []
        if found:
            return found[0]
        time.sleep(0.1)
    raise TimeoutError(f"{pattern} did not appear under {path_glob} within {timeout} s")


def pid_alive(pid: int) -> bool:
    """True if pid is a live (non-zombie) process."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def assert_no_children_left(summary: dict[str, Any]) -> None:
    """Every process the launcher started is gone (checked by pid)."""
    pids = summary["pids"]
    assert pids, "the launcher recorded no child pids"
    alive = {name: pid for name, pid in pids.items() if pid_alive(int(pid))}
    assert not alive, f"processes left behind: {alive}"


def interrupt(proc: subprocess.Popen[str]) -> None:
    """Ctrl-C the launcher (SIGINT to its pid only)."""
    proc.send_signal(signal.SIGINT)
