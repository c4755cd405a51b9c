"""The messages processes exchange.

Every message is a frozen, slotted dataclass that validates itself on construction, so a
message object in hand is always valid: constructors normalise numbers (ints become floats
where a float is meant, numpy scalars and arrays become plain Python values) and raise
:class:`DecodeError` naming the field and what was expected. The codec builds messages
through the same constructors, so decoding and local construction share one set of rules.
The wire format itself lives in :mod:`rallypoint.wire.codec`; the field checks, the limits
and :class:`DecodeError` in :mod:`rallypoint.wire.fields` (re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from rallypoint.wire.fields import MAX_DESIGN_DEPTH as MAX_DESIGN_DEPTH
from rallypoint.wire.fields import MAX_EXTRA_KEY as MAX_EXTRA_KEY
from rallypoint.wire.fields import MAX_SMALL_ARRAY as MAX_SMALL_ARRAY
from rallypoint.wire.fields import MAX_TEXT as MAX_TEXT
from rallypoint.wire.fields import MAX_VECTOR as MAX_VECTOR
from rallypoint.wire.fields import (
    Checker,
    _bad,
    _count,
    _design,
    _extra,
    _finite,
    _nonneg,
    _positive,
    _small_floats,
    _text,
    _vector,
    _vehicle,
)
from rallypoint.wire.fields import DecodeError as DecodeError
from rallypoint.wire.fields import describe as describe

if TYPE_CHECKING:  # numpy is optional here: a vehicle process never loads it
    import numpy as np
    from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MAX_DESIGN_DEPTH",
    "MAX_EXTRA_KEY",
    "MAX_SMALL_ARRAY",
    "MAX_TEXT",
    "MAX_VECTOR",
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "CommandMsg",
    "ControlMsg",
    "DecodeError",
    "DesignMsg",
    "EstimateMsg",
    "HealthMsg",
    "LinkHealth",
    "LostMsg",
    "MembersMsg",
    "Message",
    "ReferenceMsg",
    "SensorMsg",
    "StartMsg",
    "StopMsg",
    "TruthMsg",
    "describe",
]


SCHEMA_VERSION = 1
"""The value of every payload's ``"v"`` field; any change to a schema bumps it."""


def _links(value: Any, where: str) -> tuple[LinkHealth, ...]:
    ok = isinstance(value, list | tuple) and len(value) <= MAX_SMALL_ARRAY
    if not ok or not all(type(x) is LinkHealth for x in value):
        raise _bad(where, f"an array of at most {MAX_SMALL_ARRAY} LinkHealth", value)
    return tuple(value)


# --- messages ----------------------------------------------------------------------------


class Message:
    """Base of every wire message: runs the class's field checkers after ``__init__``."""

    __slots__ = ()
    TYPE: ClassVar[str]
    """The payload's ``"type"`` tag."""
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]]

    def __post_init__(self) -> None:
        _run_checks(self, self._CHECKS)


def _run_checks(obj: object, checks: tuple[tuple[str, Checker], ...]) -> None:
    owner = type(obj).__name__
    for attr, check in checks:
        value = getattr(obj, attr)
        clean = check(value, f"{owner}.{attr}")
        if clean is not value:
            # frozen dataclass: normalising in __post_init__ is the one sanctioned write
            object.__setattr__(obj, attr, clean)


@dataclass(frozen=True, slots=True)
class SensorMsg(Message):
    """Physics -> vehicle i: its relative-output reading ``yr`` at step ``k`` (t = k·T_s)."""

    TYPE: ClassVar[str] = "sensor"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("k", _count),
        ("t", _finite),
        ("yr", _finite),
    )
    k: int
    t: float
    yr: float


@dataclass(frozen=True, slots=True)
class EstimateMsg(Message):
    """Vehicle i -> neighbours: (x̂, v̂, ẑ) stamped ``k`` and the control ``u`` of step k-1."""

    TYPE: ClassVar[str] = "estimate"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("vehicle", _vehicle),
        ("k", _count),
        ("t", _finite),
        ("x", _finite),
        ("v", _finite),
        ("z", _small_floats),
        ("u", _finite),
    )
    vehicle: int
    k: int
    t: float
    x: float
    v: float
    z: tuple[float, ...]
    u: float


@dataclass(frozen=True, slots=True)
class ControlMsg(Message):
    """Vehicle i -> physics: the control ``u`` it applies from step ``k``."""

    TYPE: ClassVar[str] = "control"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("vehicle", _vehicle),
        ("k", _count),
        ("t", _finite),
        ("u", _finite),
    )
    vehicle: int
    k: int
    t: float
    u: float


@dataclass(frozen=True, slots=True)
class ReferenceMsg(Message):
    """Leader -> vehicles with b_i = 1 and physics: the rally point ``x0`` at step ``k``."""

    TYPE: ClassVar[str] = "reference"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("k", _count),
        ("t", _finite),
        ("x0", _finite),
    )
    k: int
    t: float
    x0: float


@dataclass(frozen=True, slots=True)
class CommandMsg(Message):
    """Anyone -> leader: move the rally point to ``x0``."""

    TYPE: ClassVar[str] = "command"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (("x0", _finite),)
    x0: float


@dataclass(frozen=True, slots=True)
class TruthMsg(Message):
    """Physics -> dashboard: true position, speed and disturbance of all N vehicles.

    Index j holds vehicle j + 1. Construct from numpy arrays with :meth:`from_arrays`.
    """

    TYPE: ClassVar[str] = "truth"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("k", _count),
        ("t", _finite),
        ("x", _vector),
        ("v", _vector),
        ("d", _vector),
    )
    k: int
    t: float
    x: tuple[float, ...]
    v: tuple[float, ...]
    d: tuple[float, ...]

    def __post_init__(self) -> None:
        _run_checks(self, self._CHECKS)
        if not len(self.x) == len(self.v) == len(self.d):
            raise DecodeError(
                "TruthMsg: x, v, d must have equal lengths, got "
                f"{len(self.x)}, {len(self.v)}, {len(self.d)}"
            )

    @classmethod
    def from_arrays(cls, k: int, t: float, x: ArrayLike, v: ArrayLike, d: ArrayLike) -> TruthMsg:
        """Build from array-likes (numpy arrays of shape (N,)), checked like any field."""
        w = cls.__name__
        return cls(k, t, _vector(x, f"{w}.x"), _vector(v, f"{w}.v"), _vector(d, f"{w}.d"))

    def as_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(x, v, d)`` as float64 numpy arrays of shape (N,)."""
        import numpy as np

        return (
            np.asarray(self.x, dtype=np.float64),
            np.asarray(self.v, dtype=np.float64),
            np.asarray(self.d, dtype=np.float64),
        )


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """One input link's counters as seen by the receiving vehicle.

    ``peer`` is the sending vehicle's id, or 0 for the leader reference. Of the stamps
    the receiver's steps needed (each once): ``received`` arrived (on time or late),
    ``lost`` have not; ``late`` arrived after the step that needed them ran (also in
    ``received``); loss = lost / (received + lost). Ages (seconds) are receive time minus
    the sample time the message is stamped with.
    """

    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("peer", _count),
        ("received", _count),
        ("lost", _count),
        ("late", _count),
        ("age_p50", _finite),
        ("age_p99", _finite),
    )
    peer: int
    received: int
    lost: int
    late: int
    age_p50: float
    age_p99: float

    def __post_init__(self) -> None:
        _run_checks(self, self._CHECKS)


@dataclass(frozen=True, slots=True)
class HealthMsg(Message):
    """A process's loop timing and link counters; ``vehicle`` is 0 for the physics.

    Periods are wall-clock seconds between step starts; ``extra`` holds later counters
    (e.g. injected impairments) under free-form string keys.
    """

    TYPE: ClassVar[str] = "health"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("vehicle", _count),
        ("t", _finite),
        ("k", _count),
        ("period_p50", _nonneg),
        ("period_p99", _nonneg),
        ("period_max", _nonneg),
        ("late_steps", _count),
        ("missed_inputs", _count),
        ("links", _links),
        ("rejects", _count),
        ("extra", _extra),
    )
    vehicle: int
    t: float
    k: int
    period_p50: float
    period_p99: float
    period_max: float
    late_steps: int
    missed_inputs: int
    links: tuple[LinkHealth, ...]
    rejects: int
    extra: dict[str, float | int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class StartMsg(Message):
    """Launcher -> all: step 0 is due at wall-clock ``epoch_ns`` (``time.time_ns()``)."""

    TYPE: ClassVar[str] = "start"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("epoch_ns", _count),
        ("time_scale", _positive),
        ("sample_period", _positive),
        ("token", _text),
    )
    epoch_ns: int
    time_scale: float
    sample_period: float
    #: the run's token from the processes' briefs: who says start is this run's launcher
    token: str = ""


@dataclass(frozen=True, slots=True)
class StopMsg(Message):
    """Launcher -> all: stop now, for ``reason`` (obeyed only with the run's ``token``)."""

    TYPE: ClassVar[str] = "stop"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (("reason", _text), ("token", _text))
    reason: str
    token: str = ""


def _small_ids(value: Any, where: str) -> tuple[int, ...]:
    if not isinstance(value, list | tuple) or len(value) > MAX_SMALL_ARRAY:
        raise _bad(where, f"an array of at most {MAX_SMALL_ARRAY} vehicle ids", value)
    return tuple(_vehicle(x, f"{where}[{j}]") for j, x in enumerate(value))


def _small_counts(value: Any, where: str) -> tuple[int, ...]:
    if not isinstance(value, list | tuple) or len(value) > MAX_SMALL_ARRAY:
        raise _bad(where, f"an array of at most {MAX_SMALL_ARRAY} ints >= 0", value)
    return tuple(_count(x, f"{where}[{j}]") for j, x in enumerate(value))


@dataclass(frozen=True, slots=True)
class LostMsg(Message):
    """Launcher -> physics: go on without vehicle ``vehicle`` (``[supervision] vehicle =
    "continue"``); obeyed only with the run's ``token``."""

    TYPE: ClassVar[str] = "lost"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("vehicle", _vehicle),
        ("token", _text),
    )
    vehicle: int
    token: str = ""


@dataclass(frozen=True, slots=True)
class MembersMsg(Message):
    """Physics -> all: every vehicle dropped from the fleet so far, ``lost[i]`` from step
    ``since[i]`` on (its edges leave the graph, docs/runtime.md "Vehicle loss"); obeyed
    only with the run's ``token``. Cumulative, so a re-send or a late joiner loses nothing.
    """

    TYPE: ClassVar[str] = "members"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (
        ("lost", _small_ids),
        ("since", _small_counts),
        ("token", _text),
    )
    lost: tuple[int, ...]
    since: tuple[int, ...]
    token: str = ""

    def __post_init__(self) -> None:
        _run_checks(self, self._CHECKS)
        if len(self.lost) != len(self.since):
            raise DecodeError(
                f"MembersMsg: lost and since must have equal lengths, got {len(self.lost)} "
                f"and {len(self.since)}"
            )
        if len(set(self.lost)) != len(self.lost):
            raise DecodeError("MembersMsg.lost: a vehicle is listed twice")


@dataclass(frozen=True, slots=True)
class DesignMsg(Message):
    """The resolved design (gains, graph, ...) as a JSON-like map, for late joiners.

    Values: None, bool, int64, finite float, str, lists and str-keyed maps, nested at most
    :data:`MAX_DESIGN_DEPTH` deep. Tuples and numpy values are normalised to lists/scalars.
    """

    TYPE: ClassVar[str] = "design"
    _CHECKS: ClassVar[tuple[tuple[str, Checker], ...]] = (("design", _design),)
    design: dict[str, Any]


MESSAGE_TYPES: tuple[type[Message], ...] = (
    SensorMsg,
    EstimateMsg,
    ControlMsg,
    ReferenceMsg,
    CommandMsg,
    TruthMsg,
    HealthMsg,
    StartMsg,
    StopMsg,
    DesignMsg,
    LostMsg,
    MembersMsg,
)
"""Every message class, one per ``"type"`` tag."""
