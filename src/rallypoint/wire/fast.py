"""The fixed-layout fast path of the per-step messages: sensor, estimate, control, reference.

Every step carries N sensors, N estimates, N controls (and references): the general codec
(:mod:`rallypoint.wire.general`: a msgpack map, unpacked to a dict, then a validating
constructor) costs several µs per message in Python. These four travel instead as one
``struct`` record, decoded by one C call and validated once, here (docs/wire.md, "Fast
layout"):

======  =====  =================================================================
offset  type   field
======  =====  =================================================================
0       u8     0xC1, the one byte msgpack never uses: no general payload starts so
1       u8     layout version (:data:`FAST_VERSION`, 1)
2       u8     message type: 1 sensor, 2 estimate, 3 control, 4 reference
3       ...    the body, little-endian, no padding (below)
======  =====  =================================================================

sensor ``<q d d`` (k, t, yr); reference ``<q d d`` (k, t, x0); control ``<I q d d``
(vehicle, k, t, u); estimate ``<I q d d d d B`` (vehicle, k, t, x, v, u, nz) then nz float64
(ẑ); shares (type 5, a law's shares that are not an estimate, docs/laws.md) ``<I q d B``
(vehicle, k, t, n) then n float64, 1 ≤ n ≤ 255. A record is accepted only at its exact
length, with a known version and type, k ≥ 0, vehicle ≥ 1 and every float finite; anything
else is a :class:`DecodeError`. :func:`rallypoint.wire.codec.decode` decodes these records
too (it dispatches on byte 0; a shares record only through :func:`share_fields`), and the
field decoders here accept the general encoding as well (:mod:`rallypoint.wire.general`,
below this module), so a receiver takes either (mixed versions of the software
interoperate on these keys).

The id in a per-vehicle record is checked by the receiver against the id *bound at
subscription time* (:func:`estimate_fields` takes it), never re-parsed from the key.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

from rallypoint.wire.general import decode_map
from rallypoint.wire.messages import (
    MAX_SMALL_ARRAY,
    ControlMsg,
    DecodeError,
    EstimateMsg,
    Message,
    ReferenceMsg,
    SensorMsg,
)

Buffer = bytes | bytearray | memoryview

__all__ = [
    "FAST_TAG",
    "FAST_VERSION",
    "MAX_FAST_Z",
    "EstimateFields",
    "control_fields",
    "control_record",
    "encode_fast",
    "estimate_fields",
    "estimate_record",
    "estimate_shares",
    "is_fast",
    "message",
    "pack_control",
    "pack_estimate",
    "pack_reference",
    "pack_sensor",
    "pack_shares",
    "record_k",
    "reference_fields",
    "sensor_fields",
    "share_fields",
]

FAST_TAG = 0xC1
"""Byte 0 of every fast record (msgpack's "never used" byte)."""
FAST_VERSION = 1
"""Byte 1: the layout version; a receiver rejects any other (reason ``version``)."""
MAX_FAST_Z = 255
"""Most ẑ entries a fast estimate carries (one byte); a longer ẑ goes by the general codec."""
_UINT32_MAX = 2**32 - 1

SENSOR, ESTIMATE, CONTROL, REFERENCE, SHARES = 1, 2, 3, 4, 5
_NAMES = {SENSOR: "SensorMsg", ESTIMATE: "EstimateMsg", CONTROL: "ControlMsg"}
_NAMES[REFERENCE] = "ReferenceMsg"
_NAMES[SHARES] = "SharesMsg"

_SENSOR = struct.Struct("<BBBqdd")
_REFERENCE = _SENSOR
_CONTROL = struct.Struct("<BBBIqdd")
_EST_HEAD = struct.Struct("<BBBIqddddB")
_EST_BY_NZ = [struct.Struct(f"<BBBIqddddB{nz}d") for nz in range(MAX_FAST_Z + 1)]
_SHARES_HEAD = struct.Struct("<BBBIqdB")
_SHARES_BY_N = [struct.Struct(f"<BBBIqdB{n}d") for n in range(MAX_FAST_Z + 1)]


class EstimateFields(NamedTuple):
    """A neighbour's estimate as the hot path holds it: :class:`EstimateMsg`'s fields (same
    names), in a tuple (no per-field validation on construction: :func:`estimate_fields`
    validated them once)."""

    vehicle: int
    k: int
    t: float
    x: float
    v: float
    z: tuple[float, ...]
    u: float


def is_fast(payload: Buffer) -> bool:
    """Whether a payload is a fast record (byte 0 is :data:`FAST_TAG`)."""
    view = memoryview(payload)
    return view.nbytes > 0 and view.cast("B")[0] == FAST_TAG


# --- encoding ------------------------------------------------------------------------------


def _finite_or_raise(what: str, *values: float) -> None:
    acc = 0.0
    for x in values:
        acc += x - x  # 0.0 for a finite float, nan for nan and ±inf
    if acc != 0.0:
        raise DecodeError(f"{what}: expected finite floats, got {values!r}"[:200], "value")


def pack_sensor(k: int, t: float, yr: float) -> bytes:
    """A fast sensor record; DecodeError for a non-finite value (nothing invalid is sent)."""
    _finite_or_raise("SensorMsg", t, yr)
    return _SENSOR.pack(FAST_TAG, FAST_VERSION, SENSOR, k, t, yr)


def pack_reference(k: int, t: float, x0: float) -> bytes:
    """A fast reference record."""
    _finite_or_raise("ReferenceMsg", t, x0)
    return _REFERENCE.pack(FAST_TAG, FAST_VERSION, REFERENCE, k, t, x0)


def pack_control(vehicle: int, k: int, t: float, u: float) -> bytes:
    """A fast control record."""
    _finite_or_raise("ControlMsg", t, u)
    return _CONTROL.pack(FAST_TAG, FAST_VERSION, CONTROL, vehicle, k, t, u)


def pack_estimate(
    vehicle: int, k: int, t: float, x: float, v: float, z: tuple[float, ...], u: float
) -> bytes:
    """A fast estimate record (ẑ of at most :data:`MAX_FAST_Z` entries)."""
    _finite_or_raise("EstimateMsg", t, x, v, u, *z)
    nz = len(z)
    return _EST_BY_NZ[nz].pack(FAST_TAG, FAST_VERSION, ESTIMATE, vehicle, k, t, x, v, u, nz, *z)


def encode_fast(msg: Message) -> bytes | None:
    """The fast record of a sensor, estimate, control or reference message; None for any
    other message, or one the layout cannot hold (an id beyond uint32, ẑ longer than
    :data:`MAX_FAST_Z`): that one goes by the general codec."""
    cls = type(msg)
    if cls is SensorMsg:
        assert isinstance(msg, SensorMsg)
        return pack_sensor(msg.k, msg.t, msg.yr)
    if cls is EstimateMsg:
        assert isinstance(msg, EstimateMsg)
        if msg.vehicle > _UINT32_MAX or msg.k > 2**63 - 1 or len(msg.z) > MAX_FAST_Z:
            return None
        return pack_estimate(msg.vehicle, msg.k, msg.t, msg.x, msg.v, msg.z, msg.u)
    if cls is ControlMsg:
        assert isinstance(msg, ControlMsg)
        if msg.vehicle > _UINT32_MAX:
            return None
        return pack_control(msg.vehicle, msg.k, msg.t, msg.u)
    if cls is ReferenceMsg:
        assert isinstance(msg, ReferenceMsg)
        return pack_reference(msg.k, msg.t, msg.x0)
    return None


# --- decoding (fast records only) ---------------------------------------------------------


def _head(payload: Buffer, want: int, size: int) -> None:
    """Raise the DecodeError that explains why ``payload`` is not a ``want`` record."""
    view = memoryview(payload).cast("B")
    name = _NAMES.get(want, "record")
    if view.nbytes < 3 or view[0] != FAST_TAG:
        raise DecodeError(f"{name}: fast record of {view.nbytes} bytes is truncated", "size")
    if view[1] != FAST_VERSION:
        raise DecodeError(f"v: unsupported fast layout version {view[1]}", "version")
    if view[2] != want:
        raise DecodeError(f"type: expected fast {name} ({want}), got type {view[2]}", "type")
    raise DecodeError(f"{name}: fast record of {view.nbytes} bytes, expected {size}", "size")


def _bad_value(name: str, values: tuple[object, ...]) -> DecodeError:
    return DecodeError(f"{name}: expected k >= 0, vehicle >= 1, finite floats: {values!r}"[:200])


_new = tuple.__new__


def _stamped(payload: Buffer, want: int) -> tuple[int, float, float]:
    try:
        tag, ver, typ, k, t, a = _SENSOR.unpack(payload)
    except struct.error:
        _head(payload, want, _SENSOR.size)
        raise  # unreachable: _head raises
    if tag != FAST_TAG or ver != FAST_VERSION or typ != want:
        _head(payload, want, -1)
    if k < 0 or (t - t) + (a - a) != 0.0:
        raise _bad_value(_NAMES[want], (k, t, a))
    return k, t, a


def _fast_sensor(payload: Buffer) -> tuple[int, float, float]:
    return _stamped(payload, SENSOR)


def _fast_reference(payload: Buffer) -> tuple[int, float, float]:
    return _stamped(payload, REFERENCE)


def _fast_control(payload: Buffer) -> tuple[int, int, float, float]:
    try:
        tag, ver, typ, vehicle, k, t, u = _CONTROL.unpack(payload)
    except struct.error:
        _head(payload, CONTROL, _CONTROL.size)
        raise
    if tag != FAST_TAG or ver != FAST_VERSION or typ != CONTROL:
        _head(payload, CONTROL, -1)
    if vehicle < 1 or k < 0 or (t - t) + (u - u) != 0.0:
        raise _bad_value("ControlMsg", (vehicle, k, t, u))
    return vehicle, k, t, u


_EST_NZ_AT = _EST_HEAD.size - 1


def _fast_estimate(payload: Buffer) -> EstimateFields:
    nz = payload[_EST_NZ_AT] if len(payload) > _EST_NZ_AT else 0
    try:
        vals = _EST_BY_NZ[nz].unpack(payload)
    except struct.error:
        _head(payload, ESTIMATE, _EST_HEAD.size + 8 * int(nz))
        raise
    if vals[0] != FAST_TAG or vals[1] != FAST_VERSION or vals[2] != ESTIMATE:
        _head(payload, ESTIMATE, -1)
    t, x, v, u = vals[5], vals[6], vals[7], vals[8]
    z = vals[10:]
    acc = (t - t) + (x - x) + (v - v) + (u - u)
    for a in z:
        acc += a - a
    if vals[3] < 1 or vals[4] < 0 or acc != 0.0:
        raise _bad_value("EstimateMsg", vals[3:])
    fields: EstimateFields = _new(EstimateFields, (vals[3], vals[4], t, x, v, z, u))
    return fields


def estimate_record(payload: Buffer) -> EstimateFields:
    """The fields of a fast estimate record, validated (its id unchecked: the caller holds
    the key); DecodeError for anything that is not one, a msgpack payload included."""
    return _fast_estimate(payload)


def control_record(payload: Buffer) -> tuple[int, int, float, float]:
    """(vehicle, k, t, u) of a fast control record, validated (see :func:`estimate_record`)."""
    return _fast_control(payload)


_K = struct.Struct("<q")
_K_AT = {SENSOR: 3, REFERENCE: 3, CONTROL: 7, ESTIMATE: 7, SHARES: 7}


def record_k(payload: Buffer) -> int | None:
    """The stamp of a fast record of this layout version, read without validating the rest
    (for downsampling: whatever is kept is decoded in full later); None if not one."""
    view = memoryview(payload).cast("B")
    if view.nbytes < 3 or view[0] != FAST_TAG or view[1] != FAST_VERSION:
        return None
    at = _K_AT.get(view[2])
    if at is None or view.nbytes < at + 8:
        return None
    k: int = _K.unpack_from(view, at)[0]
    return k


def message(payload: Buffer) -> Message:
    """The message of a fast record (for :func:`rallypoint.wire.codec.decode` and cold paths)."""
    view = memoryview(payload).cast("B")
    typ = view[2] if view.nbytes >= 3 and view[0] == FAST_TAG else 0
    if view.nbytes >= 2 and view[0] == FAST_TAG and view[1] != FAST_VERSION:
        raise DecodeError(f"v: unsupported fast layout version {view[1]}", "version")
    if typ == SENSOR:
        k, t, yr = _fast_sensor(payload)
        return SensorMsg(k=k, t=t, yr=yr)
    if typ == REFERENCE:
        k, t, x0 = _fast_reference(payload)
        return ReferenceMsg(k=k, t=t, x0=x0)
    if typ == CONTROL:
        vehicle, k, t, u = _fast_control(payload)
        return ControlMsg(vehicle=vehicle, k=k, t=t, u=u)
    if typ == ESTIMATE:
        e = _fast_estimate(payload)
        return EstimateMsg(vehicle=e.vehicle, k=e.k, t=e.t, x=e.x, v=e.v, z=e.z, u=e.u)
    if typ == SHARES:
        raise DecodeError("type: a shares record (a law's shares): read by share_fields", "type")
    if view.nbytes < 3:
        raise DecodeError(f"payload: fast record of {view.nbytes} bytes is truncated", "size")
    raise DecodeError(f"type: unknown fast message type {typ}", "type")


# --- the hot path's decoders: either encoding, one validation ------------------------------


def _general(payload: bytes, expect: type[Message]) -> Message:
    return decode_map(payload, expect)  # the general codec: cold (interop) path


def sensor_fields(payload: bytes) -> tuple[int, float, float]:
    """(k, t, yr) of a sensor payload, fast record or general codec."""
    if payload[:1] == b"\xc1":
        try:  # _stamped inlined: this runs once per step on every vehicle
            _tag, ver, typ, k, t, yr = _SENSOR.unpack(payload)
        except struct.error:
            _head(payload, SENSOR, _SENSOR.size)
            raise
        if ver != FAST_VERSION or typ != SENSOR:
            _head(payload, SENSOR, -1)
        if k < 0 or (t - t) + (yr - yr) != 0.0:
            raise _bad_value("SensorMsg", (k, t, yr))
        return k, t, yr
    m = _general(payload, SensorMsg)
    assert isinstance(m, SensorMsg)
    return m.k, m.t, m.yr


def reference_fields(payload: bytes) -> tuple[int, float, float]:
    """(k, t, x0) of a reference payload, fast record or general codec."""
    if payload[:1] == b"\xc1":
        return _fast_reference(payload)
    m = _general(payload, ReferenceMsg)
    assert isinstance(m, ReferenceMsg)
    return m.k, m.t, m.x0


def control_fields(payload: bytes) -> tuple[int, int, float, float]:
    """(vehicle, k, t, u) of a control payload, fast record or general codec."""
    if payload[:1] == b"\xc1":
        return _fast_control(payload)
    m = _general(payload, ControlMsg)
    assert isinstance(m, ControlMsg)
    return m.vehicle, m.k, m.t, m.u


def estimate_fields(payload: bytes, vehicle: int) -> EstimateFields:
    """Vehicle ``vehicle``'s estimate (the id bound to the key at subscription), fast record
    or general codec; DecodeError (reason ``key``) if the record names another vehicle."""
    if payload[:1] == b"\xc1":
        e = _fast_estimate(payload)
    else:
        m = _general(payload, EstimateMsg)
        assert isinstance(m, EstimateMsg)
        if len(m.z) > MAX_SMALL_ARRAY:  # pragma: no cover - the codec already bounds it
            raise DecodeError("EstimateMsg.z: too long")
        e = EstimateFields(m.vehicle, m.k, m.t, m.x, m.v, m.z, m.u)
    if e.vehicle != vehicle:
        raise DecodeError(
            f"EstimateMsg.vehicle: expected {vehicle} (the key's id), got {e.vehicle}", "key"
        )
    return e


# --- a law's shares (docs/laws.md): the estimate layout, or the shares record -------------


def estimate_shares(nz: int) -> tuple[str, ...]:
    """The share names that travel in the estimate layout: ``(x, v, u, z1 … z_nz)``; a law
    whose :attr:`~rallypoint.model.law.Law.shares` are these publishes estimate records."""
    return ("x", "v", "u", *(f"z{i + 1}" for i in range(nz)))


def pack_shares(vehicle: int, k: int, t: float, values: tuple[float, ...]) -> bytes:
    """A fast shares record (1 to :data:`MAX_FAST_Z` floats); DecodeError if not finite."""
    _finite_or_raise("SharesMsg", t, *values)
    n = len(values)
    if not 1 <= n <= MAX_FAST_Z:
        raise DecodeError(f"SharesMsg: expected 1 to {MAX_FAST_Z} floats, got {n}", "size")
    return _SHARES_BY_N[n].pack(FAST_TAG, FAST_VERSION, SHARES, vehicle, k, t, n, *values)


_SHARES_N_AT = _SHARES_HEAD.size - 1


def _flat_share(
    vals: tuple[Any, ...], share: tuple[float, ...], name: str, vehicle: int
) -> tuple[int, tuple[float, ...]]:
    """(k, share) of an unpacked record (tag, version, type, vehicle, k, t, …), checked: k ≥ 0,
    vehicle ≥ 1 and the key's, t and every share float finite."""
    acc = vals[5] - vals[5]
    for a in share:
        acc += a - a
    if vals[3] < 1 or vals[4] < 0 or acc != 0.0:
        raise _bad_value(name, vals[3:])
    if vals[3] != vehicle:
        raise DecodeError(
            f"{name}.vehicle: expected {vehicle} (the key's id), got {vals[3]}", "key"
        )
    return vals[4], share


def share_fields(payload: bytes, vehicle: int, width: int) -> tuple[int, tuple[float, ...]]:
    """(k, share) of vehicle ``vehicle``'s share: an estimate record read as the flat share
    (x, v, u, ẑ…) (fast or general codec), or a shares record; DecodeError if the record
    names another vehicle (reason ``key``) or holds other than ``width`` floats."""
    if payload[:3] == b"\xc1\x01\x05":
        n = payload[_SHARES_N_AT] if len(payload) > _SHARES_N_AT else 0
        try:
            vals = _SHARES_BY_N[n].unpack(payload)
        except struct.error:
            _head(payload, SHARES, _SHARES_HEAD.size + 8 * int(n))
            raise
        k, share = _flat_share(vals, vals[7:], "SharesMsg", vehicle)
    elif payload[:3] == b"\xc1\x01\x02":  # the estimate layout, read flat: (x, v, u, ẑ…)
        nz = payload[_EST_NZ_AT] if len(payload) > _EST_NZ_AT else 0
        try:
            vals = _EST_BY_NZ[nz].unpack(payload)
        except struct.error:
            _head(payload, ESTIMATE, _EST_HEAD.size + 8 * int(nz))
            raise
        k, share = _flat_share(vals, vals[6:9] + vals[10:], "EstimateMsg", vehicle)
    else:  # the general codec (or a record that is neither: estimate_fields says why)
        e = estimate_fields(payload, vehicle)
        k, share = e.k, (e.x, e.v, e.u, *e.z)
    if len(share) != width:
        raise DecodeError(f"share: expected {width} floats, got {len(share)}", "size")
    return k, share
