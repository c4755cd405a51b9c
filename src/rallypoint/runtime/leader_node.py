"""The leader process: publishes the rally point x_0 for every step (docs/algorithm.md §4).

It follows its profile (square wave, steps, constant) until a command arrives on
``leader/command``; from then on it holds the commanded point. Lockstep: reference[k+1]
goes out when the physics' truth[k] is seen (the physics waits for it); realtime: at
every sample instant.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from rallypoint.runtime.briefs import LeaderBrief
from rallypoint.runtime.clock import RealtimeClock
from rallypoint.runtime.fault_script import FaultScript
from rallypoint.runtime.node_io import leader_io
from rallypoint.runtime.participant import Participant, fast_encode, lockstep_linger
from rallypoint.runtime.transport import Transport
from rallypoint.wire.messages import CommandMsg, ReferenceMsg, TruthMsg

__all__ = ["LeaderNode"]


class LeaderNode:
    """The rally-point source."""

    def __init__(
        self,
        spec: LeaderBrief,
        on_stop: Callable[[str], None] | None = None,
        transport: Transport | None = None,
    ) -> None:
        #: the network (a Zenoh session from the brief's settings unless given one)
        self.transport = transport
        self.spec = spec
        self.on_stop = on_stop
        self.run = spec.run
        self.profile = spec.profile()
        self.commanded: float | None = None
        self.commands = 0
        self._tick: asyncio.Queue[int] = asyncio.Queue()

    def x0(self, k: int) -> float:
        """The rally point for step k."""
        if self.commanded is not None:
            return self.commanded
        return self.profile.value(k * self.run.sample_period)

    def _on_command(self, msg: CommandMsg, _key: str, _now: int) -> None:
        self.commanded = msg.x0
        self.commands += 1
        print(f"leader: rally point commanded to {msg.x0:g}", flush=True)

    def _on_truth(self, msg: TruthMsg, _key: str, _now: int) -> None:
        self._tick.put_nowait(msg.k)

    async def run_async(self) -> int:
        """Run the whole mission; returns a process exit code."""
        run, ts = self.run, self.run.sample_period
        script = FaultScript(run.faults, "leader")
        async with Participant(run, "leader", 0, self.on_stop, self.transport) as part:
            io = leader_io(part.keys, self.spec)  # every key below is a declared port
            part.on(io.key("command"), CommandMsg, self._on_command)
            if run.clock == "lockstep":
                part.on(io.key("truth"), TruthMsg, self._on_truth)
            remember = 2 if run.clock == "lockstep" else 0
            put = part.publisher(io.key("reference"), remember=remember, encoder=fast_encode)
            peers = [part.peer_alive("physics")] + [
                part.peer_alive("vehicle", i) for i in self.spec.absolute
            ]
            if run.dashboard:
                peers.append(part.peer_alive("dashboard"))
            await part.ready(peers, timeout=60.0)
            start = await part.wait_start(timeout=120.0)
            if run.clock == "lockstep":
                put(ReferenceMsg(k=0, t=0.0, x0=self.x0(0)))
                sent = 0  # the newest stamp published
                while not part.stopped.is_set():
                    try:
                        k = await asyncio.wait_for(self._tick.get(), run.lockstep_resend_s)
                    except TimeoutError:
                        part.resend_recent()  # a reference lost on the way stalls everyone
                        continue
                    if k >= run.steps:
                        break
                    if k + 1 <= sent:
                        # a truth heard again (re-sent on a quiet fleet): reference k+1 is
                        # out already, and computed now it could differ (a command came
                        # since): one stamp, one value, or the receivers count a conflict
                        continue
                    sent = k + 1
                    script.check(k + 1)
                    put(ReferenceMsg(k=k + 1, t=(k + 1) * ts, x0=self.x0(k + 1)))
            else:
                clock = RealtimeClock(start.epoch_ns, ts, run.time_scale)
                for k in range(run.steps + 1):
                    await clock.sleep_until(k)
                    script.check(k)
                    put(ReferenceMsg(k=k, t=k * ts, x0=self.x0(k)))
                    if part.stopped.is_set():
                        break
            if run.clock == "lockstep":
                await lockstep_linger(part)
            await asyncio.sleep(0.2)
        return 0
