"""A small declarative validator for parsed TOML: typed getters that name the bad key.

Every check raises :class:`ConfigError` with the dotted key of the value and a phrase
saying what was expected, so section parsers in :mod:`rallypoint.scenario.load` read as a
list of declarations (``t.number("r_c", 1.0, gt=0)``) rather than nested ``isinstance``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from rallypoint.scenario.durations import DurationError, parse_duration
from rallypoint.scenario.errors import ConfigError

__all__ = [
    "Table",
    "check_symmetric",
    "describe",
    "join_key",
    "plural",
    "range_text",
    "to_duration",
    "to_integer",
    "to_list",
    "to_matrix",
    "to_number",
    "to_numbers",
    "vehicle_id",
]


def describe(value: object) -> str:
    """A short human description of a TOML value for the ``got`` part of an error."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return "an empty array" if not value else f"an array of {plural(len(value), 'item')}"
    return type(value).__name__


def join_key(parent: str, key: str) -> str:
    """Dotted path of ``key`` inside ``parent`` (``""`` is the top level)."""
    return f"{parent}.{key}" if parent else key


def range_text(
    what: str, gt: float | None, ge: float | None, lt: float | None, le: float | None
) -> str:
    """``"a number > 0"``, ``"a number in [0, 1)"`` ... for the bounds given."""
    low = f"{'(' if gt is not None else '['}{_fmt(gt if gt is not None else ge)}"
    high = f"{_fmt(lt if lt is not None else le)}{')' if lt is not None else ']'}"
    if (gt is not None or ge is not None) and (lt is not None or le is not None):
        return f"{what} in {low}, {high}"
    if gt is not None:
        return f"{what} > {_fmt(gt)}"
    if ge is not None:
        return f"{what} >= {_fmt(ge)}"
    if lt is not None:
        return f"{what} < {_fmt(lt)}"
    if le is not None:
        return f"{what} <= {_fmt(le)}"
    return what


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:g}"


def _in_range(
    x: float, gt: float | None, ge: float | None, lt: float | None, le: float | None
) -> bool:
    return not (
        (gt is not None and not x > gt)
        or (ge is not None and not x >= ge)
        or (lt is not None and not x < lt)
        or (le is not None and not x <= le)
    )


def to_number(
    value: object,
    source: str,
    key: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    ne: float | None = None,
) -> float:
    """A finite float (ints accepted, booleans not) within the given bounds."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(source, key, range_text("a number", gt, ge, lt, le), describe(value))
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(source, key, "a finite number", describe(value))
    if not _in_range(x, gt, ge, lt, le):
        raise ConfigError(source, key, range_text("a number", gt, ge, lt, le), describe(value))
    if ne is not None and x == ne:
        raise ConfigError(source, key, f"a number other than {ne:g}", describe(value))
    return x


def to_integer(
    value: object, source: str, key: str, *, ge: int | None = None, le: int | None = None
) -> int:
    """An integer (not a float, not a boolean) in ``[ge, le]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(
            source, key, range_text("an integer", None, ge, None, le), describe(value)
        )
    if not _in_range(value, None, ge, None, le):
        raise ConfigError(
            source, key, range_text("an integer", None, ge, None, le), describe(value)
        )
    return value


def to_duration(value: object, source: str, key: str) -> float:
    """Seconds >= 0 from a TOML number (seconds) or a string with a unit: ``"30ms"``,
    ``"0.5s"``, ``"250us"``. A string without a unit is rejected, as on the command line."""
    if isinstance(value, str):
        try:
            return parse_duration(value)
        except DurationError as exc:
            # TOML numbers are seconds: say so where the unit is what was wrong.
            seconds = " (or a number of seconds)" if exc.unit else ""
            raise ConfigError(source, key, exc.expected + seconds, describe(value)) from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            source,
            key,
            "a duration: a number of seconds or a string with a unit like '30ms', '0.5s'",
            describe(value),
        )
    if value < 0:
        raise ConfigError(source, key, "a duration >= 0 (it cannot be negative)", describe(value))
    return to_number(value, source, key, ge=0)


def to_list(value: object, source: str, key: str, expected: str) -> list[Any]:
    """``value`` as a list, or an error saying ``expected``."""
    if not isinstance(value, list | tuple):
        raise ConfigError(source, key, expected, describe(value))
    return list(value)


def plural(n: int, word: str) -> str:
    """``"1 number"``, ``"5 numbers"``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def to_numbers(value: object, source: str, key: str, n: int, what: str) -> tuple[float, ...]:
    """Exactly ``n`` finite numbers; ``what`` explains the size, e.g. ``"one per vehicle"``."""
    expected = f"{plural(n, 'number')} ({what})"
    items = to_list(value, source, key, f"an array of {expected}")
    if len(items) != n:
        raise ConfigError(source, key, expected, str(len(items)))
    return tuple(to_number(x, source, f"{key}[{i}]") for i, x in enumerate(items))


def to_matrix(
    value: object, source: str, key: str, rows: int, cols: int, rows_what: str, cols_what: str
) -> tuple[tuple[float, ...], ...]:
    """A ``rows`` x ``cols`` matrix given as an array of rows of finite numbers.

    ``rows_what``/``cols_what`` explain the sizes in errors (``"one per vehicle"``).
    """
    expected = f"{plural(rows, 'row')} ({rows_what})"
    items = to_list(value, source, key, f"a {rows}x{cols} matrix: an array of {expected}")
    if len(items) != rows:
        raise ConfigError(source, key, expected, str(len(items)))
    return tuple(
        to_numbers(row, source, f"{key}[{i}]", cols, cols_what) for i, row in enumerate(items)
    )


def check_symmetric(m: Sequence[Sequence[float]], source: str, key: str) -> None:
    """Weights must be symmetric (up to rounding): ``|M - M'| <= 1e-12 max|M|``."""
    scale = max((abs(x) for row in m for x in row), default=0.0)
    for i, row in enumerate(m):
        for j, x in enumerate(row):
            if abs(x - m[j][i]) > 1e-12 * scale:
                raise ConfigError(
                    source,
                    key,
                    "a symmetric matrix",
                    f"[{i}][{j}] = {x:g} but [{j}][{i}] = {m[j][i]:g}",
                )


def vehicle_id(value: object, source: str, key: str, n: int | None) -> int:
    """A 1-based vehicle id, at most ``n`` when ``n`` is known."""
    ids = f"in 1..{n}" if n is not None else ">= 1"
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or value < 1
        or (n is not None and value > n)
    ):
        raise ConfigError(source, key, f"a vehicle id (an integer {ids})", describe(value))
    return value


class Table:
    """One TOML table being read, at dotted path ``path`` of file ``source``.

    Unknown keys are rejected on construction (with a close-match suggestion), every getter
    marks its key as used, and :meth:`done` rejects known keys that the chosen options do
    not use, so nothing in a file is silently ignored.
    """

    def __init__(self, data: object, source: str, path: str, known: Iterable[str]) -> None:
        self.source = source
        self.path = path
        self.known = tuple(known)
        if not isinstance(data, Mapping):
            raise ConfigError(source, path or "<top>", "a table", describe(data))
        self.data: Mapping[str, Any] = data
        self.used: set[str] = set()
        for k in data:
            if k not in self.known:
                close = difflib.get_close_matches(k, self.known, n=1, cutoff=0.6)
                hint = f" (did you mean {join_key(path, close[0])!r}?)" if close else ""
                where = f"[{path}]" if path else "the top level"
                raise ConfigError(
                    source,
                    join_key(path, k),
                    f"a known key of {where}{hint}: {', '.join(self.known)}",
                    "an unknown key",
                )

    def key(self, k: str) -> str:
        """Dotted path of key ``k`` of this table."""
        return join_key(self.path, k)

    def fail(self, k: str, expected: str, got: str | None = None) -> ConfigError:
        """A :class:`ConfigError` for key ``k`` of this table (to be raised by the caller)."""
        return ConfigError(self.source, self.key(k), expected, got)

    def has(self, k: str) -> bool:
        """Whether ``k`` was written."""
        return k in self.data

    def raw(self, k: str, default: Any = None) -> Any:
        """The unchecked value of ``k`` (marking it used), or ``default``."""
        self.used.add(k)
        return self.data.get(k, default)

    def require(self, k: str, why: str = "") -> Any:
        """The unchecked value of a key that must be present."""
        if k not in self.data:
            raise self.fail(k, f"a value for required key {k!r}{why}", "nothing")
        return self.raw(k)

    def forbid(self, k: str, why: str) -> None:
        """Reject ``k`` if present, saying ``why`` it does not apply."""
        self.used.add(k)
        if k in self.data:
            raise self.fail(k, f"no {k!r} here ({why})", describe(self.data[k]))

    def sub(self, k: str, known: Iterable[str]) -> Table:
        """The sub-table ``k`` (empty if absent)."""
        return Table(self.raw(k, {}), self.source, self.key(k), known)

    def number(self, k: str, default: float | None = None, **bounds: float | None) -> float:
        """A finite float; ``default=None`` makes the key required."""
        value = self.raw(k, default) if default is not None else self.require(k)
        return to_number(value, self.source, self.key(k), **bounds)

    def integer(
        self, k: str, default: int | None = None, *, ge: int | None = None, le: int | None = None
    ) -> int:
        """An integer; ``default=None`` makes the key required."""
        value = self.raw(k, default) if default is not None else self.require(k)
        return to_integer(value, self.source, self.key(k), ge=ge, le=le)

    def boolean(self, k: str, default: bool) -> bool:
        """``true`` or ``false``."""
        value = self.raw(k, default)
        if not isinstance(value, bool):
            raise self.fail(k, "true or false", describe(value))
        return value

    def string(self, k: str, default: str | None = None) -> str:
        """A string; ``default=None`` makes the key required."""
        value = self.raw(k, default) if default is not None else self.require(k)
        if not isinstance(value, str):
            raise self.fail(k, "a string", describe(value))
        return value

    def choice(self, k: str, allowed: Sequence[str], default: str | None = None) -> str:
        """One of ``allowed``; ``default=None`` makes the key required."""
        expected = "one of " + ", ".join(repr(a) for a in allowed)
        if default is None and k not in self.data:
            raise self.fail(k, expected, "nothing")
        value = self.raw(k, default)
        if not isinstance(value, str) or value not in allowed:
            raise self.fail(k, expected, describe(value))
        return value

    def strings(self, k: str) -> tuple[str, ...]:
        """An array of strings (empty if absent)."""
        items = to_list(self.raw(k, []), self.source, self.key(k), "an array of strings")
        for i, item in enumerate(items):
            if not isinstance(item, str):
                raise ConfigError(self.source, f"{self.key(k)}[{i}]", "a string", describe(item))
        return tuple(items)

    def done(self) -> None:
        """Reject keys that were written but not used by the options chosen."""
        for k in self.data:
            if k not in self.used:
                raise self.fail(
                    k,
                    f"no {k!r} here (it does not apply with these settings)",
                    describe(self.data[k]),
                )
