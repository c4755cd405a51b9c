"""Spawn, supervise and stop child processes by pid (launcher and tests).

Children stay in our process group (so a terminal Ctrl-C reaches them too) and are
tracked by their ``Popen`` objects. Stopping escalates SIGINT -> SIGTERM -> SIGKILL, each
sent to one pid: never by name, never to a group, and only to a child that has not been
reaped yet, so a recycled pid can never be hit.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self

__all__ = ["ChildProcesses", "alive_pids", "first_of", "spawn", "stop_all", "wait_exited"]


def spawn(
    argv: Sequence[str], log_path: str | Path, env: Mapping[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """Start ``argv`` with stdout and stderr appended to ``log_path``; stdin is closed.

    ``env`` entries are added to (not replacing) this process's environment. Raises
    ``FileNotFoundError`` naming the program if it does not exist.
    """
    if not argv:
        raise ValueError("spawn: argv is empty (expected a program and its arguments)")
    path = Path(log_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    child_env = {**os.environ, **env} if env is not None else None
    with path.open("ab") as log:
        try:
            return subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=child_env,
            )
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"spawn: program not found: {argv[0]!r}") from exc


def _send(proc: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    # poll() reaps a finished child, so a pid we signal is still our unreaped child.
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)


def _wait_all(procs: Sequence[subprocess.Popen[bytes]], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        if all(p.poll() is not None for p in procs):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def stop_all(
    procs: Iterable[subprocess.Popen[bytes]], grace_s: float = 3.0
) -> dict[int, int | None]:
    """Stop every child: SIGINT, wait ``grace_s``; SIGTERM, wait ``grace_s``; SIGKILL.

    Returns ``{pid: returncode}`` (negative = killed by that signal; ``None`` only if
    even SIGKILL did not reap it within 5 s, e.g. a process stuck in the kernel).
    """
    children = list(procs)
    for sig in (signal.SIGINT, signal.SIGTERM):
        for proc in children:
            _send(proc, sig)
        if _wait_all(children, grace_s):
            break
    else:
        for proc in children:
            _send(proc, signal.SIGKILL)
        _wait_all(children, 5.0)
    return {proc.pid: proc.poll() for proc in children}


def _is_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    # The state letter follows the parenthesised command name, which may contain spaces.
    return stat[stat.rfind(")") + 2 :].startswith("Z")


def alive_pids(pids: Iterable[int]) -> set[int]:
    """The subset of ``pids`` that are running processes (zombies count as dead)."""
    alive: set[int] = set()
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        except PermissionError:
            pass  # exists, owned by someone else
        if not _is_zombie(pid):
            alive.add(pid)
    return alive


class ChildProcesses:
    """A set of children that is always stopped on exit from ``with``, even on error.

    Example::

        with ChildProcesses(grace_s=2.0) as kids:
            kids.spawn([sys.executable, "-m", "agents.vehicle", ...], "runs/x/vehicle-0.log")
            ...
    """

    def __init__(self, grace_s: float = 3.0) -> None:
        self.grace_s = grace_s
        self.procs: list[subprocess.Popen[bytes]] = []
        self.exit_codes: dict[int, int | None] = {}

    def spawn(
        self, argv: Sequence[str], log_path: str | Path, env: Mapping[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        """Spawn a child (see :func:`spawn`) and track it."""
        proc = spawn(argv, log_path, env)
        self.procs.append(proc)
        return proc

    @property
    def pids(self) -> list[int]:
        """Pids of every child spawned so far."""
        return [p.pid for p in self.procs]

    def running(self) -> list[subprocess.Popen[bytes]]:
        """Children that have not exited yet."""
        return [p for p in self.procs if p.poll() is None]

    def stop_all(self) -> dict[int, int | None]:
        """Stop every child (see :func:`stop_all`); returns and remembers exit codes."""
        self.exit_codes.update(stop_all(self.procs, self.grace_s))
        return dict(self.exit_codes)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop_all()


async def wait_exited(
    children: ChildProcesses,
    timeout_s: float,
    nudge: Callable[[], None],
    by_hand: Callable[[], list[str]] = list,
) -> None:
    """Wait up to ``timeout_s`` for every child — and every process started by hand, by its
    token — to leave on its own; ``nudge()`` (the stop) first and then every 0.5 s, for one
    that missed it. (A lockstep process lingers until it hears the stop.)"""
    deadline = time.monotonic() + timeout_s
    last = 0.0
    while True:
        if time.monotonic() - last >= 0.5:
            nudge()
            last = time.monotonic()
        if not (children.running() or by_hand()) or time.monotonic() >= deadline:
            return
        await asyncio.sleep(0.05)


async def first_of(*waits: Any) -> bool | None:
    """Await the first of several coroutines/events; True/False from a wait_for, None if an
    event fired first."""
    tasks = []
    for w in waits:
        tasks.append(asyncio.ensure_future(w.wait() if isinstance(w, asyncio.Event) else w))
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for p in pending:
        p.cancel()
    first = tasks[0]
    if first in done and not first.cancelled():
        result = first.result()
        return bool(result) if isinstance(result, bool) else None
    return None
