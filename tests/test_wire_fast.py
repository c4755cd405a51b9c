"""The fast records of the per-step messages (wire/fast.py): exact round trips, strict
decoding, interop with the general codec both ways."""

from __future__ import annotations

import contextlib
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rallypoint.wire import fast
from rallypoint.wire.codec import decode, decode_any, encode
from rallypoint.wire.messages import (
    ControlMsg,
    DecodeError,
    EstimateMsg,
    ReferenceMsg,
    SensorMsg,
)

finite = st.floats(allow_nan=False, allow_infinity=False)
stamp = st.integers(min_value=0, max_value=2**63 - 1)
vid = st.integers(min_value=1, max_value=2**32 - 1)


@settings(max_examples=300, deadline=None)
@given(vid, stamp, finite, finite, finite, st.lists(finite, max_size=6), finite)
def test_an_estimate_round_trips_exactly_both_ways(
    vehicle: int, k: int, t: float, x: float, v: float, z: list[float], u: float
) -> None:
    msg = EstimateMsg(vehicle, k, t, x, v, tuple(z), u)
    raw = fast.encode_fast(msg)
    assert raw is not None and raw[0] == fast.FAST_TAG and raw[1] == fast.FAST_VERSION
    assert decode(raw, EstimateMsg) == msg == decode_any(raw)
    for payload in (raw, encode(msg)):  # the hot path takes either encoding
        e = fast.estimate_fields(payload, vehicle)
        assert (e.vehicle, e.k, e.t, e.x, e.v, e.z, e.u) == (vehicle, k, t, x, v, tuple(z), u)


@settings(max_examples=200, deadline=None)
@given(stamp, finite, finite, vid)
def test_scalar_records_round_trip(k: int, t: float, a: float, vehicle: int) -> None:
    for msg, fields in [
        (SensorMsg(k, t, a), fast.sensor_fields),
        (ReferenceMsg(k, t, a), fast.reference_fields),
    ]:
        raw = fast.encode_fast(msg)
        assert raw is not None and decode(raw, type(msg)) == msg
        assert fields(raw) == fields(encode(msg)) == (k, t, a)
    ctl = ControlMsg(vehicle, k, t, a)
    raw = fast.encode_fast(ctl)
    assert raw is not None and decode(raw, ControlMsg) == ctl
    assert fast.control_fields(raw) == fast.control_fields(encode(ctl)) == (vehicle, k, t, a)


def _est(**kw: object) -> bytes:
    f = {"vehicle": 2, "k": 5, "t": 0.05, "x": 1.0, "v": 2.0, "u": 0.5, "z": (0.1, 0.2)}
    f.update(kw)
    z = f.pop("z")
    assert isinstance(z, tuple)
    return struct.pack(
        f"<BBBIqddddB{len(z)}d",
        0xC1,
        1,
        2,
        f["vehicle"],
        f["k"],
        f["t"],
        f["x"],
        f["v"],
        f["u"],
        len(z),
        *z,
    )


GOOD = _est()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1", "size"),
        (GOOD[:-1], "size"),
        (GOOD + b"\x00", "size"),
        (GOOD[:1] + b"\x02" + GOOD[2:], "version"),
        (GOOD[:2] + b"\x01" + GOOD[3:], "type"),
        (_est(x=math.nan), "value"),
        (_est(z=(math.inf, 0.0)), "value"),
        (_est(t=-math.inf), "value"),
        (_est(k=-1), "value"),
        (_est(vehicle=0), "value"),
        (_est(vehicle=9), "key"),  # names another vehicle than the key it came on
    ],
)
def test_a_bad_estimate_record_is_one_decode_error(payload: bytes, reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        fast.estimate_fields(payload, 2)
    assert info.value.reason == reason, str(info.value)
    if reason != "key":
        with pytest.raises(DecodeError):
            decode(payload, EstimateMsg)


def test_a_record_of_another_type_is_refused() -> None:
    sensor = fast.pack_sensor(3, 0.03, 1.0)
    with pytest.raises(DecodeError) as info:
        decode(sensor, EstimateMsg)
    assert info.value.reason == "type"
    with pytest.raises(DecodeError):
        fast.control_fields(sensor)
    with pytest.raises(DecodeError):
        fast.sensor_fields(struct.pack("<BBBqdd", 0xC1, 1, 1, 3, 0.03, math.nan))


def test_nothing_non_finite_is_ever_sent() -> None:
    with pytest.raises(DecodeError):
        fast.pack_control(1, 0, 0.0, math.nan)
    with pytest.raises(DecodeError):
        fast.pack_estimate(1, 0, 0.0, 0.0, math.inf, (), 0.0)


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=120))
def test_arbitrary_fast_tagged_bytes_only_ever_raise_decode_error(tail: bytes) -> None:
    payload = b"\xc1" + tail
    for fn in (fast.sensor_fields, fast.control_fields, fast.reference_fields):
        with contextlib.suppress(DecodeError):
            fn(payload)
    with contextlib.suppress(DecodeError):
        fast.estimate_fields(payload, 1)
    with contextlib.suppress(DecodeError):
        decode_any(payload)
