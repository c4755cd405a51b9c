"""rallypoint.wire: key space, message round trips, validation and the pinned byte format."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rallypoint.wire import (
    MAX_PAYLOAD,
    MESSAGE_FOR_KIND,
    MESSAGE_TYPES,
    CommandMsg,
    ControlMsg,
    DecodeError,
    DesignMsg,
    EstimateMsg,
    HealthMsg,
    KeyKind,
    Keys,
    LinkHealth,
    LostMsg,
    MembersMsg,
    Message,
    ReferenceMsg,
    RejectCounter,
    Role,
    SensorMsg,
    StartMsg,
    StopMsg,
    TruthMsg,
    UnknownKey,
    decode,
    decode_any,
    encode,
)
from rallypoint.wire.codec import MAX_REJECT_KEYS

# --- strategies ------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
counts = st.integers(0, 2**63 - 1)
vehicles = st.integers(1, 2**63 - 1)
small_counts = st.integers(0, 10**6)


@st.composite
def truth_msgs(draw: st.DrawFn) -> TruthMsg:
    n = draw(st.integers(0, 40))
    vec = st.lists(finite, min_size=n, max_size=n).map(tuple)
    return TruthMsg(draw(counts), draw(finite), draw(vec), draw(vec), draw(vec))


links = st.builds(LinkHealth, counts, small_counts, small_counts, small_counts, finite, finite)
nonneg = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
extras = st.dictionaries(
    st.text(min_size=1, max_size=64),
    st.integers(-(2**63), 2**63 - 1) | finite,
    max_size=6,
)
health_msgs = st.builds(
    HealthMsg,
    counts,
    finite,
    counts,
    nonneg,
    nonneg,
    nonneg,
    counts,
    counts,
    st.lists(links, max_size=6).map(tuple),
    counts,
    extras,
)


def _depth(value: Any) -> int:
    if isinstance(value, list):
        return 1 + max((_depth(x) for x in value), default=0)
    if isinstance(value, dict):
        return 1 + max((_depth(x) for x in value.values()), default=0)
    return 0


json_scalars = (
    st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | finite | st.text(max_size=20)
)
json_like = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=12,
)
designs = st.dictionaries(st.text(max_size=8), json_like, max_size=5).filter(
    lambda d: _depth(d) <= 16
)

any_message: st.SearchStrategy[Message] = st.one_of(
    st.builds(SensorMsg, counts, finite, finite),
    st.builds(
        EstimateMsg,
        vehicles,
        counts,
        finite,
        finite,
        finite,
        st.lists(finite, max_size=8).map(tuple),
        finite,
    ),
    st.builds(ControlMsg, vehicles, counts, finite, finite),
    st.builds(ReferenceMsg, counts, finite, finite),
    st.builds(CommandMsg, finite),
    truth_msgs(),
    health_msgs,
    st.builds(
        StartMsg,
        counts,
        st.floats(min_value=1e-9, max_value=1e9),
        st.floats(min_value=1e-9, max_value=1e9),
    ),
    st.builds(StopMsg, st.text(max_size=200)),
    st.builds(DesignMsg, designs),
)

ESTIMATE = EstimateMsg(vehicle=3, k=42, t=4.2, x=1.5, v=-0.25, z=(0.5, -1.0), u=0.125)
SAMPLES: list[Message] = [
    SensorMsg(0, 0.0, 1.0),
    ESTIMATE,
    ControlMsg(2, 5, 0.5, -3.0),
    ReferenceMsg(5, 0.5, 25.0),
    CommandMsg(25.0),
    TruthMsg(7, 0.7, (1.0, 2.0), (0.0, -1.0), (0.5, 0.5)),
    HealthMsg(1, 2.0, 20, 0.1, 0.12, 0.2, 1, 2, (LinkHealth(2, 19, 1, 0, 0.003, 0.01),), 0),
    StartMsg(1_700_000_000_000_000_000, 1.0, 0.1),
    StopMsg("done"),
    DesignMsg({"gains": [1.0, 2.5], "graph": {"edges": [[1, 2]]}, "leader": None}),
    LostMsg(3, "tok"),
    MembersMsg((3, 5), (1001, 2400), "tok"),
]


def raw(msg: Message) -> dict[str, Any]:
    """The decoded wire map of a message, to tamper with."""
    out: dict[str, Any] = msgpack.unpackb(encode(msg), raw=False)
    return out


def pack(obj: Any) -> bytes:
    out: bytes = msgpack.packb(obj, use_bin_type=True)
    return out


# --- keys ------------------------------------------------------------------------------


def test_keys_spell_the_documented_key_space() -> None:
    keys = Keys("demo-1")
    p = "rallypoint/demo-1"
    assert keys.prefix == p
    assert keys.sensor(3) == f"{p}/vehicle/3/sensor"
    assert keys.estimate(3) == f"{p}/vehicle/3/estimate"
    assert keys.control(12) == f"{p}/vehicle/12/control"
    assert keys.health(1) == f"{p}/vehicle/1/health"
    assert keys.reference == f"{p}/leader/reference"
    assert keys.command == f"{p}/leader/command"
    assert keys.truth == f"{p}/physics/truth"
    assert keys.physics_health == f"{p}/physics/health"
    assert keys.start == f"{p}/run/start"
    assert keys.stop == f"{p}/run/stop"
    assert keys.design == f"{p}/run/design"
    assert keys.lost == f"{p}/run/lost"
    assert keys.members == f"{p}/physics/members"
    assert keys.alive("vehicle", 4) == f"{p}/alive/vehicle/4"
    assert keys.alive(Role.PHYSICS) == f"{p}/alive/physics/0"
    assert keys.alive_all == f"{p}/alive/**"
    assert keys.everything == f"{p}/**"
    assert keys.all_estimates == f"{p}/vehicle/*/estimate"
    assert keys.all_controls == f"{p}/vehicle/*/control"
    assert keys.all_health == f"{p}/vehicle/*/health"


@given(st.integers(1, 2**63 - 1))
def test_vehicle_keys_parse_back_to_kind_and_id(i: int) -> None:
    keys = Keys("fleet_A")
    for make, kind in [
        (keys.sensor, KeyKind.SENSOR),
        (keys.estimate, KeyKind.ESTIMATE),
        (keys.control, KeyKind.CONTROL),
        (keys.health, KeyKind.HEALTH),
    ]:
        parsed = keys.parse(make(i))
        assert (parsed.kind, parsed.vehicle, parsed.role) == (kind, i, None)
    alive = keys.parse(keys.alive("vehicle", i))
    assert (alive.kind, alive.vehicle, alive.role) == (KeyKind.ALIVE, i, Role.VEHICLE)


def test_singleton_keys_parse_back() -> None:
    keys = Keys("f")
    expected = {
        keys.reference: KeyKind.REFERENCE,
        keys.command: KeyKind.COMMAND,
        keys.truth: KeyKind.TRUTH,
        keys.physics_health: KeyKind.PHYSICS_HEALTH,
        keys.start: KeyKind.START,
        keys.stop: KeyKind.STOP,
        keys.design: KeyKind.DESIGN,
        keys.lost: KeyKind.LOST,
        keys.members: KeyKind.MEMBERS,
    }
    for key, kind in expected.items():
        assert keys.parse(key).kind is kind
        assert keys.parse(key).vehicle is None
    for role in Role:
        if role is not Role.VEHICLE:
            parsed = keys.parse(keys.alive(role, 0))
            assert (parsed.kind, parsed.vehicle, parsed.role) == (KeyKind.ALIVE, 0, role)
    # every kind but liveliness names the message it carries
    assert set(MESSAGE_FOR_KIND) == set(KeyKind) - {KeyKind.ALIVE}
    assert MESSAGE_FOR_KIND[KeyKind.PHYSICS_HEALTH] is HealthMsg


@pytest.mark.parametrize(
    "key",
    [
        "rallypoint/other/vehicle/1/sensor",  # another fleet
        "rallypoint/f",
        "rallypoint/f/",
        "rallypoint/f/vehicle/0/sensor",  # vehicle ids are 1-based
        "rallypoint/f/vehicle/01/sensor",  # not canonical
        "rallypoint/f/vehicle/+1/sensor",
        "rallypoint/f/vehicle/x/sensor",
        "rallypoint/f/vehicle/1/position",
        "rallypoint/f/vehicle/1/sensor/extra",
        "rallypoint/f/vehicle/*/estimate",  # a selector, not a key
        "rallypoint/f/vehicle/99999999999999999999/sensor",  # beyond int64
        "rallypoint/f/leader/x0",
        "rallypoint/f/alive/robot/1",
        "rallypoint/f/alive/vehicle/0",
        "rallypoint/f/alive/physics",
        "rallypoint/fx/run/start",
        "",
    ],
)
def test_keys_outside_the_space_raise_unknown_key(key: str) -> None:
    with pytest.raises(UnknownKey, match=r"^key: .* is not a key of fleet 'f'$") as info:
        Keys("f").parse(key)
    assert isinstance(info.value, DecodeError)
    assert info.value.reason == "key"


@pytest.mark.parametrize("fleet", ["", "a/b", "a*", "a b", "ü", "x" * 65, "a.b"])
def test_bad_fleet_names_are_rejected(fleet: str) -> None:
    with pytest.raises(ValueError, match="fleet: expected 1-64 characters"):
        Keys(fleet)
    assert Keys("x" * 64).fleet == "x" * 64


@pytest.mark.parametrize("i", [0, -1, True, 1.0, "1"])
def test_bad_vehicle_ids_in_key_builders_are_rejected(i: Any) -> None:
    with pytest.raises(ValueError, match="vehicle: expected an int >= 1"):
        Keys("f").sensor(i)
    with pytest.raises(ValueError, match="role: expected one of"):
        Keys("f").alive("robot", 1)
    with pytest.raises(ValueError, match="alive index"):
        Keys("f").alive("vehicle", 0)


# --- round trips -----------------------------------------------------------------------


@settings(max_examples=400, deadline=None)
@given(any_message)
@pytest.mark.slow
def test_every_message_round_trips(msg: Message) -> None:
    payload = encode(msg)
    assert decode(payload, type(msg)) == msg
    assert decode_any(payload) == msg
    again = decode_any(payload)
    assert type(again) is type(msg)


def test_samples_cover_every_message_type() -> None:
    assert {type(m) for m in SAMPLES} == set(MESSAGE_TYPES)
    for msg in SAMPLES:
        assert decode_any(encode(msg)) == msg


def test_truth_travels_as_little_endian_float64_bin() -> None:
    x = np.array([1.0, -2.5, 3e300])
    msg = TruthMsg.from_arrays(3, 0.3, x, np.zeros(3), np.ones(3))
    assert msg.x == (1.0, -2.5, 3e300)
    wire = raw(msg)
    assert wire["x"] == x.astype("<f8").tobytes()
    assert wire["vel"] == bytes(24)
    back = decode(encode(msg), TruthMsg)
    ax, av, ad = back.as_arrays()
    assert ax.dtype == np.float64 and ax.tolist() == x.tolist()
    assert av.tolist() == [0.0] * 3 and ad.tolist() == [1.0] * 3


def test_numpy_inputs_are_normalised_to_plain_python() -> None:
    msg = EstimateMsg(np.int64(2), np.int32(7), np.float64(0.7), 1, 2, np.array([1.0, 2.0]), 0)  # type: ignore[arg-type]
    assert type(msg.vehicle) is int and type(msg.k) is int
    assert type(msg.x) is float and msg.z == (1.0, 2.0) and type(msg.u) is float
    design = DesignMsg({"K": np.array([[1.0, 2.0]]), "n": np.int64(3), "t": (1, 2)})
    assert design.design == {"K": [[1.0, 2.0]], "n": 3, "t": [1, 2]}
    assert decode_any(encode(design)) == design


def test_third_party_ints_for_floats_are_accepted_as_floats() -> None:
    cmd = decode(pack({"v": 1, "type": "command", "x0": 25}), CommandMsg)
    assert cmd == CommandMsg(25.0) and type(cmd.x0) is float
    est = decode(
        pack(
            {"v": 1, "type": "estimate", "vehicle": 1, "k": 0, "t": 0}
            | {"x": 1, "vel": 0, "z": [0, 1], "u": -2}
        ),
        EstimateMsg,
    )
    assert est == EstimateMsg(1, 0, 0.0, 1.0, 0.0, (0.0, 1.0), -2.0)
    assert all(type(f) is float for f in (est.t, est.x, est.v, est.u, *est.z))


def test_golden_estimate_bytes_are_pinned() -> None:
    # Third-party clients rely on these exact bytes; changing them needs a new schema version.
    golden = bytes.fromhex(
        "89a17601a474797065a8657374696d617465a776656869636c6503a16b2aa174cb4010cccccccccccd"
        "a178cb3ff8000000000000a376656ccbbfd0000000000000a17a92cb3fe0000000000000cbbff00000"
        "00000000a175cb3fc0000000000000"
    )
    assert encode(ESTIMATE) == golden
    assert decode(golden, EstimateMsg) == ESTIMATE
    assert list(msgpack.unpackb(golden)) == ["v", "type", "vehicle", "k", "t", "x", "vel", "z", "u"]


def test_golden_command_bytes_are_pinned() -> None:
    assert (
        encode(CommandMsg(25.0)).hex()
        == "83a17601a474797065a7636f6d6d616e64a27830cb4039000000000000"
    )


def _tampered(msg: Message, **changes: Any) -> bytes:
    wire = raw(msg)
    for key, value in changes.items():
        if value is _DROP:
            del wire[key]
        else:
            wire[key] = value
    return pack(wire)


_DROP = object()
GOOD_TRUTH = TruthMsg(1, 0.1, (1.0, 2.0), (0.0, 0.0), (0.0, 0.0))
GOOD_HEALTH = SAMPLES[6]

BAD_PAYLOADS: list[tuple[str, bytes, str]] = [
    ("empty", b"", r"^payload: not msgpack"),
    # 0xC1, the byte msgpack never uses, starts a fast record (wire/fast.py): a truncated one
    ("reserved byte", b"\xc1", r"^payload: fast record of 1 bytes is truncated"),
    ("truncated", encode(ESTIMATE)[:-3], r"^payload: not msgpack"),
    ("trailing bytes", encode(ESTIMATE) + b"\x00", r"^payload: not msgpack"),
    ("not a map", pack([1, 2]), r"^payload: expected a msgpack map, got array of 2$"),
    ("int map key", pack({1: 2}), r"^payload: not msgpack"),
    ("ext type", pack(msgpack.ExtType(5, b"abc")), r"^payload: not msgpack"),
    ("wrong version", _tampered(ESTIMATE, v=7), r"^v: unsupported schema version 7$"),
    ("bool version", _tampered(ESTIMATE, v=True), r"^v: unsupported schema version True$"),
    ("no version", _tampered(ESTIMATE, v=_DROP), r"^v: missing schema version$"),
    ("no type", _tampered(ESTIMATE, type=_DROP), r"^type: expected a message type tag"),
    ("unknown type", _tampered(ESTIMATE, type="teleport"), r"^type: unknown message type"),
    ("nan", _tampered(ESTIMATE, x=math.nan), r"^EstimateMsg.x: expected a finite float, got nan$"),
    ("inf", _tampered(ESTIMATE, u=-math.inf), r"^EstimateMsg.u: expected a finite float, got -inf"),
    ("str for float", _tampered(ESTIMATE, t="4.2"), r"^EstimateMsg.t: expected a finite float"),
    ("bool for float", _tampered(ESTIMATE, x=True), r"^EstimateMsg.x: expected a finite float"),
    ("bool for int", _tampered(ESTIMATE, vehicle=True), r"^EstimateMsg.vehicle: expected a vehic"),
    ("float for int", _tampered(ESTIMATE, k=1.0), r"^EstimateMsg.k: expected an int >= 0, got 1.0"),
    ("negative k", _tampered(ESTIMATE, k=-1), r"^EstimateMsg.k: expected an int >= 0, got -1$"),
    ("vehicle 0", _tampered(ESTIMATE, vehicle=0), r"^EstimateMsg.vehicle: expected a vehicle id"),
    ("negative vehicle", _tampered(ESTIMATE, vehicle=-3), r"^EstimateMsg.vehicle: expected"),
    ("nan in z", _tampered(ESTIMATE, z=[0.0, math.nan]), r"^EstimateMsg.z\[1\]: expected a fini"),
    ("z not array", _tampered(ESTIMATE, z="ab"), r"^EstimateMsg.z: expected an array"),
    ("missing field", _tampered(ESTIMATE, vel=_DROP), r"^EstimateMsg: missing field 'vel'$"),
    ("extra field", _tampered(ESTIMATE, w=1.0), r"^EstimateMsg: unknown field 'w'$"),
    ("bin field key", pack(raw(ESTIMATE) | {b"w": 1}), r"^EstimateMsg: unknown field bin of 1"),
    (
        "truth lengths",
        _tampered(GOOD_TRUTH, d=np.zeros(3).tobytes()),
        r"^TruthMsg: x, v, d must have equal lengths, got 2, 2, 3$",
    ),
    ("truth bin % 8", _tampered(GOOD_TRUTH, x=bytes(12)), r"^TruthMsg.x: expected bin of little"),
    ("truth as list", _tampered(GOOD_TRUTH, x=[1.0, 2.0]), r"^TruthMsg.x: expected bin"),
    (
        "truth nan",
        _tampered(GOOD_TRUTH, vel=np.array([0.0, math.nan]).tobytes()),
        r"^TruthMsg.v\[1\]: expected a finite float, got nan$",
    ),
    (
        "link not a map",
        _tampered(GOOD_HEALTH, links=[[1, 2]]),
        r"^HealthMsg.links\[0\]: expected a msgpack map",
    ),
    (
        "link negative count",
        _tampered(GOOD_HEALTH, links=[raw(GOOD_HEALTH)["links"][0] | {"lost": -1}]),
        r"^LinkHealth.lost: expected an int >= 0, got -1$",
    ),
    ("extra bool", _tampered(GOOD_HEALTH, extra={"drops": True}), r"HealthMsg.extra\['drops'\]"),
    ("negative period", _tampered(GOOD_HEALTH, period_p99=-0.1), r"period_p99: expected a fin"),
    ("start scale 0", _tampered(SAMPLES[7], time_scale=0.0), r"time_scale: expected a finite fl"),
    ("stop not str", _tampered(StopMsg("x"), reason=b"x"), r"^StopMsg.reason: expected a str"),
    ("lost id 0", _tampered(SAMPLES[10], vehicle=0), r"^LostMsg.vehicle: expected a vehicle id"),
    ("members ragged", _tampered(SAMPLES[11], since=[1]), r"lost and since must have equal"),
    ("members twice", _tampered(SAMPLES[11], lost=[3, 3]), r"^MembersMsg.lost: a vehicle is"),
    ("members step<0", _tampered(SAMPLES[11], since=[1, -2]), r"^MembersMsg.since\[1\]: exp"),
    ("design nan", _tampered(SAMPLES[9], design={"a": [math.nan]}), r"design.a\[0\]: expected"),
    ("design bytes", _tampered(SAMPLES[9], design={"a": b"x"}), r"design.a: expected null, bo"),
    ("design list", _tampered(SAMPLES[9], design=[1]), r"^DesignMsg.design: expected a map"),
    (
        "design too deep",
        _tampered(SAMPLES[9], design={"a": [[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]}),
        r"nesting deeper than 16$",
    ),
    ("oversized", b"\x00" * (MAX_PAYLOAD + 1), r"^payload: 16777217 bytes exceeds the 1677"),
]


@pytest.mark.parametrize(
    ("name", "payload", "pattern"), BAD_PAYLOADS, ids=[b[0] for b in BAD_PAYLOADS]
)
def test_bad_payloads_raise_one_line_decode_errors(name: str, payload: bytes, pattern: str) -> None:
    with pytest.raises(DecodeError, match=pattern) as info:
        decode_any(payload)
    assert "\n" not in str(info.value)
    counter = RejectCounter()
    counter.add(info.value)
    assert counter.total == 1 and sum(counter.as_dict().values()) == 1


def test_design_depth_limit_is_exactly_sixteen() -> None:
    value: Any = 1
    for _ in range(15):
        value = [value]
    ok = DesignMsg({"a": value})  # the design map plus 15 lists: 16 levels
    assert decode_any(encode(ok)) == ok
    with pytest.raises(DecodeError, match="nesting deeper than 16"):
        DesignMsg({"a": [value]})


def test_decode_checks_the_expected_type() -> None:
    with pytest.raises(DecodeError, match=r"^type: expected 'estimate', got 'sensor'$") as info:
        decode(encode(SAMPLES[0]), EstimateMsg)
    assert info.value.reason == "type"


def test_invalid_construction_raises_decode_error_naming_the_field() -> None:
    with pytest.raises(DecodeError, match=r"^ControlMsg.u: expected a finite float, got nan$"):
        ControlMsg(1, 0, 0.0, math.nan)
    with pytest.raises(DecodeError, match=r"^TruthMsg: x, v, d must have equal lengths"):
        TruthMsg.from_arrays(0, 0.0, np.zeros(2), np.zeros(2), np.zeros(1))
    with pytest.raises(DecodeError, match=r"^TruthMsg.x: expected a 1-D array"):
        TruthMsg.from_arrays(0, 0.0, np.zeros((2, 2)), np.zeros(2), np.zeros(2))
    with pytest.raises(TypeError, match=r"^encode: expected a rallypoint\.wire message, got dict$"):
        encode({"v": 1})  # type: ignore[arg-type]


def test_reject_counter_counts_by_reason_and_by_key() -> None:
    counter = RejectCounter()
    payloads = [b"\xc1", b"", _tampered(ESTIMATE, x=math.nan), _tampered(ESTIMATE, v=2)]
    for i, payload in enumerate(payloads):
        try:
            decode(payload, EstimateMsg)
        except DecodeError as exc:
            counter.add(exc, f"key/{i % 2}")
    # b"\xc1" is a truncated fast record (wire/fast.py), b"" not msgpack
    assert counter.as_dict() == {"size": 1, "msgpack": 1, "value": 1, "version": 1}
    assert counter.total == 4
    assert counter.by_key() == {"key/0": 2, "key/1": 2}


def test_reject_counter_tells_a_bounded_number_of_keys_apart() -> None:
    counter = RejectCounter()
    for i in range(MAX_REJECT_KEYS + 10):
        counter.add(DecodeError("x"), f"k{i}")
    by_key = counter.by_key()
    assert len(by_key) == MAX_REJECT_KEYS + 1 and by_key["other"] == 10


@settings(max_examples=1000, deadline=None)  # a loaded host: time is not the property
@given(st.binary(max_size=200))
def test_arbitrary_bytes_only_ever_raise_decode_error(payload: bytes) -> None:
    try:
        msg = decode_any(payload)
    except DecodeError:
        return
    assert isinstance(msg, Message)  # astronomically unlikely, but valid if it happens


@settings(max_examples=1000, deadline=None)  # a loaded host: time is not the property
@given(st.sampled_from(SAMPLES), st.data())
@pytest.mark.slow
def test_mutated_payloads_only_ever_raise_decode_error(msg: Message, data: st.DataObject) -> None:
    payload = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        j = data.draw(st.integers(0, len(payload) - 1))
        payload[j] = data.draw(st.integers(0, 255))
    try:
        back = decode_any(bytes(payload))
    except DecodeError:
        return
    assert isinstance(back, Message)  # a mutation may still be a valid message (a flipped digit)


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=24),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=10,
)


@settings(max_examples=1000, deadline=None)  # a loaded host: time is not the property
@given(st.sampled_from(SAMPLES), st.data())
@pytest.mark.slow
def test_arbitrary_field_values_only_ever_raise_decode_error(
    msg: Message, data: st.DataObject
) -> None:
    wire = raw(msg)
    field_name = data.draw(st.sampled_from(sorted(wire)))
    wire[field_name] = data.draw(msgpack_values)
    assume(wire != raw(msg))
    try:
        back = decode_any(pack(wire))
    except DecodeError:
        return
    assert isinstance(back, Message)


# --- encode_truth: the physics's truth straight from its arrays ---------------------------


@settings(max_examples=200, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**63 - 1),
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=0, max_value=40),
    st.integers(min_value=0, max_value=2**32 - 1),
)
def test_encode_truth_gives_the_general_codecs_bytes(k: int, t: float, n: int, seed: int) -> None:
    from rallypoint.wire.codec import encode_truth

    rng = np.random.default_rng(seed)
    state = rng.normal(scale=1e3, size=(n, 4))  # x, v as the physics holds them: views
    x, v, d = state[:, 0], state[:, 1], state[:, 2:] @ np.array([1.0, -0.5])
    assert encode_truth(k, t, x, v, d) == encode(TruthMsg.from_arrays(k, t, x, v, d))
    assert decode(encode_truth(k, t, x, v, d), TruthMsg) == TruthMsg.from_arrays(k, t, x, v, d)


@pytest.mark.parametrize(
    ("x", "v", "d", "error"),
    [
        ([0.0, math.nan], [0.0, 0.0], [0.0, 0.0], r"^TruthMsg.x\[1\]: expected a finite float"),
        ([0.0, 0.0], [0.0, math.inf], [0.0, 0.0], r"^TruthMsg.v\[1\]: expected a finite float"),
        ([0.0, 0.0], [0.0, 0.0], [0.0], r"^TruthMsg: x, v, d must have equal lengths"),
        ([[0.0]], [0.0], [0.0], r"^TruthMsg.x: expected a 1-D array"),
        ([True, False], [0.0, 0.0], [0.0, 0.0], r"^TruthMsg.x: expected a 1-D array"),
        (["a", "b"], [0.0, 0.0], [0.0, 0.0], r"^TruthMsg.x: expected a 1-D array"),
        ([1 + 1j, 2.0], [0.0, 0.0], [0.0, 0.0], r"^TruthMsg.x: expected a 1-D array"),
    ],
)
def test_encode_truth_refuses_what_the_message_refuses(
    x: list[float], v: list[float], d: list[float], error: str
) -> None:
    from rallypoint.wire.codec import encode_truth

    arrays = [np.asarray(a) for a in (x, v, d)]
    with pytest.raises(DecodeError, match=error):
        TruthMsg.from_arrays(1, 0.1, *arrays)
    with pytest.raises(DecodeError, match=error):
        encode_truth(1, 0.1, *arrays)


@pytest.mark.slow
def test_encode_truth_keeps_the_payload_limit_and_non_array_errors() -> None:
    from rallypoint.wire.codec import encode_truth

    n = 700_000  # 3 x 8 x n bytes: just over MAX_PAYLOAD
    big = np.zeros(n)
    with pytest.raises(ValueError, match=r"^encode: TruthMsg payload of \d+ bytes exceeds"):
        encode(TruthMsg.from_arrays(1, 0.1, big, big, big))
    with pytest.raises(ValueError, match=r"^encode: TruthMsg payload of \d+ bytes exceeds"):
        encode_truth(1, 0.1, big, big, big)
    for bad in ({"a": 1}, [[1.0], [1.0, 2.0]]):  # not arrays at all: the message's error
        with pytest.raises(DecodeError, match=r"^TruthMsg.x: expected a 1-D array"):
            encode_truth(1, 0.1, bad, np.zeros(2), np.zeros(2))
