"""The ``controller`` key and the ``[law]`` table: a built-in law, or a user law by reference.

``controller`` is a built-in law's name (:data:`~rallypoint.scenario.schema.CONTROLLERS`) or
a reference ``"package.module:Name"`` / ``"path/to/law.py:Name"`` (a path relative to the
scenario file's folder; :mod:`rallypoint.plugin.law_loader`). A user law takes its
parameters from ``[law]`` (any keys; strings, finite numbers, booleans, arrays, tables),
which the built-in laws reject; the loader builds the law once, before anything runs, so a
reference that does not load or parameters the law rejects are the scenario's one-line
:class:`ConfigError` on ``controller`` or ``law``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rallypoint.model.law import Law
from rallypoint.plugin.law_loader import LawRefError, build_law, is_reference, resolve_path
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.schema import CONTROLLERS
from rallypoint.scenario.validate import Table, describe, join_key

__all__ = [
    "CONTROLLER_EXPECTED",
    "DESIGN_WHY",
    "build_user_law",
    "law_error",
    "parse_controller",
    "parse_law",
]

CONTROLLER_EXPECTED = (
    "one of "
    + ", ".join(repr(c) for c in CONTROLLERS)
    + ", or a law reference 'package.module:Name' or 'path/to/law.py:Name'"
)
#: why ``[design]`` is rejected with a user law
DESIGN_WHY = "[design] applies to the built-in laws; a user law takes its parameters from [law]"
_LAW_WHY = (
    "[law] gives the parameters of a user law (controller = 'package.module:Name'); "
    "the built-in laws take theirs from [design]"
)


def law_error(source: str, err: LawRefError) -> ConfigError:
    """The loader's :class:`LawRefError` as the scenario's one-line error."""
    return ConfigError(source, err.key, err.expected, err.got)


def parse_controller(top: Table) -> str:
    """``controller``: a built-in law's name or a law reference (as written)."""
    if not top.has("controller"):
        raise top.fail("controller", CONTROLLER_EXPECTED, "nothing")
    value = top.raw("controller")
    if not isinstance(value, str) or not (value in CONTROLLERS or is_reference(value)):
        raise top.fail("controller", CONTROLLER_EXPECTED, describe(value))
    return value


def _param(value: object, source: str, key: str) -> Any:
    """A ``[law]`` value checked and copied: what TOML and JSON both write back."""
    if isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(source, key, "a finite number", describe(value))
        return value
    if isinstance(value, Mapping):
        return {str(k): _param(v, source, join_key(key, str(k))) for k, v in value.items()}
    if isinstance(value, list | tuple):
        items = [_param(v, source, f"{key}[{i}]") for i, v in enumerate(value)]
        tables = sum(isinstance(v, dict) for v in items)
        if 0 < tables < len(items):
            raise ConfigError(
                source, key, "an array of tables or an array of values, not both", "a mix"
            )
        return items
    raise ConfigError(
        source,
        key,
        "a string, finite number, boolean, array or table (a parameter of the law)",
        describe(value),
    )


def parse_law(top: Table, controller: str, base_dir: Path) -> tuple[str | None, dict[str, Any]]:
    """``[law]`` and the reference: ``(law_ref, law_params)``, ``(None, {})`` for a built-in
    law. ``law_ref`` is the reference with a relative path made absolute (``base_dir``)."""
    if not is_reference(controller):
        top.forbid("law", _LAW_WHY)
        return None, {}
    try:
        ref = resolve_path(controller, base_dir)
    except LawRefError as err:
        raise law_error(top.source, err) from None
    raw = top.raw("law", {})
    if not isinstance(raw, Mapping):
        raise top.fail("law", "a [law] table (the law's parameters)", describe(raw))
    params: dict[str, Any] = _param(raw, top.source, "law")
    return ref, params


def build_user_law(source: str, ref: str, params: Mapping[str, Any]) -> Law:
    """Load and build the law (``Name(params)``); any failure is a one-line ConfigError on
    ``controller`` (the reference) or ``law`` (the parameters)."""
    try:
        return build_law(ref, params)
    except LawRefError as err:
        raise law_error(source, err) from None
    except Exception as exc:  # a constructor failing otherwise: still the law's parameters
        name = ref.rpartition(":")[2]
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        raise ConfigError(source, "law", f"{name} to build from [law]", text) from None
