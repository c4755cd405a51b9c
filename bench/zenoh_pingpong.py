"""Round-trip time through the rallypoint bridge between two processes over loopback.

    .venv/bin/python bench/zenoh_pingpong.py [--count 2000] [--payload 64] [--express]

The parent listens, spawns ``--pong`` as a child (stopped by pid), and for each round
trip publishes on ``<prefix>/ping`` and awaits the echo on ``<prefix>/pong``. Both sides
receive through ``rallypoint.runtime.bridge`` (zenoh thread -> asyncio loop), so the
numbers include two thread hand-overs and two asyncio wake-ups per round trip.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

from rallypoint.fleet.procs import ChildProcesses
from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohNode, ZenohSettings


async def pong(listen: str, connect: str, prefix: str, express: bool) -> None:
    """Echo every ping until SIGINT/SIGTERM."""
    async with ZenohNode(ZenohSettings(listen=(listen,), connect=(connect,))) as node:
        pub = node.publisher(f"{prefix}/pong", express=express)
        node.subscribe(f"{prefix}/ping", lambda key, payload: pub.put(payload))
        node.token(f"{prefix}/alive/pong")
        await asyncio.Event().wait()


async def ping(count: int, payload_size: int, express: bool) -> dict[str, float]:
    """Run ``count`` round trips against a child pong process; return RTT stats in µs."""
    port = free_tcp_port()
    prefix = f"rallypoint/bench-{uuid.uuid4().hex[:8]}"
    settings = ZenohSettings(listen=(loopback_endpoint(port),))
    log = Path(tempfile.gettempdir()) / f"{prefix.replace('/', '_')}-pong.log"
    argv = [sys.executable, __file__, "--pong", loopback_endpoint(free_tcp_port())]
    argv += [loopback_endpoint(port), prefix] + (["--express"] if express else [])
    with ChildProcesses(grace_s=2.0) as kids:
        kids.spawn(argv, log)
        async with ZenohNode(settings) as node:
            watcher = node.alive_watcher(f"{prefix}/alive/**")
            if not await watcher.wait_for([f"{prefix}/alive/pong"], timeout=20.0):
                raise SystemExit(f"pong child never came up; see {log}")
            waiting: asyncio.Future[bytes] | None = None

            def on_pong(key: str, data: bytes) -> None:
                if waiting is not None and not waiting.done():
                    waiting.set_result(data)

            node.subscribe(f"{prefix}/pong", on_pong)
            pub = node.publisher(f"{prefix}/ping", express=express)
            loop = asyncio.get_running_loop()
            body = b"x" * max(0, payload_size)
            rtts: list[float] = []
            for i in range(count + 200):  # the first 200 warm up (and wait for routes)
                waiting = loop.create_future()
                t0 = time.perf_counter_ns()
                pub.put(body)
                try:
                    await asyncio.wait_for(waiting, 1.0)
                except TimeoutError:
                    if i >= 200:
                        raise
                    continue
                if i >= 200:
                    rtts.append((time.perf_counter_ns() - t0) / 1e3)
    rtts.sort()
    return {
        "n": len(rtts),
        "p50_us": statistics.median(rtts),
        "p90_us": rtts[int(0.90 * len(rtts))],
        "p99_us": rtts[int(0.99 * len(rtts))],
        "max_us": rtts[-1],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--payload", type=int, default=64)
    parser.add_argument("--express", action="store_true")
    parser.add_argument("--pong", nargs=3, metavar=("LISTEN", "CONNECT", "PREFIX"))
    args = parser.parse_args()
    if args.pong:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(pong(*args.pong, express=args.express))
        return
    stats = asyncio.run(ping(args.count, args.payload, args.express))
    print(" ".join(f"{k}={v:.0f}" for k, v in stats.items()))


if __name__ == "__main__":
    main()
