"""Checked fast paths for the dashboard's hot decode: estimates and controls.

N estimates and N controls arrive per step. Since the fast layout (docs/wire.md, "Fast
layout") rallypoint's own processes send them as fixed-layout records: :func:`fast_estimate`
and :func:`fast_control` decode those with :mod:`rallypoint.wire.fast` (one ``struct``
unpack, validated once). A msgpack payload they accept only exactly as rallypoint writes it
— a subset of what :func:`rallypoint.wire.decode` accepts — for a third of that decoder's
cost. Anything else (None) goes through that decoder, which accepts what it may or rejects
with its reason. :func:`peek_k` reads just the step index, for downsampling.
"""

from __future__ import annotations

from typing import Any

import msgpack

from rallypoint.wire.fast import control_record, estimate_record, record_k
from rallypoint.wire.messages import DecodeError

__all__ = ["fast_control", "fast_estimate", "peek_k"]

_INT64_MAX = 2**63 - 1
_ESTIMATE_KEYS = frozenset(("v", "type", "vehicle", "k", "t", "x", "vel", "z", "u"))
_CONTROL_KEYS = frozenset(("v", "type", "vehicle", "k", "t", "u"))
_FAST = b"\xc1"  # byte 0 of a fast record (wire.fast.FAST_TAG)


def _finite(value: object) -> bool:
    return type(value) is float and value - value == 0.0


def _unpack_small(payload: bytes) -> dict[str, Any] | None:
    if len(payload) > 16_384:
        return None
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_ext_len=0)
    except Exception:
        return None
    if type(obj) is not dict:
        return None
    version = obj.get("v")
    if type(version) is not int or version != 1:
        return None
    return obj


def fast_estimate(payload: bytes) -> tuple[int, int, float, float, tuple[float, ...]] | None:
    """``(vehicle, k, x, v, z)`` of a fast estimate record or a canonical msgpack estimate,
    else None.

    The hot path of the dashboard (N estimates per step). A fast record is decoded and
    validated by :func:`rallypoint.wire.fast.estimate_record`; a msgpack payload is accepted
    only exactly as rallypoint writes it — every field present, floats as float64, finite —
    which :func:`rallypoint.wire.decode` accepts too. Anything else (None), a malformed fast
    record included, goes through that decoder, which accepts what it may or rejects with
    its reason.
    """
    if payload[:1] == _FAST:
        try:
            e = estimate_record(payload)
        except DecodeError:
            return None
        return e.vehicle, e.k, e.x, e.v, e.z
    obj = _unpack_small(payload)
    if obj is None or obj.get("type") != "estimate" or obj.keys() != _ESTIMATE_KEYS:
        return None
    vehicle, k, z = obj["vehicle"], obj["k"], obj["z"]
    if type(vehicle) is not int or not 1 <= vehicle <= _INT64_MAX:
        return None
    if type(k) is not int or not 0 <= k <= _INT64_MAX:
        return None
    x, v = obj["x"], obj["vel"]
    if not (_finite(obj["t"]) and _finite(x) and _finite(v) and _finite(obj["u"])):
        return None
    if type(z) is not list or len(z) > 1024 or not all(_finite(a) for a in z):
        return None
    return vehicle, k, x, v, tuple(z)


def fast_control(payload: bytes) -> tuple[int, int, float] | None:
    """``(vehicle, k, u)`` of a fast control record or a canonical msgpack control, else
    None (see fast_estimate)."""
    if payload[:1] == _FAST:
        try:
            vehicle, k, _t, u = control_record(payload)
        except DecodeError:
            return None
        return vehicle, k, u
    obj = _unpack_small(payload)
    if obj is None or obj.get("type") != "control" or obj.keys() != _CONTROL_KEYS:
        return None
    vehicle, k, u = obj["vehicle"], obj["k"], obj["u"]
    if type(vehicle) is not int or not 1 <= vehicle <= _INT64_MAX:
        return None
    if type(k) is not int or not 0 <= k <= _INT64_MAX:
        return None
    if not (_finite(obj["t"]) and _finite(u)):
        return None
    return vehicle, k, u


def peek_k(payload: bytes) -> int | None:
    """The step index of a payload without the full validating decode (for downsampling):
    a fast record's stamp field, or a msgpack map's ``k``."""
    if payload[:1] == _FAST:
        return record_k(payload)
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    k = obj.get("k") if isinstance(obj, dict) else None
    return k if type(k) is int else None
