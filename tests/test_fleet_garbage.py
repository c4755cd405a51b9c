"""Garbage on every fleet key during a run over Zenoh: nobody crashes, rejects are counted
per key, and the fleet's run is the reference's to the step (garbage changes nothing).

That a garbled fleet still converges over a whole run is tested on the one-process host
(tests/test_fleet_in_process.py, garbage at the transport); here what matters is the wire:
real sessions, real sprayed bytes, every process's counts in summary.json.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohSettings, open_session
from rallypoint.scenario.reference_run import reference_run
from rallypoint.wire.codec import encode
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import EstimateMsg
from tests.fleet_run import assert_no_children_left, up
from tests.host_run import resolved_up

pytestmark = pytest.mark.slow


def _garbage_keys(keys: Keys, n: int) -> list[str]:
    out = [keys.reference, keys.command, keys.truth, keys.physics_health, keys.start, keys.stop]
    for i in range(1, n + 1):
        out += [keys.sensor(i), keys.estimate(i), keys.control(i), keys.health(i)]
    return out


def _spray(port: int, fleet: str, stop: threading.Event, sent: list[int]) -> None:
    keys = Keys(fleet)
    session = open_session(
        ZenohSettings(listen=("tcp/127.0.0.1:0",), connect=(loopback_endpoint(port),))
    )
    try:
        targets = _garbage_keys(keys, 5)
        # A well-formed message on the wrong key: vehicle 3's estimate claiming to be vehicle 9.
        impostor = encode(EstimateMsg(vehicle=9, k=1, t=0.0, x=1e6, v=0.0, z=(0.0,), u=0.0))
        blobs = [b"", b"\xc1", b"\x92\x01", os.urandom(40), b"\x80", impostor]
        while not stop.is_set():
            for key in targets:
                for blob in blobs:
                    if blob is impostor and not key.endswith("/estimate"):
                        continue
                    session.put(key, blob)
                    sent[0] += 1
            time.sleep(0.01)
    finally:
        session.close()


def test_garbage_on_every_key_is_counted_and_survived(tmp_path: Path) -> None:
    port = free_tcp_port()
    fleet = f"garbage-{time.time_ns() % 10**9}"
    stop = threading.Event()
    sent = [0]
    sprayer = threading.Thread(target=_spray, args=(port, fleet, stop, sent), daemon=True)
    sprayer.start()
    try:
        run = up(
            tmp_path,
            "paper-leaderless",
            "--clock",
            "lockstep",
            "--fleet",
            fleet,
            "--listen",
            loopback_endpoint(port),
            "--duration",
            "4",
        )
    finally:
        stop.set()
        sprayer.join(timeout=10)
    s = run.summary
    assert sent[0] > 1000
    assert s["died"] == [], run.stderr
    assert set(s["exit_codes"].values()) == {0}
    # Nothing of the garbage got in: the run is the sampled reference's at every step.
    ref = reference_run(resolved_up("paper-leaderless", "--clock", "lockstep", "--duration", "4"))
    np.testing.assert_allclose(run.truth()["x"], ref.trajectory.x, rtol=0, atol=1e-9)
    assert s["rejects_total"] > 100
    for vid, v in s["processes"]["vehicles"].items():
        assert v["rejects"] > 0, f"vehicle {vid} saw no garbage"
        # counted per key: its sensor and each neighbour's estimate key (fleet-relative)
        by_key = v["rejected_by_key"]
        assert by_key.get(f"vehicle/{vid}/sensor", 0) > 0, by_key
        assert any(k.endswith("/estimate") and n > 0 for k, n in by_key.items()), by_key
        assert sum(by_key.values()) == v["rejects"]
    # the dashboard, sprayed on the truth, health and reference keys it reads, refused its
    # share and logged every genuine sample
    samples = s["dashboard"]["samples"]
    assert samples["rejected"] > 0 and samples["logged"] > 0, samples
    assert_no_children_left(s)
