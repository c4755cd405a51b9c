"""Pre-flight: can this machine run this fleet? (``rallypoint check``; ``up`` and ``sweep``
run it before writing anything.)

What a fleet needs is estimated from measured figures (docs/benchmarks.md) and compared
with what :class:`~rallypoint.fleet.machine.Machine` reports: memory, threads under the
process limit, open files, realtime CPU, free ports, a writable run directory with room.
A FAIL means the run cannot work (it would exhaust memory, limits or a port is taken);
a warn that it may not do what was meant. The vehicles' cost follows the packing chosen
(``[processes] vehicles_per_process`` / ``--pack K``): a process's own overhead — its Python,
its Zenoh session and threads, its links — counts once per process, the rest per vehicle;
and when the fleet does not fit as asked, the smallest packing that would is suggested.
The maths checks (T_s, delay, duration) are :mod:`rallypoint.report.design_checks`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rallypoint.dashboard.sinks import SinkError, check_sink
from rallypoint.fleet.launch_options import Spawn
from rallypoint.fleet.machine import Machine, dir_problem, port_problem
from rallypoint.fleet.zenoh_plan import MESH_MAX
from rallypoint.report.design_checks import Check, design_checks
from rallypoint.scenario.resolve import Resolved

__all__ = [
    "BASE_FDS",
    "CPU_DASHBOARD",
    "CPU_LAUNCHER",
    "CPU_PACKED_VEHICLE",
    "CPU_PHYSICS",
    "CPU_ROUTER_PER_VEHICLE",
    "CPU_VEHICLE",
    "DASHBOARD_BYTES",
    "DISK_BYTES_PER_PROCESS",
    "DISK_BYTES_PER_SAMPLE",
    "HEADROOM",
    "LAUNCHER_BYTES",
    "LAUNCHER_BYTES_PER_SAMPLE",
    "LEADER_BYTES",
    "PACKED_VEHICLE_BYTES",
    "PHYSICS_BYTES",
    "RATE_REF_HZ",
    "REFERENCE_BYTES_PER_SAMPLE",
    "REFERENCE_RECORDS",
    "THREADS_PER_PROCESS",
    "VEHICLE_BYTES",
    "Demand",
    "FleetPlan",
    "demand",
    "pack_of",
    "pack_suggestion",
    "port_checks",
    "preflight",
    "resource_checks",
    "run_dir_check",
    "sink_check",
    "topology_of",
    "with_dashboard",
]

MiB = 1 << 20
#: Measured per vehicle: 52 MB RSS of which most is shared (zenoh, libpython, numpy), so
#: the fleet's real footprint is the PSS, 22.6–26 MB (docs/benchmarks.md).
VEHICLE_BYTES = 26 * MiB
#: A pack process (``--pack K``) is a vehicle process (VEHICLE_BYTES: its interpreter,
#: libraries, one Zenoh session, its first vehicle) with K − 1 more vehicle nodes, each this
#: much (kernel, mailbox, subscriptions, loop statistics). Measured, paper-leaderless in
#: lockstep: a pack of 5 had RSS 40.5 MB (PSS 23.2) where each of 5 single vehicle
#: processes had 40.8 MB (PSS 20.4): the nodes are lost in the noise; 2 MiB leaves room
#: for their loop statistics, which grow with the steps (~11 MB at 100 000, for any vehicle).
PACKED_VEHICLE_BYTES = 2 * MiB
LEADER_BYTES = 26 * MiB
#: The physics and the launcher import scipy as well; per-vehicle state on top is small.
PHYSICS_BYTES = 60 * MiB
LAUNCHER_BYTES = 120 * MiB
#: The Rerun SDK's own buffers; not measured, a guess on the high side.
DASHBOARD_BYTES = 250 * MiB
#: Launcher, per vehicle and step: truth (x, v, d) as received, 24 B, then stacked into the
#: summary's trajectory and truth.npz at the end, another ~56 B.
LAUNCHER_BYTES_PER_SAMPLE = 80
#: The reference simulation keeps 7 arrays (x, v, x̂, v̂, d, d̂, u) per recorded step.
REFERENCE_BYTES_PER_SAMPLE = 56
#: Records of the reference the launcher asks for (its record_every = steps // 2000).
REFERENCE_RECORDS = 2000
#: Threads per process (RLIMIT_NPROC counts threads): 4 after opening a Zenoh session,
#: more as its runtimes get traffic.
THREADS_PER_PROCESS = 8
#: File descriptors a process uses besides its Zenoh links (stdio, logs, epoll, eventfds).
BASE_FDS = 64
#: Per run directory: a brief and a log per process.
DISK_BYTES_PER_PROCESS = 8 * 1024
DISK_BYTES_PER_SAMPLE = 24  # truth.npz
#: Realtime CPU at 50 Hz, in cores (docs/benchmarks.md): a vehicle ≈ 5 %; the physics
#: 10 % at 10 vehicles, 15 % at 25; the dashboard 34 % at 100; the launcher as router 25 %
#: at 100.
RATE_REF_HZ = 50.0
CPU_VEHICLE = 0.05
#: A pack process at 50 Hz: CPU_VEHICLE (the process, its session and its first vehicle)
#: and this per further vehicle. Measured, paper-leaderless realtime 5 s at 100 Hz on the
#: shared 2-core VM (load 4–12): a pack of 5 used 1.12 s of CPU where one vehicle process
#: used 0.82 s, i.e. ~0.7 % of a core at 50 Hz per extra vehicle; rounded up.
CPU_PACKED_VEHICLE = 0.01
CPU_PHYSICS = (0.06, 0.004)  # base, per vehicle
CPU_DASHBOARD = (0.03, 0.0031)
CPU_ROUTER_PER_VEHICLE = 0.0025
CPU_LAUNCHER = (0.02, 0.001)
#: Warn when a resource is this close to the limit.
HEADROOM = 0.8


@dataclass(frozen=True)
class FleetPlan:
    """How the fleet would be run: the ``up`` (or ``sweep``) flags that change its cost."""

    spawn: Spawn = field(default_factory=Spawn)
    dashboard: bool = True
    rerun: str | None = None  # overrides the scenario's rerun.sink
    rerun_url: str | None = None
    web_port: int | None = None
    grpc_port: int | None = None
    listen: tuple[str, ...] = ()
    topology: str = "auto"
    runs_root: Path = Path("runs")
    #: fleets at once (sweep --jobs)
    concurrent: int = 1
    #: the delay check (a sweep crosses the margin on purpose)
    check_delay: bool = True
    #: vehicles per process (``--pack``); None: the scenario's ``[processes]``
    pack: int | None = None


@dataclass
class Demand:
    """What one plan needs, summed over its concurrent fleets."""

    processes: dict[str, int] = field(default_factory=dict)
    memory: dict[str, int] = field(default_factory=dict)
    cpu_cores: float = 0.0
    threads: int = 0
    fds_per_process: int = 0
    disk_bytes: int = 0
    realtime: bool = True
    #: vehicles spawned, and how many share a process (1: a process each)
    vehicles: int = 0
    pack: int = 1

    @property
    def total_processes(self) -> int:
        """Processes spawned (the launcher not counted: it is already running)."""
        return sum(self.processes.values())

    @property
    def total_memory(self) -> int:
        """Bytes, every process together."""
        return sum(self.memory.values())


def with_dashboard(res: Resolved, plan: FleetPlan) -> bool:
    """Whether ``up`` would spawn the dashboard (the launcher's own rule)."""
    sink = plan.rerun or res.scenario.rerun.sink
    return plan.dashboard and sink != "none" and "dashboard" in plan.spawn


def topology_of(res: Resolved, plan: FleetPlan) -> str:
    """mesh or router, as the launcher picks it ("auto": mesh up to MESH_MAX vehicles)."""
    if res.scenario.zenoh.connect:
        return "external"
    if plan.topology == "auto":
        return "mesh" if res.topology.n <= MESH_MAX else "router"
    return plan.topology


def pack_of(res: Resolved, plan: FleetPlan) -> int:
    """Vehicles per process: ``--pack``, else the scenario's ``[processes]``."""
    return plan.pack if plan.pack is not None else res.scenario.processes.vehicles_per_process


def _vehicle_processes(vehicles: int, pack: int) -> tuple[int, int, int]:
    """(processes of one vehicle, pack processes, vehicles in packs) for ``vehicles`` packed
    ``pack`` to a process in id order (the last process may hold fewer)."""
    if pack <= 1 or vehicles <= 1:
        return vehicles, 0, 0
    full, rest = divmod(vehicles, pack)
    if rest == 1:  # a process of one vehicle is an ordinary vehicle process
        return 1, full, vehicles - 1
    return 0, full + (1 if rest else 0), vehicles


def demand(res: Resolved, plan: FleetPlan) -> Demand:
    """The fleet's processes, memory, threads, file descriptors, disk and realtime CPU."""
    scn, n = res.scenario, res.topology.n
    t = scn.timing
    steps = t.steps
    k = max(1, plan.concurrent)
    dash = with_dashboard(res, plan)
    vehicles = plan.spawn.count("vehicle", n)
    pack = max(1, min(pack_of(res, plan), max(1, vehicles)))
    singles, packs, packed = _vehicle_processes(vehicles, pack)
    procs = {
        "vehicle": singles,
        "pack": packs,
        "physics": plan.spawn.count("physics"),
        "leader": plan.spawn.count("leader") if res.profile is not None else 0,
        "dashboard": 1 if dash else 0,
    }
    record_every = max(1, steps // REFERENCE_RECORDS)
    records = len(range(0, steps, record_every)) + 1
    memory = {
        "vehicles": (singles + packs) * VEHICLE_BYTES + (packed - packs) * PACKED_VEHICLE_BYTES,
        "physics": procs["physics"] * PHYSICS_BYTES,
        "leader": procs["leader"] * LEADER_BYTES,
        "dashboard": procs["dashboard"] * DASHBOARD_BYTES,
        "launcher": LAUNCHER_BYTES + LAUNCHER_BYTES_PER_SAMPLE * n * (steps + 1),
        "reference": REFERENCE_BYTES_PER_SAMPLE * n * records,
    }
    topo = topology_of(res, plan)
    rate = (1.0 / t.sample_period) * t.time_scale / RATE_REF_HZ
    cpu = (
        CPU_VEHICLE * (singles + packs + procs["leader"])
        + CPU_PACKED_VEHICLE * (packed - packs)
        + procs["physics"] * (CPU_PHYSICS[0] + CPU_PHYSICS[1] * n)
        + procs["dashboard"] * (CPU_DASHBOARD[0] + CPU_DASHBOARD[1] * n)
        + CPU_LAUNCHER[0]
        + CPU_LAUNCHER[1] * n
        + (CPU_ROUTER_PER_VEHICLE * n if topo == "router" else 0.0)
    ) * rate
    nprocs = sum(procs.values())
    files = vehicles + nprocs - singles - packs  # a brief per vehicle, a log per process
    # Meshed, every process links to every other; routed, the launcher holds all links.
    links = nprocs + 1 if topo == "mesh" else (nprocs if topo == "router" else 2)
    return Demand(
        processes={r: c * k for r, c in procs.items()},
        memory={r: b * k for r, b in memory.items()},
        cpu_cores=cpu * k,
        threads=(nprocs + 1) * THREADS_PER_PROCESS * k,
        fds_per_process=BASE_FDS + links,
        disk_bytes=k * (files * DISK_BYTES_PER_PROCESS + DISK_BYTES_PER_SAMPLE * n * steps),
        realtime=t.clock == "realtime",
        vehicles=vehicles,
        pack=pack,
    )


def _gib(b: float) -> str:
    if b >= 1 << 30:
        return f"{b / (1 << 30):.2f} GiB"
    return f"{b / MiB:.0f} MiB" if b >= MiB else f"{b / 1024:.0f} KiB"


def _packed(d: Demand) -> str:
    """``; 200 vehicles in 8 processes (--pack 25)`` when packed, else nothing."""
    if d.pack <= 1:
        return ""
    procs = d.processes.get("vehicle", 0) + d.processes.get("pack", 0)
    return f"; {d.vehicles} vehicles in {procs} processes (--pack {d.pack})"


def _memory_check(d: Demand, m: Machine) -> Check:
    need = d.total_memory
    parts = ", ".join(f"{k} {_gib(v)}" for k, v in d.memory.items() if v) + _packed(d)
    data: dict[str, Any] = {
        "needed_bytes": need,
        "available_bytes": m.mem_available,
        "pack": d.pack,
        **d.memory,
    }
    if m.mem_available is None:
        return Check("memory", "ok", f"needs ~{_gib(need)} ({parts}); available unknown", data)
    text = f"needs ~{_gib(need)} ({parts}), MemAvailable {_gib(m.mem_available)}"
    if need > m.mem_available:
        return Check("memory", "FAIL", text + ": the fleet does not fit", data)
    if need > HEADROOM * m.mem_available:
        return Check("memory", "warn", text + f": over {HEADROOM:.0%} of it", data)
    return Check("memory", "ok", text, data)


def _process_check(d: Demand, m: Machine) -> Check:
    procs = ", ".join(
        f"{v} packs of {d.pack} vehicles" if k == "pack" else f"{v} {k}"
        for k, v in d.processes.items()
        if v
    )
    data: dict[str, Any] = {
        "processes": d.total_processes,
        "threads": d.threads,
        "nproc_limit": m.nproc,
        "user_threads_now": m.user_tasks,
    }
    text = f"{d.total_processes} processes ({procs or 'none spawned'}), ~{d.threads} threads"
    if m.nproc is None:
        return Check("processes", "ok", text + "; no process limit", data)
    in_use = m.user_tasks or 0
    text += f", RLIMIT_NPROC {m.nproc} with {in_use} in use"
    if d.threads + in_use > m.nproc:
        return Check("processes", "FAIL", text + ": over the limit (ulimit -u)", data)
    if d.threads + in_use > HEADROOM * m.nproc:
        return Check("processes", "warn", text + f": over {HEADROOM:.0%} of the limit", data)
    return Check("processes", "ok", text, data)


def _files_check(d: Demand, m: Machine) -> Check:
    data: dict[str, Any] = {"fds_per_process": d.fds_per_process, "nofile_limit": m.nofile}
    text = f"~{d.fds_per_process} open files per process (Zenoh links included)"
    if m.nofile is None:
        return Check("open files", "ok", text + "; no limit", data)
    text += f", RLIMIT_NOFILE {m.nofile}"
    if d.fds_per_process > m.nofile:
        return Check("open files", "FAIL", text + ": over the limit (ulimit -n)", data)
    return Check("open files", "ok", text, data)


def _cpu_check(d: Demand, m: Machine) -> Check:
    data: dict[str, Any] = {"cpu_cores_needed": d.cpu_cores, "cores": m.cores}
    text = f"~{d.cpu_cores:.2f} cores at real time, {m.cores:g} usable"
    if not d.realtime:
        return Check("cpu", "ok", text + "; lockstep runs as fast as the cores allow", data)
    if d.cpu_cores > m.cores:
        return Check(
            "cpu", "warn", text + ": realtime steps will be missed (try --clock lockstep)", data
        )
    return Check("cpu", "ok", text, data)


def _checks_of(d: Demand, m: Machine) -> list[Check]:
    return [_memory_check(d, m), _process_check(d, m), _files_check(d, m), _cpu_check(d, m)]


def _fits(checks: list[Check]) -> bool:
    """Memory, processes and open files ok, and realtime CPU within the cores."""
    return all(c.status == "ok" for c in checks)


def _candidates(vehicles: int, above: int) -> list[int]:
    """Packings worth suggesting, smallest first: round numbers, then every vehicle in one."""
    nice = [2, 3, 4, 5, 8, 10, 16, 20, 25, 32, 50, 64, 100, 128, 200, 250, 500]
    nice += [1000 * 2**i for i in range(20)]
    return sorted({k for k in nice if above < k < vehicles} | {vehicles} - {above})


def pack_suggestion(res: Resolved, plan: FleetPlan, machine: Machine) -> tuple[int, Demand] | None:
    """The smallest packing above the one asked for whose memory, processes, open files
    and realtime CPU all fit ``machine`` (with its demand); None if none does."""
    d = demand(res, plan)
    if d.vehicles < 2:
        return None
    for k in _candidates(d.vehicles, d.pack):
        trial = demand(res, replace(plan, pack=k))
        if _fits(_checks_of(trial, machine)):
            return k, trial
    return None


def _suggest(checks: list[Check], res: Resolved, plan: FleetPlan, m: Machine) -> list[Check]:
    """To every resource check that is not ok, the packing that would fit (or that none does)."""
    bad = [c for c in checks if c.status != "ok"]
    if not bad or m.mem_available is None:
        return checks
    found = pack_suggestion(res, plan, m)
    if found is None:
        tip = "; no packing fits this machine either"
    else:
        k, trial = found
        procs = trial.processes.get("vehicle", 0) + trial.processes.get("pack", 0)
        tip = (
            f"; --pack {k} fits: ~{_gib(trial.total_memory)}, "
            f"{procs} vehicle processes, ~{trial.cpu_cores:.2f} cores"
        )
    out = []
    for c in checks:
        if c.status != "ok":
            data = {**c.data, "suggested_pack": found[0] if found else None}
            c = Check(c.name, c.status, c.message + tip, data)
        out.append(c)
    return out


def resource_checks(res: Resolved, plan: FleetPlan, machine: Machine) -> list[Check]:
    """Memory, processes, open files and CPU against ``machine``; a packing that fits
    suggested on every one that does not (and a FAIL for more vehicles per process than
    the fleet has)."""
    d = demand(res, plan)
    checks = _suggest(_checks_of(d, machine), res, plan, machine)
    asked = pack_of(res, plan)
    if asked > res.topology.n:
        n = res.topology.n
        checks.append(
            Check(
                "packing",
                "FAIL",
                f"--pack {asked}: expected at most {n} vehicles per process (the fleet has {n})",
                {"pack": asked, "vehicles": n},
            )
        )
    return checks


_ENDPOINT = re.compile(r"^(?:tcp|udp|tls|quic|ws)/(\[[^\]]+\]|[^:/]+):(\d+)")

PortProbe = Callable[[str, int], str | None]


def port_checks(res: Resolved, plan: FleetPlan, probe: PortProbe = port_problem) -> list[Check]:
    """Ports the run will listen on: Zenoh listen endpoints, Rerun web and gRPC ports."""
    wanted: list[tuple[str, str, int]] = []
    for ep in plan.listen or res.scenario.zenoh.listen:
        match = _ENDPOINT.match(ep)
        if match is None:
            return [Check("ports", "warn", f"cannot read endpoint {ep!r}; not checked")]
        host, port = match.group(1).strip("[]"), int(match.group(2))
        if port:
            wanted.append((f"listen {ep}", host, port))
    if with_dashboard(res, plan):
        rs = res.scenario.rerun
        sink = plan.rerun or rs.sink
        grpc, web = plan.grpc_port or rs.grpc_port, plan.web_port or rs.web_port
        if sink == "serve":
            wanted += [("Rerun web viewer", "0.0.0.0", web), ("Rerun gRPC", "0.0.0.0", grpc)]
        elif sink == "spawn":
            wanted.append(("Rerun viewer gRPC", "0.0.0.0", grpc))
    if not wanted:
        return [Check("ports", "ok", "none fixed (the launcher picks a free loopback port)")]
    out = []
    for what, host, port in wanted:
        problem = probe(host, port)
        data = {"port": port, "host": host, "what": what}
        if problem is None:
            out.append(Check(f"port {port}", "ok", f"{what}: {host}:{port} free", data))
        else:
            out.append(Check(f"port {port}", "FAIL", f"{what}: {host}:{port} {problem}", data))
    return out


def sink_check(res: Resolved, plan: FleetPlan) -> list[Check]:
    """The dashboard's Rerun sink can work here (a display for spawn, a URL for connect)."""
    if not with_dashboard(res, plan):
        return []
    rs = res.scenario.rerun
    sink = plan.rerun or rs.sink
    try:
        check_sink(sink, plan.rerun_url or rs.url)
    except SinkError as exc:
        return [Check("rerun sink", "FAIL", str(exc), {"sink": sink})]
    return [Check("rerun sink", "ok", sink, {"sink": sink})]


def run_dir_check(res: Resolved, plan: FleetPlan) -> Check:
    """The runs folder (or the parent it will be made in) is writable and has room."""
    need = demand(res, plan).disk_bytes
    problem, checked, free = dir_problem(plan.runs_root)
    data: dict[str, Any] = {"path": str(checked), "needed_bytes": need, "free_bytes": free}
    if problem is not None:
        return Check("run directory", "FAIL", f"{plan.runs_root}: {problem}", data)
    where = str(plan.runs_root) + ("" if checked == plan.runs_root else f" (made in {checked})")
    text = f"{where} writable, needs ~{_gib(need)}"
    if free is None:
        return Check("run directory", "ok", text, data)
    text += f", {_gib(free)} free"
    if need > free:
        return Check("run directory", "FAIL", text + ": not enough disk", data)
    return Check("run directory", "ok", text, data)


def preflight(
    res: Resolved,
    plan: FleetPlan,
    machine: Machine | None = None,
    *,
    quick: bool = True,
    margins: dict[str, int | None] | None = None,
) -> list[Check]:
    """Every check, resources first; ``quick`` as for
    :func:`~rallypoint.report.design_checks.delay_checks` (``up``), full margins otherwise
    (``check``)."""
    machine = machine or Machine.probe()
    checks = resource_checks(res, plan, machine)
    checks += port_checks(res, plan)
    checks += sink_check(res, plan)
    checks.append(run_dir_check(res, plan))
    maths = design_checks(res, margins=margins, quick=quick)
    if not plan.check_delay:
        maths = [c for c in maths if not c.name.startswith("delay")]
    return checks + maths
