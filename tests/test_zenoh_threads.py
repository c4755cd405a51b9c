"""How fleet processes use Zenoh's threads: one receive worker, thread states kept.

Each case runs in a fresh interpreter (a real subprocess with two real Zenoh sessions on
loopback), because Zenoh reads ``ZENOH_RUNTIME`` once, when its runtimes first start.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from rallypoint.runtime.session import FLEET_ZENOH_RUNTIME, use_fleet_zenoh_runtime

pytestmark = pytest.mark.timeout(60)

# Two sessions of one process talk over loopback; the script prints what it observed.
_PROBE = textwrap.dedent(
    """
    import glob, json, sys, threading, time
    import zenoh
    from rallypoint.runtime.bridge import zenoh_callback
    from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
    from rallypoint.runtime.session import use_fleet_zenoh_runtime

    if sys.argv[1] == "fleet":
        use_fleet_zenoh_runtime()
    def direct(fn):  # called on the zenoh thread itself, as rallypoint's are, but bare
        return zenoh.handlers.Callback(fn, indirect=False)

    wrap = zenoh_callback if sys.argv[2] == "kept" else direct
    end = loopback_endpoint(free_tcp_port())

    def conf(key, value):
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5(key, json.dumps([value]))
        return c

    a = zenoh.open(conf("listen/endpoints", end))
    b = zenoh.open(conf("connect/endpoints", end))
    local = threading.local()
    seen = []  # per sample: did this thread's state survive since the previous sample?
    done = threading.Event()

    def on_sample(sample):
        seen.append(getattr(local, "mark", False))
        local.mark = True
        if len(seen) == 20:
            done.set()

    sub = a.declare_subscriber("probe/x", wrap(on_sample))
    pub = b.declare_publisher("probe/x")
    # Publish once b knows of a's subscriber (a put before that reaches no one).
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            sys.exit("the publisher never matched the subscriber")
        time.sleep(0.01)
    for _ in range(20):
        pub.put(b"x")
        time.sleep(0.01)
    done.wait(10)
    comms = [open(t + "/comm").read().strip() for t in glob.glob("/proc/self/task/*")]
    sub.undeclare()
    b.close()
    a.close()
    print(json.dumps({"rx_threads": sum(c.startswith("rx-") for c in comms), "seen": seen}))
    """
)


def _probe(runtime: str, callback: str) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, runtime, callback],
        capture_output=True,
        text=True,
        timeout=45,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_fleet_processes_run_one_receive_worker() -> None:
    assert _probe("fleet", "kept")["rx_threads"] == 1
    assert _probe("default", "kept")["rx_threads"] == 2  # Zenoh's own default


def test_zenoh_callbacks_keep_their_thread_state_between_samples() -> None:
    # A bare direct callback: Python makes and discards a thread state per sample, so a
    # threading.local set in one callback is gone by the next.
    plain = _probe("fleet", "plain")["seen"]
    kept = _probe("fleet", "kept")["seen"]
    assert isinstance(plain, list) and isinstance(kept, list)
    assert len(plain) == len(kept) == 20
    assert not any(plain)
    assert kept[0] is False and all(kept[1:])


def test_a_zenoh_runtime_the_user_set_is_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 3))")
    use_fleet_zenoh_runtime()
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 3))"
    monkeypatch.delenv("ZENOH_RUNTIME")
    use_fleet_zenoh_runtime()
    assert os.environ["ZENOH_RUNTIME"] == FLEET_ZENOH_RUNTIME
