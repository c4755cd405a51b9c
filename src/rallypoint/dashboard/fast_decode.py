"""Checked fast paths for the dashboard's hot decode of controls, and the stamp peek.

N controls arrive per step (and N estimates, which the dashboard decodes with wire's one
estimate decoder, :func:`rallypoint.wire.fast.estimate_fields`). Since the fast layout
(docs/wire.md, "Fast layout") rallypoint's own processes send them as fixed-layout records:
:func:`fast_control` decodes those with :mod:`rallypoint.wire.fast` (one ``struct`` unpack,
validated once). A msgpack payload it accepts only exactly as rallypoint writes it — a
subset of what :func:`rallypoint.wire.decode` accepts — for a third of that decoder's cost.
Anything else (None) goes through that decoder, which accepts what it may or rejects with
its reason. :func:`peek_k` reads just the step index, for downsampling.
"""

from __future__ import annotations

from typing import Any

import msgpack

from rallypoint.wire.fast import control_record, record_k
from rallypoint.wire.messages import DecodeError

__all__ = ["fast_control", "peek_k"]

_INT64_MAX = 2**63 - 1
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


def fast_control(payload: bytes) -> tuple[int, int, float] | None:
    """``(vehicle, k, u)`` of a fast control record or a canonical msgpack control (every
    field present, floats as float64, finite), else None: a malformed fast record included,
    which the general decoder then rejects with its reason."""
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
