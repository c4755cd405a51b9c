"""rallypoint.wire: the Zenoh key space and the msgpack message codec.

Plain strings and bytes only; the Zenoh sessions that carry them live in
``rallypoint.runtime``. The wire format is specified in ``docs/wire.md``.
"""

from rallypoint.wire.codec import (
    MAX_PAYLOAD,
    MESSAGE_FOR_KIND,
    RejectCounter,
    decode,
    decode_any,
    encode,
)
from rallypoint.wire.keys import KeyKind, Keys, ParsedKey, Role, UnknownKey, validate_fleet
from rallypoint.wire.messages import (
    MAX_VECTOR,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    CommandMsg,
    ControlMsg,
    DecodeError,
    DesignMsg,
    EstimateMsg,
    HealthMsg,
    LinkHealth,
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
    "MAX_VECTOR",
    "MESSAGE_FOR_KIND",
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "CommandMsg",
    "ControlMsg",
    "DecodeError",
    "DesignMsg",
    "EstimateMsg",
    "HealthMsg",
    "KeyKind",
    "Keys",
    "LinkHealth",
    "LostMsg",
    "MembersMsg",
    "Message",
    "ParsedKey",
    "ReferenceMsg",
    "RejectCounter",
    "Role",
    "SensorMsg",
    "StartMsg",
    "StopMsg",
    "TruthMsg",
    "UnknownKey",
    "decode",
    "decode_any",
    "encode",
    "validate_fleet",
]
