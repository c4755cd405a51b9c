"""The wire format, either encoding: ``encode`` a message to bytes, ``decode`` and validate
it back.

A payload is either a msgpack map (the general codec, :mod:`rallypoint.wire.general`:
``{"v": 1, "type": <tag>, <field>: <value>, ...}``) or, for a sensor, estimate, control or
reference, a fixed-layout fast record (:mod:`rallypoint.wire.fast`: byte 0 is 0xC1, which
no msgpack payload starts with). :func:`decode` reads either. Decoding accepts nothing
else: every failure is one :class:`DecodeError` with a one-line message, never another
exception type (docs/wire.md is the full specification).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from rallypoint.wire import fast
from rallypoint.wire.general import MAX_PAYLOAD as MAX_PAYLOAD
from rallypoint.wire.general import decode_any_map, decode_map, unexpected
from rallypoint.wire.general import encode as encode
from rallypoint.wire.general import encode_truth as encode_truth
from rallypoint.wire.keys import KeyKind
from rallypoint.wire.messages import (
    CommandMsg,
    ControlMsg,
    DecodeError,
    DesignMsg,
    EstimateMsg,
    HealthMsg,
    LostMsg,
    MembersMsg,
    Message,
    ReferenceMsg,
    SensorMsg,
    StartMsg,
    StopMsg,
    TruthMsg,
)

__all__ = [
    "MAX_PAYLOAD",
    "MAX_REJECT_KEYS",
    "MESSAGE_FOR_KIND",
    "RejectCounter",
    "decode",
    "decode_any",
    "encode",
    "encode_truth",
]

M = TypeVar("M", bound=Message)

MESSAGE_FOR_KIND: Mapping[KeyKind, type[Message]] = {
    KeyKind.SENSOR: SensorMsg,
    KeyKind.ESTIMATE: EstimateMsg,
    KeyKind.CONTROL: ControlMsg,
    KeyKind.HEALTH: HealthMsg,
    KeyKind.REFERENCE: ReferenceMsg,
    KeyKind.COMMAND: CommandMsg,
    KeyKind.TRUTH: TruthMsg,
    KeyKind.PHYSICS_HEALTH: HealthMsg,
    KeyKind.START: StartMsg,
    KeyKind.STOP: StopMsg,
    KeyKind.DESIGN: DesignMsg,
    KeyKind.LOST: LostMsg,
    KeyKind.MEMBERS: MembersMsg,
}
"""The message type each key kind carries (liveliness keys carry none)."""


def decode(payload: bytes, expect: type[M]) -> M:
    """Decode and validate a payload that must hold an ``expect`` message.

    Raises :class:`DecodeError` (and nothing else) for any invalid payload. A fast record
    (:mod:`rallypoint.wire.fast`: byte 0 is 0xC1, which no msgpack payload starts with) of
    a sensor, estimate, control or reference is decoded by its fixed layout; anything else
    by the general codec (:func:`rallypoint.wire.general.decode_map`).
    """
    if isinstance(payload, bytes | bytearray | memoryview) and payload[:1] == b"\xc1":
        return _fast(payload, expect.TYPE)  # type: ignore[return-value]
    return decode_map(payload, expect)


def decode_any(payload: bytes) -> Message:
    """Decode and validate a payload holding any message, dispatching on ``"type"``.

    Raises :class:`DecodeError` (and nothing else) for any invalid payload; fast records
    (:mod:`rallypoint.wire.fast`) included.
    """
    if isinstance(payload, bytes | bytearray | memoryview) and payload[:1] == b"\xc1":
        return _fast(payload, None)
    return decode_any_map(payload)


def _fast(payload: Any, tag: str | None) -> Message:
    """A fast record's message, of type ``tag`` (None: any); DecodeError only."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError(f"payload: expected bytes, got {type(payload).__name__}", "envelope")
    try:
        msg = fast.message(payload)
    except DecodeError:
        raise
    except Exception as exc:
        raise unexpected("payload", exc) from None
    if tag is not None and tag != msg.TYPE:
        raise DecodeError(f"type: expected {tag!r}, got {msg.TYPE!r}", "type")
    return msg


#: distinct keys :class:`RejectCounter` counts separately (the rest go under "other")
MAX_REJECT_KEYS = 64


class RejectCounter:
    """Counts rejected payloads by :attr:`DecodeError.reason`, and by key."""

    __slots__ = ("_by_key", "_counts")

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._by_key: dict[str, int] = {}

    def add(self, error: DecodeError, key: str | None = None) -> None:
        """Count one reject (on ``key``, if given: at most :data:`MAX_REJECT_KEYS` keys are
        told apart, since a wildcard subscription hears keys a sender chooses)."""
        self._counts[error.reason] = self._counts.get(error.reason, 0) + 1
        if key is not None:
            by_key = self._by_key
            if key not in by_key and len(by_key) >= MAX_REJECT_KEYS:
                key = "other"
            by_key[key] = by_key.get(key, 0) + 1

    def by_key(self) -> dict[str, int]:
        """Rejects per key (the keys given to :meth:`add`)."""
        return dict(self._by_key)

    @property
    def total(self) -> int:
        """All rejects counted so far."""
        return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        """Rejects per reason, e.g. ``{"value": 3, "msgpack": 1}``."""
        return dict(self._counts)
