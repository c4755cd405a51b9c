"""The field checks every wire message runs, and the one error type for an invalid one.

A checker takes ``(value, where)`` and returns the value normalised (ints become floats where
a float is meant, numpy scalars and arrays plain Python values) or raises
:class:`DecodeError` naming ``where`` and what was expected. The limits bound what any one
payload may hold (docs/wire.md). :mod:`rallypoint.wire.messages` builds its message
classes from these checkers; numpy is never imported here.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from typing import Any

from rallypoint.model.errors import RallypointError

__all__ = [
    "MAX_DESIGN_DEPTH",
    "MAX_EXTRA_KEY",
    "MAX_SMALL_ARRAY",
    "MAX_TEXT",
    "MAX_VECTOR",
    "Checker",
    "DecodeError",
    "describe",
]

MAX_VECTOR = 1_000_000
"""Most vehicles a :class:`TruthMsg` may carry."""
MAX_SMALL_ARRAY = 1024
"""Most entries in ``EstimateMsg.z``, ``HealthMsg.links`` and ``HealthMsg.extra``."""
MAX_TEXT = 4096
"""Longest string field, in characters."""
MAX_EXTRA_KEY = 64
"""Longest ``HealthMsg.extra`` key, in characters."""
MAX_DESIGN_DEPTH = 16
"""Deepest nesting of maps/lists in ``DesignMsg.design`` (the design map itself is 1)."""

_INT64_MIN = -(2**63)
_INT64_MAX = 2**63 - 1  # ints stay within int64 so clients in typed languages can hold them


class DecodeError(ValueError, RallypointError):
    """A payload or field value is invalid; the message is one line naming what was wrong.

    ``reason`` is a short, stable category (``"size"``, ``"msgpack"``, ``"envelope"``,
    ``"version"``, ``"type"``, ``"fields"``, ``"value"``, ``"key"``) for counting rejects.
    """

    def __init__(self, message: str, reason: str = "value") -> None:
        super().__init__(message)
        self.reason = reason


def describe(value: object) -> str:
    """A short, single-line, recursion-safe description of a received value."""
    if isinstance(value, bool | int | float) or value is None:
        return repr(value)[:40]
    if isinstance(value, str):
        return f"str {value[:40]!r}"
    if isinstance(value, bytes | bytearray | memoryview):
        return f"bin of {len(value)} bytes"
    if isinstance(value, list | tuple):
        return f"array of {len(value)}"
    if isinstance(value, dict):
        return f"map of {len(value)}"
    return type(value).__name__


def _is_np(value: object, kind: str) -> bool:
    """Whether ``value`` is a numpy ``kind`` (``"integer"``, ``"floating"``, ``"ndarray"``,
    ``"bool_"``). numpy is never imported for this: if no one loaded it, nothing is one."""
    np_mod = sys.modules.get("numpy")
    return np_mod is not None and isinstance(value, getattr(np_mod, kind))


# --- field checkers: (value, where) -> normalised value, or raise DecodeError -------------

Checker = Callable[[Any, str], Any]


def _bad(where: str, expected: str, value: object) -> DecodeError:
    return DecodeError(f"{where}: expected {expected}, got {describe(value)}")


def _integer(value: Any, where: str, low: int, expected: str) -> int:
    if type(value) is int:
        if low <= value <= _INT64_MAX:
            return value
        raise _bad(where, expected, value)
    if isinstance(value, bool) or not (isinstance(value, int) or _is_np(value, "integer")):
        raise _bad(where, expected, value)
    return _integer(int(value), where, low, expected)


def _count(value: Any, where: str) -> int:
    return _integer(value, where, 0, "an int >= 0")


def _vehicle(value: Any, where: str) -> int:
    return _integer(value, where, 1, "a vehicle id (int >= 1)")


def _finite(value: Any, where: str) -> float:
    if type(value) is float:
        if value - value == 0.0:  # false for nan and +-inf, cheaper than math.isfinite
            return value
        raise _bad(where, "a finite float", value)
    if isinstance(value, bool) or not (
        isinstance(value, int | float) or _is_np(value, "integer") or _is_np(value, "floating")
    ):
        raise _bad(where, "a finite float", value)
    try:
        return _finite(float(value), where)
    except OverflowError:
        raise _bad(where, "a finite float", value) from None


def _nonneg(value: Any, where: str) -> float:
    out = _finite(value, where)
    if out < 0.0:
        raise _bad(where, "a finite float >= 0", value)
    return out


def _positive(value: Any, where: str) -> float:
    out = _finite(value, where)
    if out <= 0.0:
        raise _bad(where, "a finite float > 0", value)
    return out


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_TEXT:
        raise _bad(where, f"a str of at most {MAX_TEXT} characters", value)
    return str(value)


def _small_floats(value: Any, where: str) -> tuple[float, ...]:
    listy = isinstance(value, list | tuple) or _is_np(value, "ndarray")
    if not listy or len(value) > MAX_SMALL_ARRAY:
        raise _bad(where, f"an array of at most {MAX_SMALL_ARRAY} finite floats", value)
    if type(value) is tuple and all(type(x) is float and x - x == 0.0 for x in value):
        return value
    return tuple(_finite(x, f"{where}[{j}]") for j, x in enumerate(value))


def _vector(value: Any, where: str) -> tuple[float, ...]:
    import numpy as np  # TruthMsg only (physics, dashboard): never in a vehicle

    expected = f"a 1-D array of at most {MAX_VECTOR} finite floats"
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        raise _bad(where, expected, value) from None
    if arr.ndim != 1 or arr.dtype.kind not in "fiu" or arr.shape[0] > MAX_VECTOR:
        raise _bad(where, expected, value)
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr)
    if not finite.all():
        j = int(np.argmin(finite))
        raise _bad(f"{where}[{j}]", "a finite float", float(arr[j]))
    return tuple(arr.tolist())


def _extra(value: Any, where: str) -> dict[str, float | int]:
    if not isinstance(value, Mapping) or len(value) > MAX_SMALL_ARRAY:
        raise _bad(where, f"a map of at most {MAX_SMALL_ARRAY} counters", value)
    out: dict[str, float | int] = {}
    for key, item in value.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_EXTRA_KEY:
            raise _bad(f"{where} key", f"a str of 1-{MAX_EXTRA_KEY} characters", key)
        at = f"{where}[{key!r}]"
        if (isinstance(item, int) or _is_np(item, "integer")) and not isinstance(item, bool):
            out[str(key)] = _integer(item, at, _INT64_MIN, "an int64 or a finite float")
        else:
            out[str(key)] = _finite(item, at)
    return out


def _json_like(value: Any, where: str, depth: int) -> Any:
    """Normalise and check one node of a design map (JSON-like, finite, bounded depth)."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int) or _is_np(value, "integer"):
        return _integer(value, where, _INT64_MIN, "an int64")
    if isinstance(value, float) or _is_np(value, "floating"):
        return _finite(value, where)
    if isinstance(value, str):
        return _text(value, where)
    if _is_np(value, "bool_"):
        return bool(value)
    array = _is_np(value, "ndarray")
    if isinstance(value, list | tuple | Mapping) or array:
        if depth >= MAX_DESIGN_DEPTH:
            raise DecodeError(f"{where}: nesting deeper than {MAX_DESIGN_DEPTH}")
        if array:
            value = value.tolist()
        if not isinstance(value, Mapping):
            return [_json_like(x, f"{where}[{j}]", depth + 1) for j, x in enumerate(value)]
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise _bad(f"{where} key", "a str", key)
            out[str(key)] = _json_like(item, f"{where}.{key}", depth + 1)
        return out
    raise _bad(where, "null, bool, number, str, array or map", value)


def _design(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise _bad(where, "a map", value)
    out: dict[str, Any] = _json_like(value, where, 0)
    return out
