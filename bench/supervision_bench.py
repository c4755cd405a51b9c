"""Supervision benchmarks (issue 11, "what it must show"), with real `rallypoint up` processes:

    PYTHONPATH=src .venv/bin/python bench/supervision_bench.py [--quick] [--runs N] [--out PATH]
        [--sections detect,restart,continue,hang,physics,launcher,lockstep]
        [--merge A.json B.json ...]

1. detection latency of a SIGKILLed vehicle (vehicle 3, ~10 simulated s in), realtime
   paper-leaderless and ring-10, ``fail`` policy: ``faults[0].detected_monotonic`` minus the
   bench's ``time.monotonic()`` just after ``os.kill``; exit code, ``died``, and whether every
   pid in the summary is gone within 2 s of ``up`` exiting;
2. restart: the same kill with ``--supervise restart``: kill → ``rejoined_at_s``, and whether the
   fleet converged by the end (``converged``, ``verdict``, ``verdict_reason``);
2b. continue: the same kill with ``--supervise continue``: the step the physics dropped it
   from, whether the four (nine) survivors converged, and their stop point against
   ``predicted_agreement_after_loss`` (``--continue-runs``, section name ``continue``);
3. SIGSTOP of a vehicle for 3 s (realtime, default 1 s lease): SIGSTOP → detection;
4. SIGKILL of the physics: kill → ``up``'s exit;
5. lockstep never stalls: paper-leaderless lockstep, 5 s, under a 2-process CPU hog, each run
   with ``RALLYPOINT_TEST_DROP_PUTS=0.01`` and one vehicle SIGSTOPped for 3 s ~1 s after the
   start; stalls, truth rows against ``simulate_sampled``, missing rows, wall time, re-sends;
6. SIGKILL of the launcher (``up``) at five moments from its first spawn to the running fleet
   (``LAUNCHER_MOMENTS``): kill → every child gone (children found by pid, and by the
   ``RALLYPOINT_LAUNCHER_PID`` in their environment), and whether any is left after 2 s.
   (Section 5 runs last, under its hog: the order is detect, restart, hang, physics,
   launcher, lockstep.)

Realtime sections use ``--time-scale`` (recorded per section) so that "10 simulated s in" is a
few wall seconds. Every pid is signalled by number, never by name. The bench measures and
reports; it never fails on a slow host (a run that did not go as expected is recorded, with
its reason, in ``ok``/``problems``). Wall-clock numbers depend on the host: every run records
``os.getloadavg()`` before and after.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rallypoint.cli.main"]
PAPER = str(REPO / "configs" / "paper-leaderless.toml")
RING = str(REPO / "configs" / "ring-20.toml")

#: (label, config, extra up arguments) of the two realtime fleets
FLEETS: dict[str, tuple[str, list[str]]] = {
    "paper-leaderless": (PAPER, []),
    "ring-10": (RING, ["--vehicles", "10"]),
}


#: how long a run's start-up may take (imports, design, every process ready): on the shared
#: 2-core host at load 40-130 the start line came 80-160 s after the Popen
START_TIMEOUT = 300.0


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def pid_alive(pid: int) -> bool:
    """True if pid is a live (non-zombie) process."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def left_after(pids: list[int], timeout: float) -> list[int]:
    """Wait up to ``timeout`` for every pid to be gone; the ones still alive."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = [p for p in pids if pid_alive(p)]
        if not alive:
            return []
        time.sleep(0.02)
    return [p for p in pids if pid_alive(p)]


class Up:
    """One background ``up``; stopped by pid and reaped by :meth:`close`."""

    def __init__(self, tmp: Path, scenario: str, args: list[str], env: dict[str, str]) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.runs = tmp / "runs"
        self.err_path = tmp / "up.stderr"
        self._err = self.err_path.open("w")
        self._out = (tmp / "up.stdout").open("w")
        cmd = [*CLI, "up", scenario, "--runs", str(self.runs), *args]
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=self._err, cwd=tmp, env=env)
        self.exited_mono: float | None = None

    def text(self) -> str:
        return self.err_path.read_text()

    def wait_line(self, pattern: str, timeout: float) -> bool:
        rx = re.compile(pattern, re.M)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if rx.search(self.text()):
                return True
            if self.proc.poll() is not None:
                return bool(rx.search(self.text()))
            time.sleep(0.01)
        return False

    def pid(self, name: str) -> int | None:
        pids = re.findall(rf"started {name} \(pid (\d+)\)", self.text())
        return int(pids[-1]) if pids else None

    def wait_exit(self, timeout: float) -> int | None:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self.exited_mono = time.monotonic()
        return code

    def summary(self) -> tuple[Path | None, dict[str, Any] | None]:
        dirs = [d for d in self.runs.iterdir() if d.is_dir()] if self.runs.exists() else []
        if len(dirs) != 1 or not (dirs[0] / "summary.json").exists():
            return None, None
        return dirs[0], json.loads((dirs[0] / "summary.json").read_text())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()
        self._out.close()


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    src = str(REPO / "src")
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra or {})
    return env


def stats(xs: list[float]) -> dict[str, Any]:
    xs = [x for x in xs if x is not None]
    if not xs:
        return {"n": 0}
    return {
        "n": len(xs),
        "p50": statistics.median(xs),
        "min": min(xs),
        "max": max(xs),
        "mean": statistics.fmean(xs),
    }


def fault0(s: dict[str, Any] | None) -> dict[str, Any] | None:
    if not s or not s.get("faults"):
        return None
    return s["faults"][0]


def base_record(up: Up, code: int | None, s: dict[str, Any] | None, l0: list[float]) -> dict:
    rec: dict[str, Any] = {
        "cmd": " ".join(up.cmd[2:]),
        "exit_code": code,
        "timed_out": code is None,
        "load_before": l0,
        "load_after": load(),
    }
    if s is not None:
        rec.update(
            died=s.get("died"),
            verdict=s.get("verdict"),
            verdict_reason=s.get("verdict_reason"),
            converged=s.get("converged"),
            failure_is_host=s.get("failure_is_host"),
            launcher_worst_stall_s=s.get("launcher_worst_stall_s"),
            deadline_miss_rate=s.get("deadline_miss_rate"),
            steps_seen=s.get("steps_seen"),
            steps_expected=s.get("steps_expected"),
            exit_codes=s.get("exit_codes"),
            faults=s.get("faults"),
        )
    else:
        rec["problem"] = "no summary.json"
    return rec


def gone_check(up: Up, s: dict[str, Any] | None, rec: dict[str, Any]) -> None:
    """Every pid in the summary gone within 2 s of up's exit (measured from the exit)."""
    if s is None or up.exited_mono is None:
        rec["left_after_2s"] = None
        return
    pids = [int(p) for p in (s.get("pids") or {}).values()]
    remaining = 2.0 - (time.monotonic() - up.exited_mono)
    rec["left_after_2s"] = left_after(pids, max(remaining, 0.0))
    rec["none_left_after_2s"] = rec["left_after_2s"] == []


class VictimGoneError(Exception):
    """The process to signal had already exited (the run ended before the fault)."""


def signal_pid(pid: int | None, sig: signal.Signals) -> None:
    if pid is None:
        raise VictimGoneError("not started")
    try:
        os.kill(pid, sig)
    except ProcessLookupError as exc:
        raise VictimGoneError(f"pid {pid} gone before {sig.name}") from exc


def sleep_until(t: float) -> None:
    while (d := t - time.monotonic()) > 0:
        time.sleep(min(d, 0.01))


# --- 1 and 2: SIGKILL vehicle 3 -----------------------------------------------------------


def kill_vehicle(
    tmp: Path, fleet: str, policy: str, duration: float, time_scale: float, kill_sim_s: float
) -> dict[str, Any]:
    scenario, extra = FLEETS[fleet]
    args = [*extra, "--no-dashboard", "--duration", str(duration)]
    args += ["--time-scale", str(time_scale), "--supervise", policy]
    l0 = load()
    up = Up(tmp, scenario, args, child_env())
    rec: dict[str, Any] = {"fleet": fleet, "policy": policy}
    try:
        if not up.wait_line(r"processes ready after .*: start$", START_TIMEOUT):
            rec["problem"] = "never started"
            code = up.wait_exit(30)
            _, s = up.summary()
            rec.update(base_record(up, code, s, l0))
            return rec
        t_start_seen = time.monotonic()
        sleep_until(t_start_seen + kill_sim_s / time_scale)
        victim = up.pid("vehicle-3")
        t_before = time.monotonic()
        signal_pid(victim, signal.SIGKILL)
        t_kill = time.monotonic()
        timeout = duration / time_scale + 90
        if policy == "restart":
            up.wait_line(r"vehicle-3 rejoined at", 60)
            rec["new_pid_differs"] = up.pid("vehicle-3") != victim
        code = up.wait_exit(timeout)
        _, s = up.summary()
        rec.update(base_record(up, code, s, l0))
        gone_check(up, s, rec)
        ev = fault0(s)
        rec["kill_call_s"] = t_kill - t_before
        if ev is not None:
            rec["detected_by"] = ev["detected_by"]
            rec["what"] = ev["what"]
            rec["action"] = ev["action"]
            rec["sim_time_s"] = ev.get("sim_time_s")
            rec["detection_latency_s"] = ev["detected_monotonic"] - t_kill
            rec["detection_latency_from_before_kill_s"] = ev["detected_monotonic"] - t_before
            epoch = ev["detected_monotonic"] - ev["detected_at_s"]
            rec["kill_at_s"] = t_kill - epoch
            rec["detected_at_s"] = ev["detected_at_s"]
            rec["rejoined_at_s"] = ev.get("rejoined_at_s")
            if ev.get("rejoined_at_s") is not None:
                rec["kill_to_rejoin_s"] = ev["rejoined_at_s"] - rec["kill_at_s"]
                rec["detect_to_rejoin_s"] = ev["rejoined_at_s"] - ev["detected_at_s"]
        problems = []
        if s is None:
            problems.append("no summary")
        elif policy == "fail":
            if code != 1:
                problems.append(f"exit code {code}, expected 1")
            if not any(str(d).startswith("vehicle-3 ") for d in s.get("died") or []):
                problems.append(f"died does not name vehicle-3: {s.get('died')}")
            if rec.get("none_left_after_2s") is not True:
                problems.append(f"left after 2 s: {rec.get('left_after_2s')}")
        elif policy == "continue":
            rec["lost_vehicles"] = s.get("lost_vehicles")
            rec["survivors"] = s.get("survivors")
            rec["reached_agreement"] = s.get("reached_agreement")
            rec["predicted_agreement_after_loss"] = s.get("predicted_agreement_after_loss")
            if list(s.get("lost_vehicles") or {}) != ["3"]:
                problems.append(f"vehicle 3 not dropped: {s.get('lost_vehicles')}")
            if not s.get("converged"):
                problems.append(f"not converged: {s.get('verdict')}: {s.get('verdict_reason')}")
            if rec.get("none_left_after_2s") is not True:
                problems.append(f"left after 2 s: {rec.get('left_after_2s')}")
        else:
            if ev is None or ev.get("rejoined_at_s") is None:
                problems.append("vehicle-3 did not rejoin")
            if not s.get("converged"):
                problems.append(f"not converged: {s.get('verdict')}: {s.get('verdict_reason')}")
            if rec.get("none_left_after_2s") is not True:
                problems.append(f"left after 2 s: {rec.get('left_after_2s')}")
        rec["problems"] = problems
        rec["ok"] = not problems
        return rec
    finally:
        up.close()


# --- 3: SIGSTOP a vehicle for 3 s ---------------------------------------------------------


def stop_vehicle(tmp: Path, time_scale: float, stop_sim_s: float) -> dict[str, Any]:
    args = ["--no-dashboard", "--duration", "60", "--time-scale", str(time_scale)]
    l0 = load()
    up = Up(tmp, PAPER, args, child_env())
    rec: dict[str, Any] = {"fleet": "paper-leaderless"}
    try:
        if not up.wait_line(r"processes ready after .*: start$", START_TIMEOUT):
            code = up.wait_exit(30)
            _, s = up.summary()
            rec.update(base_record(up, code, s, l0), problems=["never started"], ok=False)
            return rec
        sleep_until(time.monotonic() + stop_sim_s / time_scale)
        victim = up.pid("vehicle-3")
        signal_pid(victim, signal.SIGSTOP)
        t_stop = time.monotonic()
        seen = up.wait_line(r"vehicle-3 hung", 3.0)
        t_seen = time.monotonic()
        sleep_until(t_stop + 3.0)
        with contextlib.suppress(ProcessLookupError):  # the launcher may have killed it
            os.kill(victim, signal.SIGCONT)
        t_cont = time.monotonic()
        code = up.wait_exit(120)
        run_dir, s = up.summary()
        rec.update(base_record(up, code, s, l0))
        gone_check(up, s, rec)
        ev = fault0(s)
        rec["line_seen_while_stopped"] = seen
        rec["stopped_for_s"] = t_cont - t_stop
        if ev is not None and s is not None and run_dir is not None:
            rec["detected_by"], rec["what"] = ev["detected_by"], ev["what"]
            rec["stop_to_detection_s"] = ev["detected_monotonic"] - t_stop
            rec["detected_while_stopped"] = ev["detected_monotonic"] <= t_cont
            rec["stop_to_line_seen_s"] = t_seen - t_stop if seen else None
            # the bound: the run's Zenoh lease + one sample period (in wall seconds)
            scn = tomllib.loads((run_dir / "config.toml").read_text())
            lease = float(scn.get("zenoh", {}).get("lease", 1.0))
            period = float(s["sample_period"]) / float(s.get("time_scale") or 1.0)
            rec["lease_s"], rec["wall_period_s"] = lease, period
            rec["within_lease_plus_period"] = rec["stop_to_detection_s"] <= lease + period
            rec["beyond_lease_s"] = rec["stop_to_detection_s"] - lease
        problems = []
        if ev is None or not str(ev.get("what", "")).startswith("hung"):
            problems.append(f"no hang event: {ev}")
        if code != 1:
            problems.append(f"exit code {code}, expected 1")
        if rec.get("none_left_after_2s") is not True:
            problems.append(f"left after 2 s: {rec.get('left_after_2s')}")
        rec["problems"], rec["ok"] = problems, not problems
        return rec
    finally:
        up.close()


# --- 4: SIGKILL the physics ---------------------------------------------------------------


def kill_physics(tmp: Path, time_scale: float, kill_sim_s: float) -> dict[str, Any]:
    args = ["--no-dashboard", "--duration", "60", "--time-scale", str(time_scale)]
    l0 = load()
    up = Up(tmp, PAPER, args, child_env())
    rec: dict[str, Any] = {"fleet": "paper-leaderless"}
    try:
        if not up.wait_line(r"processes ready after .*: start$", START_TIMEOUT):
            code = up.wait_exit(30)
            _, s = up.summary()
            rec.update(base_record(up, code, s, l0), problems=["never started"], ok=False)
            return rec
        sleep_until(time.monotonic() + kill_sim_s / time_scale)
        victim = up.pid("physics")
        children = [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", up.text())]
        signal_pid(victim, signal.SIGKILL)
        t_kill = time.monotonic()
        # when the last child was gone (up's own exit comes after its summary and report)
        left = left_after(children, 120.0)
        t_children = time.monotonic()
        code = up.wait_exit(120)
        rec["kill_to_children_gone_s"] = t_children - t_kill if not left else None
        rec["kill_to_exit_s"] = (up.exited_mono - t_kill) if up.exited_mono else None
        _, s = up.summary()
        rec.update(base_record(up, code, s, l0))
        gone_check(up, s, rec)
        ev = fault0(s)
        if ev is not None:
            rec["detected_by"], rec["what"] = ev["detected_by"], ev["what"]
            rec["detection_latency_s"] = ev["detected_monotonic"] - t_kill
        problems = []
        if code != 1:
            problems.append(f"exit code {code}, expected 1")
        if not s or not any(str(d).startswith("physics ") for d in s.get("died") or []):
            problems.append(f"died does not name physics: {s and s.get('died')}")
        if rec.get("none_left_after_2s") is not True:
            problems.append(f"left after 2 s: {rec.get('left_after_2s')}")
        rec["problems"], rec["ok"] = problems, not problems
        return rec
    finally:
        up.close()


# --- 6: SIGKILL the launcher at a given moment --------------------------------------------

#: when the launcher is killed: (label, status line to wait for, seconds after it)
LAUNCHER_MOMENTS: list[tuple[str, str, float]] = [
    ("first-spawn", r"started \S+ \(pid \d+\)", 0.0),  # its first child is importing
    ("all-spawned", r"started vehicle-5 \(pid \d+\)", 0.0),  # start-up, nobody ready yet
    ("mid-start-up", r"started vehicle-5 \(pid \d+\)", 1.0),  # some ready, some not
    ("at-start", r"processes ready after .*: start$", 0.0),  # the epoch just published
    ("running", r"processes ready after .*: start$", 3.0),
]


def launcher_children(launcher_pid: int) -> list[int]:
    """Every live process whose environment names ``launcher_pid`` as its launcher
    (``RALLYPOINT_LAUNCHER_PID``): also one forked before its ``started`` line was written,
    and one already re-parented after the launcher's death."""
    needle = f"RALLYPOINT_LAUNCHER_PID={launcher_pid}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0") and pid_alive(int(d.name)):
            found.append(int(d.name))
    return found


def kill_launcher(tmp: Path, moment: str) -> dict[str, Any]:
    """SIGKILL ``up`` (no clean-up code of it runs) at ``moment``; kill → every child gone."""
    _, pattern, after_s = next(m for m in LAUNCHER_MOMENTS if m[0] == moment)
    args = ["--no-dashboard", "--duration", "60"]
    l0 = load()
    up = Up(tmp, PAPER, args, child_env())
    rec: dict[str, Any] = {"fleet": "paper-leaderless", "moment": moment, "after_s": after_s}
    try:
        if not up.wait_line(pattern, START_TIMEOUT):
            rec.update(problems=[f"no line /{pattern}/"], ok=False, load_after=load())
            return rec
        sleep_until(time.monotonic() + after_s)
        children = launcher_children(up.proc.pid)
        rec["children_at_kill"] = len(children)
        rec["started_lines_at_kill"] = len(re.findall(r"started \S+ \(pid", up.text()))
        signal_pid(up.proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        rec["exit_code"] = up.wait_exit(10)
        # children forked but not yet listed at the kill are found by their environment too;
        # the 2 s are counted from the kill
        found = sorted(set(children) | set(launcher_children(up.proc.pid)))
        left2 = left_after(found, max(t_kill + 2.0 - time.monotonic(), 0.0))
        rec["left_after_2s"] = left2
        rec["none_left_after_2s"] = left2 == []
        left = left_after(left2, 60.0)
        rec["kill_to_children_gone_s"] = time.monotonic() - t_kill if not left else None
        for pid in left:  # not ours to leave behind: by pid
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        rec["load_before"], rec["load_after"] = l0, load()
        rec["problems"] = [] if left2 == [] else [f"left after 2 s: {left2}"]
        rec["ok"] = not rec["problems"]
        return rec
    finally:
        up.close()


# --- 5: lockstep under a CPU hog, dropped puts and a stopped vehicle ----------------------


def lockstep_reference(duration: float) -> Any:
    sys.path.insert(0, str(REPO / "src"))
    from rallypoint.model.reference import simulate_sampled
    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve

    res = resolve(load_scenario(PAPER, {"timing.duration": duration}))
    sim = simulate_sampled(
        res.law, res.topology, res.initial, duration, profile=res.profile, record_every=1
    )
    return sim.trajectory


def lockstep_run(
    tmp: Path, duration: float, drop: float, stop_s: float, ref: Any, victim_name: str
) -> dict[str, Any]:
    import numpy as np

    args = ["--clock", "lockstep", "--duration", str(duration), "--no-dashboard"]
    env = child_env({"RALLYPOINT_TEST_DROP_PUTS": str(drop)} if drop > 0 else {})
    l0 = load()
    t0 = time.monotonic()
    up = Up(tmp, PAPER, args, env)
    rec: dict[str, Any] = {"drop_puts": drop, "victim": victim_name, "stop_s": stop_s}
    try:
        started = up.wait_line(r"processes ready after .*: start$", START_TIMEOUT)
        t_start = time.monotonic()
        if started and stop_s > 0:
            sleep_until(t_start + 1.0)
            victim = up.pid(victim_name)
            signal_pid(victim, signal.SIGSTOP)
            t_stop = time.monotonic()
            sleep_until(t_stop + stop_s)
            with contextlib.suppress(ProcessLookupError):
                os.kill(victim, signal.SIGCONT)
            rec["stopped_for_s"] = time.monotonic() - t_stop
        code = up.wait_exit(300)
        t_end = time.monotonic()
        run_dir, s = up.summary()
        rec.update(base_record(up, code, s, l0))
        gone_check(up, s, rec)
        rec["wall_s"] = t_end - t0
        rec["run_wall_s"] = t_end - t_start if started else None
        problems: list[str] = []
        if not started:
            problems.append("never started")
        if code is None:
            problems.append("timed out (300 s)")
        if s is not None:
            phys = (s.get("processes") or {}).get("physics") or {}
            rec["physics_resent"] = phys.get("resent")
            veh = (s.get("processes") or {}).get("vehicles") or {}
            rec["vehicle_resent"] = {k: v.get("resent") for k, v in veh.items() if "resent" in v}
            rec["summary_wall_time_s"] = s.get("wall_time_s")
            if s.get("faults") or s.get("died"):
                problems.append(f"faults/died: {s.get('died')} {s.get('verdict_reason')}")
            # 5 s is not enough to settle (the reference is not converged either): the
            # expected ending is verdict "not converged", exit 1
            if s.get("verdict") != "not converged" or code != 1:
                why = f"{s.get('verdict')}: {s.get('verdict_reason')}"
                problems.append(f"exit {code}, verdict {why}")
        if run_dir is not None and (run_dir / "truth.npz").exists():
            with np.load(run_dir / "truth.npz") as z:
                k, x, v = z["k"], z["x"], z["v"]
            n_ref = ref.x.shape[0]
            rec["truth_rows"], rec["reference_rows"] = int(k.shape[0]), int(n_ref)
            inside = k[(k >= 0) & (k < n_ref)]
            rec["missing_rows"] = int(n_ref - np.unique(inside).shape[0])
            rec["missing_steps"] = sorted(set(range(n_ref)) - set(inside.tolist()))[:50]
            if k.shape[0] and inside.shape[0] == k.shape[0]:
                dx = float(np.max(np.abs(x - ref.x[k])))
                dv = float(np.max(np.abs(v - ref.v[k])))
                rec["max_abs_dx"], rec["max_abs_dv"] = dx, dv
                if not (dx <= 1e-9 and dv <= 1e-9):
                    problems.append(f"truth differs from the reference: {dx:.3g}, {dv:.3g}")
            else:
                problems.append("truth rows outside the reference's steps")
        else:
            problems.append("no truth.npz")
        rec["problems"] = problems
        rec["stall"] = bool(problems)
        return rec
    finally:
        up.close()


def start_hog(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_hog(hogs: list[subprocess.Popen[bytes]]) -> None:
    for h in hogs:
        if h.poll() is None:
            os.kill(h.pid, signal.SIGKILL)
        h.wait()


# --- driver -------------------------------------------------------------------------------


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def brief(rec: dict[str, Any], keys: list[str]) -> str:
    parts = []
    for k in keys:
        v = rec.get(k)
        parts.append(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}")
    return " ".join(parts) + (f" PROBLEMS {rec['problems']}" if rec.get("problems") else "")


def _kill_section(rs: list[dict[str, Any]], duration: float, ts: float) -> dict[str, Any]:
    """What the restart and continue sections share: vehicle 3 killed at 10 s, its runs."""
    return {
        "duration": duration,
        "time_scale": ts,
        "kill_at_sim_s": 10.0,
        "detection_latency_s": stats([r.get("detection_latency_s") for r in rs]),
        "converged": sum(bool(r.get("converged")) for r in rs),
        "verdicts": [[r.get("verdict"), r.get("verdict_reason")] for r in rs],
        "n": len(rs),
        "load_1min": loads_of(rs),
        "runs": rs,
    }


def loads_of(recs: list[dict[str, Any]]) -> list[float]:
    """The 1-minute load averages seen before and after each run: [min, max]."""
    xs = [r[k][0] for r in recs for k in ("load_before", "load_after") if r.get(k)]
    return [min(xs), max(xs)] if xs else []


def summarize(recs: dict[str, list[dict[str, Any]]], cfg: dict[str, Any]) -> dict[str, Any]:
    """The sections of the document from the runs so far."""
    doc: dict[str, Any] = {}
    for fleet in FLEETS:
        rs = recs.get(f"detect/{fleet}", [])
        if rs:
            doc.setdefault("detection", {})[fleet] = {
                "time_scale": cfg["time_scale"],
                "kill_at_sim_s": 10.0,
                "latency_s": stats([r.get("detection_latency_s") for r in rs]),
                "latency_from_before_kill_s": stats(
                    [r.get("detection_latency_from_before_kill_s") for r in rs]
                ),
                "detected_by": sorted({str(r.get("detected_by")) for r in rs}),
                "exit_codes": [r.get("exit_code") for r in rs],
                "died_names_vehicle_3": sum(
                    any(str(d).startswith("vehicle-3 ") for d in r.get("died") or []) for r in rs
                ),
                "none_left_after_2s": sum(r.get("none_left_after_2s") is True for r in rs),
                "ok": sum(bool(r.get("ok")) for r in rs),
                "n": len(rs),
                "load_1min": loads_of(rs),
                "runs": rs,
            }
    for fleet, (duration, ts) in RESTART_PLAN.items():
        rs = recs.get(f"restart/{fleet}", [])
        if rs:
            doc.setdefault("restart", {})[fleet] = {
                **_kill_section(rs, duration, ts),
                "kill_to_rejoin_s": stats([r.get("kill_to_rejoin_s") for r in rs]),
                "detect_to_rejoin_s": stats([r.get("detect_to_rejoin_s") for r in rs]),
                "rejoined": sum(r.get("rejoined_at_s") is not None for r in rs),
            }
        rs = recs.get(f"continue/{fleet}", [])
        if rs:
            doc.setdefault("continue", {})[fleet] = {
                **_kill_section(rs, duration, ts),
                "dropped_from_step": [(r.get("lost_vehicles") or {}).get("3") for r in rs],
                "stop_minus_prediction": [
                    None
                    if r.get("reached_agreement") is None
                    or r.get("predicted_agreement_after_loss") is None
                    else r["reached_agreement"] - r["predicted_agreement_after_loss"]
                    for r in rs
                ],
            }
    rs = recs.get("hang", [])
    if rs:
        doc["hang"] = {
            "time_scale": cfg["time_scale"],
            "lease_s": sorted({r.get("lease_s") for r in rs if r.get("lease_s")}),
            "stop_at_sim_s": 4.0,
            "stop_to_detection_s": stats([r.get("stop_to_detection_s") for r in rs]),
            "beyond_lease_s": stats([r.get("beyond_lease_s") for r in rs]),
            "within_lease_plus_period": sum(bool(r.get("within_lease_plus_period")) for r in rs),
            "detected_while_stopped": sum(bool(r.get("detected_while_stopped")) for r in rs),
            "ok": sum(bool(r.get("ok")) for r in rs),
            "n": len(rs),
            "load_1min": loads_of(rs),
            "runs": rs,
        }
    rs = recs.get("physics", [])
    if rs:
        doc["physics_kill"] = {
            "time_scale": cfg["time_scale"],
            "kill_at_sim_s": 10.0,
            "kill_to_exit_s": stats([r.get("kill_to_exit_s") for r in rs]),
            "kill_to_children_gone_s": stats([r.get("kill_to_children_gone_s") for r in rs]),
            "detection_latency_s": stats([r.get("detection_latency_s") for r in rs]),
            "ok": sum(bool(r.get("ok")) for r in rs),
            "n": len(rs),
            "load_1min": loads_of(rs),
            "runs": rs,
        }
    for moment, _, after_s in LAUNCHER_MOMENTS:
        rs = recs.get(f"launcher/{moment}", [])
        if rs:
            doc.setdefault("launcher_kill", {})[moment] = {
                "after_s": after_s,
                "kill_to_children_gone_s": stats([r.get("kill_to_children_gone_s") for r in rs]),
                "children_at_kill": [r.get("children_at_kill") for r in rs],
                "none_left_after_2s": sum(r.get("none_left_after_2s") is True for r in rs),
                "ok": sum(bool(r.get("ok")) for r in rs),
                "n": len(rs),
                "load_1min": loads_of(rs),
                "runs": rs,
            }
    rs = recs.get("lockstep", [])
    if rs:
        doc["lockstep"] = {
            "duration": 5.0,
            "drop_puts": 0.01,
            "stopped_vehicle_s": 3.0,
            "hogs": cfg["hogs"],
            "load_at_hog_start": cfg.get("load_at_hog_start"),
            "stalls": sum(bool(r.get("stall")) for r in rs),
            "missing_rows_total": sum(int(r.get("missing_rows") or 0) for r in rs),
            "max_abs_dx": max((r.get("max_abs_dx") or 0.0 for r in rs), default=None),
            "max_abs_dv": max((r.get("max_abs_dv") or 0.0 for r in rs), default=None),
            "wall_s": stats([r.get("wall_s") for r in rs]),
            "run_wall_s": stats([r.get("run_wall_s") for r in rs]),
            "physics_resent": stats([r.get("physics_resent") for r in rs]),
            "vehicle_resent_in_summary": any(r.get("vehicle_resent") for r in rs),
            "n": len(rs),
            "load_1min": loads_of(rs),
            "runs": rs,
        }
    return doc


#: restart runs: (duration, time scale); long enough for the fleet to settle after the kill
RESTART_PLAN: dict[str, tuple[float, float]] = {
    "paper-leaderless": (45.0, 1.5),
    "ring-10": (90.0, 3.0),
}


def _interrupt(_sig: int, _frame: Any) -> None:
    raise KeyboardInterrupt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 detection run (smoke test)")
    ap.add_argument("--runs", type=int, default=10, help="runs per detection-latency fleet")
    ap.add_argument("--restart-runs", type=int, default=3)
    ap.add_argument("--stop-runs", type=int, default=3)
    ap.add_argument("--physics-runs", type=int, default=3)
    ap.add_argument("--continue-runs", type=int, default=3)
    ap.add_argument("--lockstep-runs", type=int, default=20)
    ap.add_argument("--launcher-runs", type=int, default=3, help="runs per launcher-kill moment")
    ap.add_argument(
        "--sections",
        default="detect,restart,continue,hang,physics,launcher,lockstep",
        help="comma list",
    )
    ap.add_argument("--time-scale", type=float, default=2.0, help="realtime detection runs")
    ap.add_argument(
        "--attempts",
        type=int,
        default=1,
        help="detection runs: tries per run while the host overloads the start-up (--quick: 3)",
    )
    ap.add_argument("--hogs", type=int, default=2, help="busy-loop processes in section 5")
    ap.add_argument("--out", type=Path)
    ap.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        metavar="JSON",
        help="no runs: merge the sections of earlier --sections runs into --out",
    )
    a = ap.parse_args()
    if a.merge:
        return merge(a.merge, a.out or REPO / "bench" / "results" / "supervision_bench.json")
    sections = set(a.sections.split(","))
    if a.quick:
        sections, a.runs, a.attempts = {"detect"}, 1, max(a.attempts, 3)
    out = a.out or REPO / "bench" / "results" / (
        "supervision_bench_quick.json" if a.quick else "supervision_bench.json"
    )
    head: dict[str, Any] = {
        "quick": a.quick,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {
            "nproc": os.cpu_count(),
            "cpu": _cpu_name(),
            "python": platform.python_version(),
        },
        "load_start": load(),
        "argv": sys.argv[1:],
    }
    cfg: dict[str, Any] = {"time_scale": a.time_scale, "hogs": a.hogs}
    recs: dict[str, list[dict[str, Any]]] = {}
    t_all = time.monotonic()

    def save(complete: bool) -> None:
        doc = head | summarize(recs, cfg)
        doc |= {"complete": complete, "load_end": load(), "wall_s": time.monotonic() - t_all}
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1) + "\n")

    def guarded(fn: Any, *args: Any) -> dict[str, Any]:
        """One run; a run that could not be done as planned is recorded, not fatal."""
        try:
            rec: dict[str, Any] = fn(*args)
            return rec
        except (VictimGoneError, OSError, AssertionError, ValueError, KeyError) as exc:
            tmp_run = Path(args[0])
            text = (tmp_run / "up.stderr").read_text() if (tmp_run / "up.stderr").exists() else ""
            lines = [ln for ln in text.splitlines() if not ln.startswith("t =")]
            return {
                "problems": [f"{type(exc).__name__}: {exc}"],
                "ok": False,
                "stall": True,
                "not_measured": True,
                "stderr_tail": lines[-4:],
                "load_after": load(),
            }

    def add(key: str, rec: dict[str, Any], keys: list[str]) -> None:
        recs.setdefault(key, []).append(rec)
        log(f"{key} {len(recs[key]) - 1}: " + brief(rec, [*keys, "exit_code", "load_after"]))
        save(False)

    # Realtime sections round-robin (every figure early, n grows evenly); lockstep last,
    # under its own CPU hog. A run written is kept: an interrupted bench (Ctrl-C, SIGTERM)
    # leaves the runs so far in the JSON with "complete": false.
    signal.signal(signal.SIGTERM, _interrupt)
    # started in the background by a shell, SIGINT is ignored, and children inherit that:
    # up would then ignore the SIGINT that Up.close sends it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    complete = False
    hogs: list[subprocess.Popen[bytes]] = []
    try:
        with tempfile.TemporaryDirectory(prefix="sup-bench-") as tmpd:
            tmp = Path(tmpd)
            rounds = max(
                a.runs,
                a.restart_runs,
                a.continue_runs,
                a.stop_runs,
                a.physics_runs,
                a.launcher_runs,
            )
            det = ("detection_latency_s", "detected_by", "none_left_after_2s")
            for i in range(rounds):
                for fleet in ["paper-leaderless"] if a.quick else list(FLEETS):
                    if "detect" in sections and i < a.runs:
                        earlier: list[str] = []
                        for attempt in range(a.attempts):
                            run_dir = tmp / f"detect-{fleet}-{i}-{attempt}"
                            rec = guarded(
                                kill_vehicle,
                                *(run_dir, fleet, "fail", 60.0, a.time_scale, 10.0),
                            )
                            # a run the host never let start measures nothing: try again
                            if (
                                rec.get("detection_latency_s") is not None
                                or rec.get("verdict") != "host overloaded"
                            ):
                                break
                            earlier.append(str(rec.get("verdict_reason")))
                        rec["earlier_attempts_host_overloaded"] = earlier
                        add(f"detect/{fleet}", rec, list(det))
                for fleet, (duration, ts) in RESTART_PLAN.items():
                    if "restart" in sections and i < a.restart_runs:
                        rec = guarded(
                            kill_vehicle,
                            *(tmp / f"restart-{fleet}-{i}", fleet, "restart", duration, ts, 10.0),
                        )
                        keys = ["kill_to_rejoin_s", "detect_to_rejoin_s", "converged", "verdict"]
                        add(f"restart/{fleet}", rec, keys)
                    if "continue" in sections and i < a.continue_runs:
                        rec = guarded(
                            kill_vehicle,
                            *(tmp / f"continue-{fleet}-{i}", fleet, "continue", duration, ts, 10.0),
                        )
                        keys = ["detection_latency_s", "lost_vehicles", "converged", "verdict"]
                        add(f"continue/{fleet}", rec, keys)
                if "hang" in sections and i < a.stop_runs:
                    rec = guarded(stop_vehicle, tmp / f"hang-{i}", a.time_scale, 4.0)
                    add(
                        "hang",
                        rec,
                        ["stop_to_detection_s", "detected_by", "detected_while_stopped"],
                    )
                if "physics" in sections and i < a.physics_runs:
                    rec = guarded(kill_physics, tmp / f"physics-{i}", a.time_scale, 10.0)
                    keys = ["kill_to_exit_s", "kill_to_children_gone_s", "detection_latency_s"]
                    add("physics", rec, keys)
                for moment, _, _ in LAUNCHER_MOMENTS:
                    if "launcher" in sections and i < a.launcher_runs:
                        rec = guarded(kill_launcher, tmp / f"launcher-{moment}-{i}", moment)
                        keys = ["kill_to_children_gone_s", "children_at_kill", "none_left_after_2s"]
                        add(f"launcher/{moment}", rec, keys)
            if "lockstep" in sections:
                duration = 5.0
                ref = lockstep_reference(duration)
                hogs = start_hog(a.hogs)
                cfg["load_at_hog_start"] = load()
                for i in range(a.lockstep_runs):
                    victim = f"vehicle-{1 + i % 5}"
                    rec = guarded(
                        lockstep_run, tmp / f"lockstep-{i}", duration, 0.01, 3.0, ref, victim
                    )
                    keys = ["stall", "wall_s", "missing_rows", "max_abs_dx", "physics_resent"]
                    add("lockstep", rec, keys)
                stop_hog(hogs)
        complete = True
    except KeyboardInterrupt:
        log("interrupted: writing the runs so far")
    finally:
        stop_hog(hogs)
        save(complete)
    log(f"wrote {out} ({time.monotonic() - t_all:.0f} s){'' if complete else ' INCOMPLETE'}")
    return 0


SECTION_KEYS = (
    "detection",
    "restart",
    "continue",
    "hang",
    "physics_kill",
    "launcher_kill",
    "lockstep",
)


def merge(paths: list[Path], out: Path) -> int:
    """One document from several ``--sections`` runs (each keeps its own argv, loads, times)."""
    parts = [json.loads(p.read_text()) for p in paths]
    doc: dict[str, Any] = {
        "quick": any(p["quick"] for p in parts),
        "machine": parts[0]["machine"],
        "merged_from": [
            {k: v for k, v in p.items() if k not in SECTION_KEYS} | {"file": str(path.name)}
            for p, path in zip(parts, paths, strict=True)
        ],
    }
    for p in parts:
        for k in SECTION_KEYS:
            if k in p:
                doc[k] = p[k]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    log(f"wrote {out}")
    return 0


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    sys.exit(main())
