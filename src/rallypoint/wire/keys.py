"""The Zenoh key space of one fleet, as plain strings (no Zenoh import here).

Everything a run publishes lives under ``rallypoint/<fleet>``; a fleet name unique per run
keeps runs on the same network from mixing. Vehicle ids are 1-based; index 0 is reserved
for the physics and for singleton processes in liveliness keys.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import StrEnum

from rallypoint.wire.messages import DecodeError

__all__ = ["ROLES", "ROOT", "KeyKind", "Keys", "ParsedKey", "Role", "UnknownKey", "validate_fleet"]

ROOT = "rallypoint"
_FLEET_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_MAX_ID = 2**63 - 1


class KeyKind(StrEnum):
    """What a concrete key carries (see :meth:`Keys.parse`)."""

    SENSOR = "sensor"
    ESTIMATE = "estimate"
    CONTROL = "control"
    HEALTH = "health"
    REFERENCE = "reference"
    COMMAND = "command"
    TRUTH = "truth"
    PHYSICS_HEALTH = "physics_health"
    START = "start"
    STOP = "stop"
    DESIGN = "design"
    LOST = "lost"
    MEMBERS = "members"
    ALIVE = "alive"


class Role(StrEnum):
    """The process roles that hold a liveliness token under ``<prefix>/alive``."""

    VEHICLE = "vehicle"
    PHYSICS = "physics"
    LEADER = "leader"
    DASHBOARD = "dashboard"
    LAUNCHER = "launcher"


#: The roles of the processes a launcher starts, in the order it starts them: the physics
#: first (every vehicle waits for it), the dashboard last.
ROLES: tuple[str, ...] = (Role.PHYSICS, Role.LEADER, Role.VEHICLE, Role.DASHBOARD)


class UnknownKey(DecodeError):  # noqa: N818  # name fixed by the interface spec
    """A key that is not a concrete key of this fleet's key space."""

    def __init__(self, message: str) -> None:
        super().__init__(message, reason="key")


@dataclass(frozen=True, slots=True)
class ParsedKey:
    """A concrete key mapped back to its kind.

    ``vehicle`` is the vehicle id for ``vehicle/<i>/...`` keys, the index ``i`` for
    ``alive/<role>/<i>`` keys (0 for singletons), and None otherwise; ``role`` is set for
    liveliness keys only.
    """

    kind: KeyKind
    vehicle: int | None = None
    role: Role | None = None


_VEHICLE_LEAVES = {
    "sensor": KeyKind.SENSOR,
    "estimate": KeyKind.ESTIMATE,
    "control": KeyKind.CONTROL,
    "health": KeyKind.HEALTH,
}
_FIXED = {
    ("leader", "reference"): KeyKind.REFERENCE,
    ("leader", "command"): KeyKind.COMMAND,
    ("physics", "truth"): KeyKind.TRUTH,
    ("physics", "health"): KeyKind.PHYSICS_HEALTH,
    ("physics", "members"): KeyKind.MEMBERS,
    ("run", "start"): KeyKind.START,
    ("run", "stop"): KeyKind.STOP,
    ("run", "design"): KeyKind.DESIGN,
    ("run", "lost"): KeyKind.LOST,
}
_ROLES = {r.value: r for r in Role}


def validate_fleet(fleet: str) -> str:
    """Return ``fleet`` if it is 1-64 characters of ``[A-Za-z0-9_-]``, else raise ValueError."""
    if not isinstance(fleet, str) or _FLEET_RE.fullmatch(fleet) is None:
        raise ValueError(f"fleet: expected 1-64 characters from [A-Za-z0-9_-], got {fleet!r}")
    return fleet


def _index(i: int, low: int, what: str) -> int:
    if type(i) is not int or not low <= i <= _MAX_ID:
        raise ValueError(f"{what}: expected an int >= {low}, got {i!r}")
    return i


def _parse_index(text: str, low: int) -> int | None:
    # canonical decimal only ("7", never "07" or "+7"), so each id has exactly one key
    if not text.isascii() or not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        return None
    if len(text) > 19:
        return None
    value = int(text)
    return value if low <= value <= _MAX_ID else None


@dataclass(frozen=True, slots=True)
class Keys:
    """Every key and selector of one fleet, under ``rallypoint/<fleet>``."""

    fleet: str
    prefix: str = field(init=False, repr=False)

    def __post_init__(self) -> None:
        validate_fleet(self.fleet)
        object.__setattr__(self, "prefix", f"{ROOT}/{self.fleet}")

    # --- per-vehicle keys ---------------------------------------------------------------

    def sensor(self, i: int) -> str:
        """Physics -> vehicle ``i``: :class:`SensorMsg`."""
        return f"{self.prefix}/vehicle/{_index(i, 1, 'vehicle')}/sensor"

    def estimate(self, i: int) -> str:
        """Vehicle ``i`` -> neighbours and dashboard: :class:`EstimateMsg`."""
        return f"{self.prefix}/vehicle/{_index(i, 1, 'vehicle')}/estimate"

    def control(self, i: int) -> str:
        """Vehicle ``i`` -> physics: :class:`ControlMsg`."""
        return f"{self.prefix}/vehicle/{_index(i, 1, 'vehicle')}/control"

    def health(self, i: int) -> str:
        """Vehicle ``i`` -> dashboard and launcher: :class:`HealthMsg`."""
        return f"{self.prefix}/vehicle/{_index(i, 1, 'vehicle')}/health"

    def alive(self, role: str, i: int = 0) -> str:
        """Liveliness token of process ``role`` number ``i`` (0 for singletons)."""
        if role not in _ROLES:
            raise ValueError(f"role: expected one of {', '.join(_ROLES)}, got {role!r}")
        low = 1 if role == Role.VEHICLE else 0
        return f"{self.prefix}/alive/{role}/{_index(i, low, 'alive index')}"

    def ready(self, role: str, i: int = 0) -> str:
        """Readiness token: declared once the process has seen every peer it talks to."""
        alive = self.alive(role, i)
        return alive.replace(f"{self.prefix}/alive/", f"{self.prefix}/ready/", 1)

    # --- singleton keys -----------------------------------------------------------------

    @property
    def reference(self) -> str:
        """Leader -> vehicles, physics, dashboard: :class:`ReferenceMsg`."""
        return f"{self.prefix}/leader/reference"

    @property
    def command(self) -> str:
        """Anyone -> leader: :class:`CommandMsg`."""
        return f"{self.prefix}/leader/command"

    @property
    def truth(self) -> str:
        """Physics -> dashboard: :class:`TruthMsg`."""
        return f"{self.prefix}/physics/truth"

    @property
    def physics_health(self) -> str:
        """Physics -> dashboard and launcher: :class:`HealthMsg` with vehicle 0."""
        return f"{self.prefix}/physics/health"

    @property
    def start(self) -> str:
        """Launcher -> all: :class:`StartMsg`, the shared epoch."""
        return f"{self.prefix}/run/start"

    @property
    def stop(self) -> str:
        """Launcher -> all: :class:`StopMsg`."""
        return f"{self.prefix}/run/stop"

    @property
    def lost(self) -> str:
        """Launcher -> physics: :class:`LostMsg`, go on without a vehicle (``continue``)."""
        return f"{self.prefix}/run/lost"

    @property
    def members(self) -> str:
        """Physics -> all: :class:`MembersMsg`, the vehicles dropped and from which step."""
        return f"{self.prefix}/physics/members"

    @property
    def design(self) -> str:
        """Queryable answering with a :class:`DesignMsg`."""
        return f"{self.prefix}/run/design"

    # --- selectors (key expressions with wildcards) ------------------------------------

    @property
    def all_estimates(self) -> str:
        """Every vehicle's estimate."""
        return f"{self.prefix}/vehicle/*/estimate"

    @property
    def all_controls(self) -> str:
        """Every vehicle's control."""
        return f"{self.prefix}/vehicle/*/control"

    @property
    def all_health(self) -> str:
        """Every vehicle's health (the physics health is :attr:`physics_health`)."""
        return f"{self.prefix}/vehicle/*/health"

    @property
    def alive_all(self) -> str:
        """Every liveliness token of the fleet."""
        return f"{self.prefix}/alive/**"

    @property
    def ready_all(self) -> str:
        """Every readiness token of the fleet."""
        return f"{self.prefix}/ready/**"

    @property
    def everything(self) -> str:
        """Everything the fleet publishes."""
        return f"{self.prefix}/**"

    # --- parsing --------------------------------------------------------------------------

    def parse(self, key: str) -> ParsedKey:
        """Map a concrete key of this fleet back to its kind; raise :class:`UnknownKey`."""
        head = self.prefix + "/"
        if isinstance(key, str) and key.startswith(head):
            parts = key[len(head) :].split("/")
            if len(parts) == 2:
                kind = _FIXED.get((parts[0], parts[1]))
                if kind is not None:
                    return ParsedKey(kind)
            elif len(parts) == 3 and parts[0] == "vehicle":
                leaf = _VEHICLE_LEAVES.get(parts[2])
                vehicle = _parse_index(parts[1], 1)
                if leaf is not None and vehicle is not None:
                    return ParsedKey(leaf, vehicle)
            elif len(parts) == 3 and parts[0] == "alive":
                role = _ROLES.get(parts[1])
                if role is not None:
                    index = _parse_index(parts[2], 1 if role is Role.VEHICLE else 0)
                    if index is not None:
                        return ParsedKey(KeyKind.ALIVE, index, role)
        shown = repr(key[:120]) if isinstance(key, str) else type(key).__name__
        raise UnknownKey(f"key: {shown} is not a key of fleet {self.fleet!r}")
