"""`rallypoint up`: spawn the fleet, hand out the epoch, supervise it, stop it, judge it.

The launcher writes ``runs/<run-id>/`` (resolved config, design, one brief per process,
logs), spawns the physics, the leader and N vehicles as OS processes with the current
interpreter (K vehicles to a process with ``[processes] vehicles_per_process`` or
``--pack``: :mod:`rallypoint.fleet.packing`), waits until every one is ready (liveliness),
publishes the shared epoch, follows the truth for the progress line and the summary,
supervises every process (:mod:`rallypoint.fleet.supervisor`: exit codes and liveliness,
the ``[supervision]`` policy), and at the end lets its children exit on their own before
it stops any by pid.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rallypoint.dashboard.linger import hand_over
from rallypoint.fleet.assemble import build_briefs, build_dashboard_brief, run_value_bound
from rallypoint.fleet.fleet_report import FleetReport
from rallypoint.fleet.going_on import GoingOn, outages_of, restart_fields
from rallypoint.fleet.launch_options import (
    FleetNameTakenError,
    LaunchOptions,
    LaunchResult,
    pack_argv,
    program_argv,
)
from rallypoint.fleet.packing import owners, pack_vehicles, process_label
from rallypoint.fleet.procs import ChildProcesses, first_of, wait_exited
from rallypoint.fleet.programs import LAUNCHER_PID_ENV
from rallypoint.fleet.run_summary import RunFacts, summary_body
from rallypoint.fleet.run_watch import RunWatch
from rallypoint.fleet.runs import launcher_fields
from rallypoint.fleet.secure_launch import SecureFleet
from rallypoint.fleet.supervisor import Member, Supervisor
from rallypoint.fleet.zenoh_plan import plan_zenoh, run_lease
from rallypoint.model.law import LawError
from rallypoint.model.reference import SimResult
from rallypoint.report.design_report import design_report
from rallypoint.report.summary import write_json
from rallypoint.report.verdict import judge
from rallypoint.runtime.briefs import DashboardBrief, RunInfo
from rallypoint.runtime.briefs import write_brief as _write_brief
from rallypoint.runtime.fault_script import INCARNATION_ENV
from rallypoint.runtime.session import ZenohNode
from rallypoint.runtime.tls import EXIT_CONFIG, last_error_line
from rallypoint.scenario.load import scenario_to_toml
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    StartMsg,
    StopMsg,
)

__all__ = ["CHILD_ENV", "CLEAN_EXIT_S", "FAILED_FINAL_S", "FAILED_GRACE_S", "Launcher"]

#: Monte Carlo samples of the stop distribution a run's summary carries (report/stop_report.py)
RUN_STOP_SAMPLES = 100
#: largest fleet whose run predicts its stop distribution (grid-100 would add ~12 s to start)
RUN_STOP_MAX_N = 50

#: children exit on their own this long after the last step before they are signalled
CLEAN_EXIT_S = 3.0
#: a failed run waits this long for final health still in flight (a dead process sends none)
FAILED_FINAL_S = 0.3
#: a failed run signals a child this long after the stop, and each escalation as long again
FAILED_GRACE_S = 0.5
#: Tiny matrices only: BLAS thread pools would cost memory and spin CPU in every process.
CHILD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "MALLOC_ARENA_MAX": "2",
}


def _new_run_id(name: str) -> str:
    return f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"


class Launcher:
    """One `up` run."""

    def __init__(self, res: Resolved, opts: LaunchOptions) -> None:
        self.res = res
        self.opts = opts
        self.scn = res.scenario
        self.run_id = opts.run_id or _new_run_id(self.scn.name)
        self.run_dir = opts.runs_root / self.run_id
        fleet = opts.fleet or self.scn.zenoh.fleet or self.run_id
        self.fleet = "".join(c if c.isalnum() or c in "-_" else "-" for c in fleet)[:64]
        self.keys = Keys(self.fleet)
        self.report = FleetReport(res.topology.n)
        self.interrupted = asyncio.Event()
        self.done = asyncio.Event()
        self.died: list[str] = []
        self.names: dict[int, str] = {}
        self.run_phase_s: float | None = None
        self.watch: RunWatch | None = None  # what the launcher hears (set by _prepare)
        #: the dashboard still serving after the run (LaunchOptions.keep_serving)
        self.serving: subprocess.Popen[bytes] | None = None
        #: ``continue``: which losses the fleet survives, and the survivors' summary
        self.going_on = GoingOn(res)
        #: the processes holding several vehicles (``vehicles-1-4`` -> 1..4): the vehicles
        #: this launcher spawns, packed in id order (fleet/packing.py); none for K = 1
        spawned = [i for i in range(1, res.topology.n + 1) if f"vehicle-{i}" in opts.spawn]
        k = self.scn.processes.vehicles_per_process
        self.packs = {name: ids for name, ids in pack_vehicles(spawned, k).items() if len(ids) > 1}
        self.pack_of = owners(self.packs)
        self.supervisor = Supervisor(
            self.scn.supervision,
            survivable=self._survivable,
            on_continue=self._go_on_without,
            out=opts.out if opts.progress else None,
            sim_time=lambda: self.watch.newest_sim_time() if self.watch is not None else None,
            faults=self.scn.faults,
            lease_s=run_lease(self.scn),
            lockstep=self.scn.timing.clock == "lockstep",
            # a scripted hang lasts ``for`` simulated seconds: in realtime, wall = sim / scale
            hang_scale=1.0 / self.scn.timing.time_scale
            if self.scn.timing.clock == "realtime"
            else 1.0,
        )
        self.secure: SecureFleet | None = None  # set from the Zenoh plan in mtls
        self.config_error = False  # a child refused its credentials: exit 2
        self.security = "none"
        self.rerun_sink = opts.rerun or self.scn.rerun.sink
        # Spawned here, or not at all: a dashboard started by hand elsewhere joins whenever
        # it is up (the fleet cannot know it is coming, so it does not wait for it).
        self.with_dashboard = (
            opts.dashboard and self.rerun_sink != "none" and "dashboard" in opts.spawn
        )

    # --- set-up -------------------------------------------------------------------------

    def _prepare(self, child_zenoh: dict[str, Any]) -> dict[str, Path]:
        t = self.scn.timing
        run = RunInfo(
            fleet=self.fleet,
            n=self.res.topology.n,
            sample_period=t.sample_period,
            steps=t.steps,
            clock=t.clock,
            time_scale=t.time_scale,
            zenoh=child_zenoh,
            has_leader=self.res.profile is not None,
            dashboard=self.with_dashboard,
            seed=self.scn.seed,
            value_bound=run_value_bound(self.res),
            run_token=secrets.token_hex(16),
            faults=[
                {
                    "process": f.process,
                    "action": f.action,
                    "at_step": round(f.at / t.sample_period),
                    "for_s": f.hold,
                }
                for f in self.scn.faults
            ],
        )
        self.run_info = run
        self.watch = RunWatch(
            self.report,
            steps=run.steps,
            sample_period=run.sample_period,
            value_bound=run.value_bound,
            physics_health_key=self.keys.physics_health,
            out=self.opts.out if self.opts.progress else None,
        )
        self.done = self.watch.done
        self.run_dir.mkdir(parents=True, exist_ok=True)
        write_brief = self.secure.write_brief if self.secure else _write_brief
        (self.run_dir / "config.toml").write_text(scenario_to_toml(self.scn))
        # The delay-margin search (~1 s of CPU) is `rallypoint design`'s job, not every run's;
        # so is ranking the policies. The run's own policy's stop distribution under random
        # faults is the summary's and the dashboard's (~0.3 s for the paper's five vehicles
        # at 100 samples; skipped above RUN_STOP_MAX_N vehicles, where it costs seconds).
        report = design_report(
            self.res,
            with_delay_margin=False,
            stop_samples=RUN_STOP_SAMPLES if self.res.topology.n <= RUN_STOP_MAX_N else 0,
            stop_policies=(self.scn.network.staleness,),
        )
        self.max_stable_period: float | None = report.get("max_stable_sample_period")
        self.stop_distribution: dict[str, Any] | None = report.get("predicted_stop_distribution")
        write_json(self.run_dir / "design.json", report)
        physics, vehicles, leader = build_briefs(self.res, run)
        briefs: dict[str, Path] = {}
        if self.with_dashboard:  # first: every other process waits for its alive token
            briefs["dashboard"] = write_brief(
                self.run_dir / "dashboard.brief.json", self._dashboard_brief(run, report)
            )
        briefs["physics"] = write_brief(self.run_dir / "physics.json", physics)
        if leader is not None:
            briefs["leader"] = write_brief(self.run_dir / "leader.json", leader)
        for v in vehicles:
            briefs[f"vehicle-{v.id}"] = write_brief(self.run_dir / f"vehicle-{v.id}.json", v)
        return briefs

    def _pack_holding(self, name: str) -> str | None:
        """The pack process holding ``vehicle-<i>`` (None: not packed, or not a vehicle)."""
        if not name.startswith("vehicle-"):
            return None
        return self.pack_of.get(int(name.split("-")[1]))

    def _processes(self, briefs: dict[str, Path]) -> list[str]:
        """The run's processes in start order: a pack where its first vehicle's brief is."""
        names: list[str] = []
        for name in briefs:
            owner = self._pack_holding(name)
            if owner is None:
                names.append(name)
            elif owner not in names:
                names.append(owner)
        return names

    def _say_where_faults_act(self) -> None:
        """Once, at the start: a ``[[faults]]`` entry aimed at a packed vehicle acts on its
        whole process (docs/runtime.md, "Hosts")."""
        said: set[str] = set()
        for f in self.scn.faults:
            owner = self._pack_holding(f.process)
            if owner is None or f.process in said:
                continue
            said.add(f.process)
            self.opts.out.write(
                f"rallypoint up: {f.process}'s faults act on its process "
                f"{process_label(owner, self.packs[owner])}: all of them go together\n"
            )
        self.opts.out.flush()

    def _packs_summary(self, summary: dict[str, Any]) -> dict[str, Any]:
        """summary.json's ``processes.packs``: each pack process, its vehicles, its pid and
        exit code, and the process's CPU and memory (what each of its vehicles reports —
        they share the process — read once, from its first vehicle)."""
        pids, codes = summary.get("pids", {}), summary.get("exit_codes", {})
        vehicles = summary.get("processes", {}).get("vehicles", {})
        out: dict[str, Any] = {}
        for name, ids in self.packs.items():
            first = vehicles.get(str(ids[0]), {})
            out[name] = {
                "vehicles": list(ids),
                "pid": pids.get(name),
                "exit_code": codes.get(name),
                "cpu_s": first.get("cpu_s"),
                "rss_mb": first.get("rss_mb"),
                "pss_mb": first.get("pss_mb"),
            }
        return out

    def _dashboard_brief(self, run: RunInfo, report: dict[str, Any]) -> DashboardBrief:
        rs, o = self.scn.rerun, self.opts
        return build_dashboard_brief(
            self.res,
            run,
            run_id=self.run_id,
            sink=self.rerun_sink,
            url=o.rerun_url or rs.url,
            web_port=o.web_port or rs.web_port,
            grpc_port=o.grpc_port or rs.grpc_port,
            rrd_path=str(self.run_dir / "recording.rrd"),
            report_path=str(self.run_dir / "dashboard.json"),
            report=report,
        )

    def viewer_url(self) -> str | None:
        """The web viewer's address when the dashboard serves one."""
        if not self.with_dashboard or self.rerun_sink != "serve":
            return None
        from urllib.parse import quote

        rs, o = self.scn.rerun, self.opts
        grpc = f"rerun+http://127.0.0.1:{o.grpc_port or rs.grpc_port}/proxy"
        return f"http://127.0.0.1:{o.web_port or rs.web_port}/?url={quote(grpc, safe='')}"

    def _dashboard_report(self) -> dict[str, Any] | None:
        """dashboard.json (the dashboard's own counters), or None without a dashboard."""
        if not self.with_dashboard:
            return None
        if self.serving is not None:  # filled in when it stops (dashboard.linger)
            return {"serving": True, "pid": self.serving.pid}
        path = self.run_dir / "dashboard.json"
        try:
            loaded: dict[str, Any] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return {"error": f"{path.name} not written ({type(exc).__name__})"}
        return loaded

    def _expected_ready(self) -> list[str]:
        keys = [self.keys.ready("dashboard")] if self.with_dashboard else []
        keys.append(self.keys.ready("physics"))
        if self.res.profile is not None:
            keys.append(self.keys.ready("leader"))
        keys += [self.keys.ready("vehicle", i + 1) for i in range(self.res.topology.n)]
        return keys

    # --- live ---------------------------------------------------------------------------

    def _refuse_a_taken_fleet(self, node: ZenohNode) -> None:
        """Two fleets of one name on one network would mix their messages silently (both
        "converged", each reading the other's estimates): the second one refuses to start."""
        key = self.keys.alive("launcher")
        # Read every reply: a half-read reply channel keeps the query alive and the process
        # from exiting after the refusal.
        replies = list(node.session.liveliness().get(key, timeout=1.0))
        if any(reply.ok is not None for reply in replies):
            raise FleetNameTakenError(
                f"fleet {self.fleet!r} is already running on this Zenoh network (its launcher "
                f"holds {key}): choose another --fleet"
            )

    def _vehicles_of(self, name: str) -> tuple[int, ...]:
        """The vehicles process ``name`` holds: a pack's, or the one of ``vehicle-<i>``."""
        return self.packs.get(name) or (int(name.split("-")[1]),)

    def _survivable(self, name: str) -> str | None:
        """``continue``: why the fleet cannot go on without process ``name`` — all of its
        vehicles at once (None: it can)."""
        return self.going_on.why_not_all(self._vehicles_of(name))

    def _go_on_without(self, member: Member) -> None:
        """``continue``: tell the physics of each vehicle the process held; a process still
        running (hung) is killed by pid."""
        for vehicle in self._vehicles_of(member.name):
            self.going_on.lose(vehicle)
            self.report.expect_without(vehicle)
        proc = member.proc
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)

    async def _supervise(self, children: ChildProcesses, respawn: Callable[[str], None]) -> None:
        """Every 0.1 s: exit codes, hung processes, due respawns; a failure ends the run."""
        sup = self.supervisor
        while not self.done.is_set():
            for member in sup.poll():
                respawn(member.name)
            self.going_on.tick()
            if sup.failure is not None:
                why = ""
                for m in sup.members.values():
                    code = m.proc.poll() if m.proc is not None else None
                    if code not in (None, 0):
                        # the child's own one-line reason, e.g. a refused certificate
                        why = why or last_error_line(self.run_dir / "logs" / f"{m.name}.log")
                        self.config_error |= code == EXIT_CONFIG
                self.died.append(sup.failure + why)
                self.done.set()
                return
            # the dashboard runs until it is stopped: the fleet is done when the rest is
            fleet = [p for p in children.procs if self.names.get(p.pid) != "dashboard"]
            if fleet and all(p.poll() is not None for p in fleet):
                await asyncio.sleep(1.0)  # the last truth may still be in flight
                self.done.set()
                return
            await asyncio.sleep(0.1)

    def _facts(
        self, children: ChildProcesses, ready_s: float, wall: float, started: bool
    ) -> RunFacts:
        """What this launcher saw of the run, for summary.json (fleet/run_summary.py)."""
        sup = self.supervisor
        return RunFacts(
            res=self.res,
            run_info=self.run_info,
            report=self.report,
            going_on=self.going_on,
            run_id=self.run_id,
            fleet=self.fleet,
            started=started,
            ready_after_s=ready_s,
            wall_time_s=wall,
            run_phase_s=self.run_phase_s,
            died=self.died,
            exit_codes={self.names.get(k, str(k)): v for k, v in children.exit_codes.items()},
            pids={name: pid for pid, name in self.names.items()},
            interrupted=self.interrupted.is_set(),
            faults=sup.timeline(),
            failure_is_host=sup.failure_is_host,
            worst_stall_s=sup.worst_gap_s,
            scripted=sup.scripted(),
            stop_distribution=self.stop_distribution,
            zenoh_topology=self.topology_used,
            security=self.security,
        )

    async def run(self) -> LaunchResult:
        """The whole run; never raises for a fleet failure (that is in the summary)."""
        try:
            return await self._run()
        finally:
            if self.secure is not None:
                self.secure.scrub()  # no private key outlives the run on disk

    async def _run(self) -> LaunchResult:
        plan = plan_zenoh(self.res, self.opts, self.fleet, self.packs)
        self.security, self.topology_used = plan.security, plan.topology_used
        self.secure = plan.secure
        mine, child_zenoh = plan.mine, plan.child
        briefs = self._prepare(child_zenoh)
        security = self.secure.run_json() if self.secure else {"security": self.security}
        packed = {"packs": {n: list(ids) for n, ids in self.packs.items()}} if self.packs else {}
        (self.run_dir / "run.json").write_text(
            json.dumps(
                {
                    "fleet": self.fleet,
                    "connect": plan.seeds,
                    **launcher_fields(self.scn),
                    **security,
                    **packed,
                }
            )
        )
        if self.secure is not None:
            self.secure.write_for_hand(self.run_dir, list(briefs), self.opts.spawn)
        try:
            reference: SimResult | None = reference_run(
                self.res, record_every=max(1, self.run_info.steps // 2000)
            )
        except LawError:  # the fleet will fail the same way, and its vehicle will say where
            reference = None
        t_start = time.monotonic()
        children = ChildProcesses(grace_s=3.0)
        async with ZenohNode(mine) as node:
            heard = self.watch
            assert heard is not None
            # Truth and references in one batched stream: a reference is checked against the
            # newest truth, so the two must keep their arrival order.
            truth = heard.batched(asyncio.get_running_loop())
            node.subscribe_direct(self.keys.truth, truth.on_sample)
            node.subscribe_direct(self.keys.reference, truth.on_sample)
            node.subscribe(self.keys.all_health, heard.on_health)
            node.subscribe(self.keys.physics_health, heard.on_health)
            node.subscribe(self.keys.members, self.going_on.on_members)
            put_lost = node.publisher(self.keys.lost)
            self.going_on.attach(put_lost.put, self.run_info.run_token)
            sup = self.supervisor
            start_payload: list[bytes] = []
            put_start = node.publisher(self.keys.start)

            def on_ready(key: str) -> None:
                rejoining = sup.on_ready(key)
                if rejoining is not None and start_payload:
                    put_start.put(start_payload[0])  # the run's epoch, for the newcomer

            self._refuse_a_taken_fleet(node)
            node.alive_watcher(self.keys.alive_all, on_alive=sup.on_alive, on_lost=sup.on_lost)
            ready = node.alive_watcher(self.keys.ready_all, on_alive=on_ready)
            node.token(self.keys.alive("launcher"))
            put_stop = node.publisher(self.keys.stop)
            env = {**CHILD_ENV, LAUNCHER_PID_ENV: str(os.getpid())}
            with children:

                def spawn(name: str) -> None:
                    member = sup.members.get(name)
                    incarnation = str(member.restarts if member is not None else 0)
                    ids = self.packs.get(name, ())
                    argv = (
                        pack_argv([briefs[f"vehicle-{i}"] for i in ids])
                        if ids
                        else program_argv(name.split("-")[0], briefs[name])
                    )
                    proc = children.spawn(
                        argv,
                        self.run_dir / "logs" / f"{name}.log",
                        env={**env, INCARNATION_ENV: incarnation},
                    )
                    self.names[proc.pid] = name
                    sup.add(name, proc, ids)

                self._say_where_faults_act()
                for name in self._processes(briefs):
                    if name in self.packs or name in self.opts.spawn:  # --spawn, --pack
                        spawn(name)
                    else:
                        sup.add(name)  # started by hand: supervised by liveliness
                url = self.viewer_url()
                if url is not None:
                    sup.say(f"dashboard web viewer at {url}")
                watch = asyncio.ensure_future(self._supervise(children, spawn))
                expected = self._expected_ready()
                ok = await first_of(
                    ready.wait_for(expected, self.opts.ready_timeout), self.done, self.interrupted
                )
                ready_s = time.monotonic() - t_start
                started = False
                if ok is True and not self.done.is_set():
                    lead_s = 0.3 + 0.01 * self.res.topology.n
                    epoch = time.time_ns() + int(lead_s * 1e9)
                    msg = encode(
                        StartMsg(
                            epoch,
                            self.run_info.time_scale,
                            self.run_info.sample_period,
                            self.run_info.run_token,
                        )
                    )
                    start_payload.append(msg)
                    sup.epoch_mono = time.monotonic() + lead_s
                    what = f"{len(expected)} processes"
                    if self.packs:  # a pack's vehicles are nodes of one process
                        procs = len(expected) - sum(len(ids) - 1 for ids in self.packs.values())
                        what = f"{len(expected)} nodes, {procs} processes"
                    sup.say(f"all {what} ready after {ready_s:.1f} s: start")
                    for _ in range(3):
                        put_start.put(msg)
                        await asyncio.sleep(0.02)
                    started = True
                    t_run = time.monotonic()
                    await first_of(self.done.wait(), self.interrupted)
                    # The end is when the last truth came, not when its batch was handled.
                    end = heard.done_at_s if heard.done_at_s is not None else time.monotonic()
                    self.run_phase_s = end - t_run
                elif ok is False:
                    missing = sorted(set(expected) - ready.alive)
                    names = ", ".join("/".join(m.rsplit("/", 2)[-2:]) for m in missing[:10])
                    self.died.append(f"not ready within {self.opts.ready_timeout:g} s: {names}")
                sup.closing = True
                watch.cancel()
                if self.interrupted.is_set() or self.died:
                    why = "interrupted" if self.interrupted.is_set() else self.died[0]
                    put_stop.put(encode(StopMsg(why, self.run_info.run_token)))
                # A clean finish: every process publishes its final health and exits by
                # itself (exit 0); a stop covers the rest, signals (by pid) the stragglers.
                # A failed run: only what is in flight still comes (never a dead process's
                # final health), and the children are signalled soon after the stop.
                failed = bool(self.died)
                final_s = (FAILED_FINAL_S if failed else 3.0) if started else 0.0
                await self.report.wait_final(self.res.topology.n, timeout=final_s)
                # Lockstep processes linger after their last step, re-sending what they
                # sent last in case it was lost, until this stop: then all exit 0.
                await wait_exited(
                    children,
                    CLEAN_EXIT_S if started and not self.died else 0.0,
                    lambda: put_stop.put(encode(StopMsg("run over", self.run_info.run_token))),
                    sup.hand_started_alive,
                )
                if (
                    self.opts.keep_serving
                    and started
                    and not (self.interrupted.is_set() or self.died)
                ):
                    self.serving = hand_over(children.procs, self.names)
                if failed:
                    children.grace_s = FAILED_GRACE_S
                children.stop_all()
            truth.drain()  # what came in the last DRAIN_S: the summary's last steps
            wall = time.monotonic() - t_start
        if self.going_on.since:  # judged against the reference with the same losses
            reference = self.going_on.reference(max(1, self.run_info.steps // 2000))
        summary = summary_body(
            self._facts(children, ready_s, wall, started),
            reference.trajectory if reference else None,
        )
        if self.going_on.enabled and reference is not None:
            summary.update(self.going_on.fields(reference))
        outages = outages_of(
            self.supervisor, self.report, self.scn.faults, self.run_info.sample_period
        )
        if outages:
            summary.update(restart_fields(self.res, outages, max(1, self.run_info.steps // 2000)))
        if self.packs:
            summary["processes"]["packs"] = self._packs_summary(summary)
        summary["dashboard"] = self._dashboard_report()
        write_json(self.run_dir / "summary.json", summary)
        self.report.save_truth(self.run_dir / "truth.npz")
        verdict = judge(
            summary,
            self.res.tolerances,
            max_stable_period=self.max_stable_period,
            time_scale=self.run_info.time_scale,
        )
        summary["verdict"], summary["verdict_reason"] = verdict.status, verdict.reason
        write_json(self.run_dir / "summary.json", summary)
        code = verdict.exit_code
        code = EXIT_CONFIG if self.config_error else code
        return LaunchResult(self.run_dir, summary, code)
