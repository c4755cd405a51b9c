"""The general codec: a message as a msgpack map, ``encode`` it and ``decode_map`` it back.

A payload is a msgpack map ``{"v": 1, "type": <tag>, <field>: <value>, ...}`` written in
that order. Field names on the wire are the dataclass attribute names, except velocity,
which travels as ``"vel"`` because ``"v"`` is the schema version. Float arrays of
:class:`TruthMsg` travel as msgpack bin holding little-endian IEEE-754 float64 values.
Decoding accepts nothing else: every failure is one :class:`DecodeError` with a one-line
message, never another exception type (docs/wire.md is the full specification).

Only msgpack maps here: :mod:`rallypoint.wire.codec` decodes either encoding (a fast
record, :mod:`rallypoint.wire.fast`, or a map through this module), and the fast module's
field decoders fall back on :func:`decode_map` for a payload that is not a fast record.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import msgpack

from rallypoint.wire.messages import (
    MAX_SMALL_ARRAY,
    MAX_VECTOR,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    DecodeError,
    HealthMsg,
    LinkHealth,
    Message,
    TruthMsg,
    describe,
)

__all__ = ["MAX_PAYLOAD", "decode_any_map", "decode_map", "encode", "encode_truth"]

M = TypeVar("M", bound=Message)
T = TypeVar("T")

MAX_PAYLOAD = 16 * 1024 * 1024
"""Largest payload accepted (and produced), in bytes."""

_UNPACK_LIMITS: dict[str, Any] = {
    "raw": False,
    "strict_map_key": True,
    "max_bin_len": 8 * MAX_VECTOR,
    "max_str_len": 1 << 20,
    "max_array_len": MAX_VECTOR,
    "max_map_len": 1 << 16,
    "max_ext_len": 0,  # no message uses ext types
}

ToWire = Callable[[Any], Any] | None
FromWire = Callable[[Any, str], Any] | None


def _vector_to_wire(value: tuple[float, ...]) -> bytes:
    import numpy as np  # TruthMsg only (physics, dashboard): never in a vehicle

    return np.asarray(value, dtype="<f8").tobytes()


def _vector_from_wire(raw: Any, where: str) -> Any:
    if type(raw) is not bytes or len(raw) % 8:
        raise DecodeError(f"{where}: expected bin of little-endian float64, got {describe(raw)}")
    import numpy as np

    return np.frombuffer(raw, dtype="<f8")


def _links_to_wire(value: tuple[LinkHealth, ...]) -> list[dict[str, Any]]:
    return [{name: getattr(link, name) for name, _ in LinkHealth._CHECKS} for link in value]


def _links_from_wire(raw: Any, where: str) -> Any:
    if type(raw) is not list or len(raw) > MAX_SMALL_ARRAY:
        return raw  # the HealthMsg check rejects it, before we build thousands of links
    return [_build(item, LinkHealth, f"{where}[{j}]", 0) for j, item in enumerate(raw)]


# (attribute, wire key, to_wire, from_wire) per message class, in wire order
_Spec = tuple[tuple[str, str, ToWire, FromWire], ...]
_RENAMED = {"v": "vel"}
_CONVERT: dict[tuple[type[Any], str], tuple[ToWire, FromWire]] = {
    (TruthMsg, "x"): (_vector_to_wire, _vector_from_wire),
    (TruthMsg, "v"): (_vector_to_wire, _vector_from_wire),
    (TruthMsg, "d"): (_vector_to_wire, _vector_from_wire),
    (HealthMsg, "links"): (_links_to_wire, _links_from_wire),
}


def _spec(cls: type[Any]) -> _Spec:
    return tuple(
        (attr, _RENAMED.get(attr, attr), *_CONVERT.get((cls, attr), (None, None)))
        for attr, _ in cls._CHECKS
    )


_SPECS: dict[type[Any], _Spec] = {cls: _spec(cls) for cls in (*MESSAGE_TYPES, LinkHealth)}
_BY_TAG: dict[str, type[Message]] = {cls.TYPE: cls for cls in MESSAGE_TYPES}


def encode(msg: Message) -> bytes:
    """Serialise a message to its msgpack payload.

    Raises TypeError for a non-message and ValueError if the payload would exceed
    :data:`MAX_PAYLOAD`. Messages validate themselves on construction, so this never
    produces a payload that :func:`decode` rejects.
    """
    spec = _SPECS.get(type(msg))
    if spec is None or not isinstance(msg, Message):
        raise TypeError(f"encode: expected a rallypoint.wire message, got {type(msg).__name__}")
    out: dict[str, Any] = {"v": SCHEMA_VERSION, "type": msg.TYPE}
    for attr, wire, to_wire, _ in spec:
        value = getattr(msg, attr)
        out[wire] = value if to_wire is None else to_wire(value)
    payload: bytes = msgpack.packb(out, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(
            f"encode: {type(msg).__name__} payload of {len(payload)} bytes exceeds "
            f"the {MAX_PAYLOAD}-byte limit"
        )
    return payload


def encode_truth(k: int, t: float, x: Any, v: Any, d: Any) -> bytes:
    """The payload of ``TruthMsg.from_arrays(k, t, x, v, d)``, byte for byte, straight from
    the physics's arrays (docs/wire.md, "Truth").

    The physics sends one truth per step; building the message first (a tuple of floats per
    vector, each checked) cost ~33 µs of its ~40 µs per step. Here the arrays are checked
    whole (float arrays, 1-D, equal lengths, at most MAX_VECTOR, finite; the payload within
    MAX_PAYLOAD) and packed as the general codec packs them. Anything this check does not
    pass goes the general way, which raises the same error as ever.
    """
    import numpy as np  # TruthMsg only (physics, dashboard): never in a vehicle

    def general() -> bytes:
        return encode(TruthMsg.from_arrays(k, t, x, v, d))

    floats = all(isinstance(a, np.ndarray) and a.dtype.kind == "f" for a in (x, v, d))
    plain = type(k) is int and 0 <= k < 2**63 and type(t) is float and t - t == 0.0
    if not (plain and floats):  # before any conversion: the general path's errors
        return general()
    xs, vs, ds = (np.asarray(a, dtype="<f8") for a in (x, v, d))
    n = xs.shape[0] if xs.ndim == 1 else -1
    if (
        n > MAX_VECTOR
        or vs.shape != (n,)
        or ds.shape != (n,)
        or not (np.isfinite(xs).all() and np.isfinite(vs).all() and np.isfinite(ds).all())
    ):
        return general()
    out = {
        "v": SCHEMA_VERSION,
        "type": TruthMsg.TYPE,
        "k": k,
        "t": t,
        "x": xs.tobytes(),
        "vel": vs.tobytes(),
        "d": ds.tobytes(),
    }
    payload: bytes = msgpack.packb(out, use_bin_type=True)
    return general() if len(payload) > MAX_PAYLOAD else payload  # encode's refusal


def decode_map(payload: bytes, expect: type[M]) -> M:
    """Decode and validate a msgpack payload that must hold an ``expect`` message.

    Raises :class:`DecodeError` (and nothing else) for any invalid payload, a fast record
    included (it is no msgpack: :func:`rallypoint.wire.codec.decode` reads either).
    """
    obj = _unpack(payload)
    try:
        tag = _envelope(obj)
        if tag != expect.TYPE:
            raise DecodeError(f"type: expected {expect.TYPE!r}, got {tag!r}", "type")
        return _build(obj, expect, expect.__name__, 2)
    except DecodeError:
        raise
    except Exception as exc:  # a guarantee to callers: DecodeError is the only failure
        raise unexpected(expect.__name__, exc) from None


def decode_any_map(payload: bytes) -> Message:
    """Decode and validate a msgpack payload holding any message, dispatching on ``"type"``.

    Raises :class:`DecodeError` (and nothing else) for any invalid payload.
    """
    obj = _unpack(payload)
    try:
        tag = _envelope(obj)
        cls = _BY_TAG.get(tag)
        if cls is None:
            raise DecodeError(f"type: unknown message type {tag[:40]!r}", "type")
        return _build(obj, cls, cls.__name__, 2)
    except DecodeError:
        raise
    except Exception as exc:
        raise unexpected("payload", exc) from None


def unexpected(where: str, exc: Exception) -> DecodeError:
    """The one-line DecodeError for an exception a decoder did not expect (the guarantee:
    DecodeError is the only failure)."""
    text = " ".join(str(exc).split())[:80]
    return DecodeError(f"{where}: invalid ({type(exc).__name__}: {text})")


def _unpack(payload: Any) -> Any:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError(f"payload: expected bytes, got {type(payload).__name__}", "envelope")
    size = memoryview(payload).nbytes
    if size > MAX_PAYLOAD:
        raise DecodeError(f"payload: {size} bytes exceeds the {MAX_PAYLOAD}-byte limit", "size")
    try:
        return msgpack.unpackb(payload, **_UNPACK_LIMITS)
    except Exception as exc:  # msgpack raises many types (ValueError, FormatError, ...)
        text = " ".join(str(exc).split())[:80] or type(exc).__name__
        raise DecodeError(f"payload: not msgpack ({text})", "msgpack") from None


def _envelope(obj: Any) -> str:
    if type(obj) is not dict:
        raise DecodeError(f"payload: expected a msgpack map, got {describe(obj)}", "envelope")
    if "v" not in obj:
        raise DecodeError("v: missing schema version", "version")
    version = obj["v"]
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DecodeError(f"v: unsupported schema version {describe(version)}", "version")
    tag = obj.get("type")
    if type(tag) is not str:
        raise DecodeError(f"type: expected a message type tag (str), got {describe(tag)}")
    return tag


def _build(obj: Any, cls: type[T], where: str, envelope: int) -> T:
    """Construct ``cls`` from a wire map holding its fields plus ``envelope`` extra keys."""
    if type(obj) is not dict:
        raise DecodeError(f"{where}: expected a msgpack map, got {describe(obj)}", "fields")
    spec = _SPECS[cls]
    kwargs: dict[str, Any] = {}
    for attr, wire, _, from_wire in spec:
        try:
            raw = obj[wire]
        except KeyError:
            raise DecodeError(f"{where}: missing field {wire!r}", "fields") from None
        kwargs[attr] = raw if from_wire is None else from_wire(raw, f"{where}.{attr}")
    if len(obj) != len(spec) + envelope:
        known = {wire for _, wire, _, _ in spec} | ({"v", "type"} if envelope else set())
        extra = next(key for key in obj if key not in known)
        shown = repr(extra[:40]) if isinstance(extra, str) else describe(extra)
        raise DecodeError(f"{where}: unknown field {shown}", "fields")
    return cls(**kwargs)
