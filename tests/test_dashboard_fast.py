"""The dashboard's hot decode of the fast records (docs/wire.md, "Fast layout"): estimates
by wire's one estimate decoder (wire.fast.estimate_fields), controls by wire.fast without
the general decoder, strict as it is, the msgpack control fast path kept, and downsampling
by the stamp of a fast record before any decode."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest

from rallypoint.dashboard import ingest, layout
from rallypoint.dashboard.fast_decode import fast_control, peek_k
from rallypoint.dashboard.node import DashboardNode
from rallypoint.dashboard.readback import Recording
from rallypoint.wire import fast
from rallypoint.wire.codec import decode, encode
from rallypoint.wire.fast import pack_control, pack_estimate, pack_reference, pack_sensor
from rallypoint.wire.keys import Keys
from rallypoint.wire.messages import (
    ControlMsg,
    DecodeError,
    EstimateMsg,
    Message,
    TruthMsg,
)
from tests.test_dashboard_layout import _node

KEYS = Keys("unit")


def test_fast_records_decode_to_what_the_general_decoder_reads() -> None:
    est = pack_estimate(7, 12, 0.12, -1.5, 2.0, (0.25, -3.0), 0.5)
    e = decode(est, EstimateMsg)
    assert (e.vehicle, e.k, e.x, e.v, e.z) == (7, 12, -1.5, 2.0, (0.25, -3.0))
    ctl = pack_control(2, 3, 0.03, -0.75)
    assert fast_control(ctl) == (2, 3, -0.75)
    # the general encoding of the same control still takes the msgpack fast path
    assert fast_control(encode(ControlMsg(vehicle=2, k=3, t=0.03, u=-0.75))) == (2, 3, -0.75)


def test_the_dashboard_decodes_estimates_with_wires_one_estimate_decoder() -> None:
    # No estimate decoder of its own: a second one could accept what wire's rejects.
    assert ingest.estimate_fields is fast.estimate_fields
    est = pack_estimate(7, 12, 0.12, -1.5, 2.0, (0.25, -3.0), 0.5)
    msg = EstimateMsg(vehicle=7, k=12, t=0.12, x=-1.5, v=2.0, z=(0.25, -3.0), u=0.5)
    assert fast.estimate_fields(est, 7) == fast.estimate_fields(encode(msg), 7)


@pytest.mark.parametrize(
    "payload",
    [
        pack_estimate(7, 12, 0.1, 1.0, 2.0, (0.25,), 0.5)[:-1],  # truncated
        pack_estimate(7, 12, 0.1, 1.0, 2.0, (0.25,), 0.5) + b"\x00",  # too long
        b"\xc1\x02" + pack_estimate(7, 12, 0.1, 1.0, 2.0, (0.25,), 0.5)[2:],  # version 2
        pack_control(7, 12, 0.1, 1.0),  # a control on an estimate key
        struct.pack("<BBBIqddddBd", 0xC1, 1, 2, 0, 12, 0.1, 1.0, 2.0, 0.5, 1, 0.25),  # vehicle 0
        struct.pack("<BBBIqddddBd", 0xC1, 1, 2, 7, 12, 0.1, 1.0, 2.0, 0.5, 1, float("inf")),
        b"\xc1",
    ],
)
def test_a_malformed_fast_estimate_is_rejected_on_the_dashboard(
    tmp_path: Path, payload: bytes
) -> None:
    with pytest.raises(DecodeError):
        decode(payload, EstimateMsg)
    node = _node(tmp_path, 3)
    node.inbox.append((time.monotonic_ns(), KEYS.estimate(7), payload))
    node.tick()
    node.finish()
    assert node.counts.rejected == 1 and node.counts.logged == 0


def test_a_non_finite_fast_control_is_left_to_the_decoder_which_rejects_it() -> None:
    good = pack_control(2, 3, 0.03, -0.75)
    nan = good[:-8] + np.float64("nan").tobytes()
    assert fast_control(nan) is None and fast_control(good[:-1]) is None
    with pytest.raises(DecodeError):
        decode(nan, ControlMsg)


def test_peek_k_reads_the_stamp_of_every_fast_record_and_of_msgpack() -> None:
    assert peek_k(pack_sensor(11, 0.1, 1.0)) == 11
    assert peek_k(pack_reference(12, 0.1, 1.0)) == 12
    assert peek_k(pack_control(3, 13, 0.1, 1.0)) == 13
    assert peek_k(pack_estimate(3, 14, 0.1, 1.0, 2.0, (1.0,), 0.0)) == 14
    assert peek_k(encode(ControlMsg(vehicle=3, k=15, t=0.1, u=1.0))) == 15
    for bad in (b"\xc1", b"\xc1\x01\x09" + b"\x00" * 40, b"\xc1\x02\x03" + b"\x00" * 40):
        assert peek_k(bad) is None


def _feed_fast(node: DashboardNode, k: int, n: int, t_ns: int | None = None) -> None:
    now = time.monotonic_ns() if t_ns is None else t_ns
    x = np.arange(n, dtype=float) + k
    node.inbox.append((now, KEYS.truth, encode(TruthMsg.from_arrays(k, k * 0.02, x, x, x))))
    for i in range(1, n + 1):
        est = pack_estimate(i, k, k * 0.02, float(i) + k, 0.0, (2.0,), 0.0)
        node.inbox.append((now, KEYS.estimate(i), est))
        node.inbox.append((now, KEYS.control(i), pack_control(i, k, k * 0.02, 0.5)))


def _no_general_decode(monkeypatch: pytest.MonkeyPatch, seen: list[type[Message]]) -> None:
    real = ingest.decode

    def spy(payload: bytes, expect: type[Message]) -> Message:
        seen.append(expect)
        return real(payload, expect)

    monkeypatch.setattr(ingest, "decode", spy)


def test_fast_estimates_and_controls_are_logged_without_the_general_decoder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    n = 3
    node = _node(tmp_path, n)
    seen: list[type[Message]] = []
    _no_general_decode(monkeypatch, seen)
    for k in range(10):
        _feed_fast(node, k, n)
    wrong = pack_estimate(3, 5, 0.1, 0.0, 0.0, (1.0,), 0.0)
    node.inbox.append((time.monotonic_ns(), KEYS.estimate(2), wrong))  # id != key
    node.inbox.append((time.monotonic_ns(), KEYS.control(2), pack_control(2, 5, 0.1, 1.0)[:-2]))
    node.tick()
    node.finish()
    c = node.counts
    assert c.received == 10 * (1 + 2 * n) + 2
    assert c.logged == 10 * (1 + 2 * n)
    assert c.rejected == 2
    # the truths, and the one malformed control (the decoder says why), went the slow way
    assert sorted(t.__name__ for t in seen) == ["ControlMsg"] + ["TruthMsg"] * 10
    rec = Recording(tmp_path / "unit.rrd")
    steps, x = rec.scalars(layout.POS_EST)
    np.testing.assert_array_equal(steps, np.arange(10))
    np.testing.assert_array_equal(x[4], np.arange(1, n + 1) + 4.0)
    _, u = rec.scalars(layout.CONTROL)
    assert np.all(u == 0.5)


def test_downsampling_drops_fast_records_by_their_stamp_before_decoding(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    n = 3
    node = _node(tmp_path, n)
    old = time.monotonic_ns() - 5_000_000_000  # the samples waited 5 s: far behind
    for k in range(40):
        _feed_fast(node, k, n, old)
        node.inbox.append((old, KEYS.reference, pack_reference(k, k * 0.02, 1.0)))
    decoded: list[bytes] = []
    real = ingest.estimate_fields

    def spy(payload: bytes, vehicle: int) -> fast.EstimateFields:
        decoded.append(payload)
        return real(payload, vehicle)

    monkeypatch.setattr(ingest, "estimate_fields", spy)
    node.tick()
    node.finish()
    c = node.counts
    assert node.factor_max == 2
    assert c.received == c.logged + c.downsampled
    assert c.downsampled == 20 * (2 + 2 * n)  # odd steps: truth, reference, N + N records
    assert len(decoded) == 20 * n  # only the kept steps' estimates were decoded
    steps, _ = Recording(tmp_path / "unit.rrd").scalars(layout.POS_EST)
    assert len(steps) and np.all(steps % 2 == 0)
