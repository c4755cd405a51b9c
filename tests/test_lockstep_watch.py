"""The lockstep watchdog both nodes run (runtime/participant.py ``lockstep_watch``), on a
real Participant over the in-memory bus (a test double): it re-sends what the node last
published on every quiet period, and after ``lockstep_timeout_s`` without progress it
gives up, naming the process and the step it stalled at."""

from __future__ import annotations

import asyncio

import pytest

from rallypoint.runtime.briefs import RunInfo
from rallypoint.runtime.memory_bus import MemoryBus
from rallypoint.runtime.participant import Participant, lockstep_watch


def _run() -> RunInfo:
    return RunInfo(
        "watch", 3, 0.01, 100, "lockstep", 1.0, {}, has_leader=False,
        lockstep_resend_s=0.02, lockstep_timeout_s=0.2,
    )  # fmt: skip


async def test_a_stalled_node_re_sends_then_gives_up_naming_the_step(
    capsys: pytest.CaptureFixture[str],
) -> None:
    bus = MemoryBus()
    heard: list[bytes] = []
    other = bus.transport("other")
    async with Participant(_run(), "vehicle", 3, None, bus.transport("v3")) as part:
        other.subscribe(part.keys.estimate(3), lambda _k, p: heard.append(p))
        put = part.raw_publisher(part.keys.estimate(3), remember=2)
        put(b"e6")
        put(b"e7")
        await asyncio.sleep(0)
        ok = await lockstep_watch(part, asyncio.Event(), lambda: 7)
    assert ok is False
    assert capsys.readouterr().out == "vehicle 3: no progress at step 7 for 0.2 s\n"
    # 0.2 s of quiet at 0.02 s each (summed in floats): the last two messages re-sent on
    # each of ~10 quiet periods before giving up, nothing else
    rounds = part.resent // 2
    assert part.resent % 2 == 0 and 9 <= rounds <= 11
    assert heard == [b"e6", b"e7"] * (1 + rounds)


async def test_progress_keeps_it_waiting_and_done_ends_it() -> None:
    bus = MemoryBus()
    async with Participant(_run(), "physics", 0, None, bus.transport("physics")) as part:
        done, step = asyncio.Event(), [0]

        async def stepping() -> None:
            for _ in range(20):  # 0.3 s of steps every 0.015 s: past the 0.2 s timeout
                await asyncio.sleep(0.015)
                step[0] += 1
            done.set()

        task = asyncio.ensure_future(stepping())
        assert await lockstep_watch(part, done, lambda: step[0]) is True
        await task
    assert part.resent == 0
