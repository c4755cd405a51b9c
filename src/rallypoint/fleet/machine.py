"""What this machine offers a fleet: memory, cores, file and process limits, ports, disk.

Read-only probes (nothing is created): :meth:`Machine.probe` for the numbers,
:func:`port_problem` for a port, :func:`dir_problem` for the run directory.
"""

from __future__ import annotations

import errno
import os
import resource
import socket
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Machine", "dir_problem", "mem_available", "port_problem", "usable_cores"]


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text()
    except OSError:
        return None


def mem_available() -> int | None:
    """Bytes this process can still get: /proc/meminfo MemAvailable, lowered to what a
    cgroup v2 memory limit leaves (a container's limit is the one that kills)."""
    avail: int | None = None
    text = _read("/proc/meminfo")
    for line in (text or "").splitlines():
        if line.startswith("MemAvailable:"):
            avail = int(line.split()[1]) * 1024
    limit, used = _read("/sys/fs/cgroup/memory.max"), _read("/sys/fs/cgroup/memory.current")
    if limit and used and limit.strip() != "max":
        left = int(limit) - int(used)
        avail = left if avail is None else min(avail, left)
    return avail


def usable_cores() -> float:
    """Cores this process may run on: its CPU affinity, lowered by a cgroup v2 CPU quota."""
    try:
        cores = float(len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        cores = float(os.cpu_count() or 1)
    quota = (_read("/sys/fs/cgroup/cpu.max") or "").split()
    if len(quota) == 2 and quota[0] != "max":
        cores = min(cores, int(quota[0]) / int(quota[1]))
    return cores


def _soft_limit(which: int) -> int | None:
    try:
        soft, _hard = resource.getrlimit(which)
    except (OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY else int(soft)


def _user_tasks() -> int | None:
    """Threads this user already runs (RLIMIT_NPROC counts threads, not processes)."""
    uid = os.getuid()
    total = 0
    try:
        entries = os.listdir("/proc")
    except OSError:
        return None
    for pid in entries:
        if not pid.isdigit():
            continue
        try:
            if os.stat(f"/proc/{pid}").st_uid != uid:
                continue
            total += len(os.listdir(f"/proc/{pid}/task"))
        except OSError:
            continue
    return total


@dataclass(frozen=True)
class Machine:
    """The numbers the resource checks compare against; None = unknown here."""

    mem_available: int | None
    cores: float
    nofile: int | None  # soft RLIMIT_NOFILE of this process (children inherit it)
    nproc: int | None  # soft RLIMIT_NPROC: threads of this user, all processes
    user_tasks: int | None  # threads this user runs already

    @classmethod
    def probe(cls) -> Machine:
        """This machine, now."""
        nproc = _soft_limit(resource.RLIMIT_NPROC)
        return cls(
            mem_available=mem_available(),
            cores=usable_cores(),
            nofile=_soft_limit(resource.RLIMIT_NOFILE),
            nproc=nproc,
            user_tasks=_user_tasks() if nproc is not None else None,
        )


def port_problem(host: str, port: int) -> str | None:
    """Why ``host:port`` cannot be listened on (e.g. "in use"), or None if it can.

    Binds with SO_REUSEADDR as servers do, so a port left in TIME_WAIT counts as free while
    one with a listener does not.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return "in use"
            if exc.errno == errno.EACCES:
                return "needs privileges"
            return exc.strerror or str(exc)
    return None


def dir_problem(path: Path) -> tuple[str | None, Path, int | None]:
    """Why run directories cannot be made under ``path`` (or None), the directory that
    was checked (``path`` or its nearest existing parent), and its free bytes."""
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory", probe, None
    try:
        st = os.statvfs(probe)
        free: int | None = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable", probe, free
    return None, probe, free
