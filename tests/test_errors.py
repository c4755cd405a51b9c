"""Every exception type rallypoint defines derives from :class:`RallypointError`.

Modules are found on disk (as in tests/test_public_api.py), so a new module's error types
are covered as soon as the module exists.
"""

from __future__ import annotations

import importlib
import inspect
import os
from pathlib import Path

import pytest

import rallypoint
from rallypoint.model.errors import RallypointError

SRC = Path(rallypoint.__file__).resolve().parent


def _modules() -> list[str]:
    names = []
    for path in sorted(SRC.rglob("*.py")):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _defined_exceptions(name: str) -> list[type[BaseException]]:
    module = importlib.import_module(name)
    return [
        obj
        for obj in vars(module).values()
        if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == name
    ]


@pytest.fixture(autouse=True)
def _agg_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MPLBACKEND", os.environ.get("MPLBACKEND", "Agg"))


@pytest.mark.parametrize("name", _modules())
def test_every_exception_type_is_a_rallypoint_error(name: str) -> None:
    strays = [
        e.__qualname__ for e in _defined_exceptions(name) if not issubclass(e, RallypointError)
    ]
    assert not strays, f"{name} defines exceptions outside RallypointError: {strays}"


def test_the_scan_finds_the_known_error_types() -> None:
    # A floor for the scan: these exist and are found.
    found = {e.__qualname__ for n in _modules() for e in _defined_exceptions(n)}
    assert {"ConfigError", "DecodeError", "SessionError", "LawError", "DesignError"} <= found


def test_each_error_keeps_its_builtin_base() -> None:
    # Callers catch the built-in bases; deriving from RallypointError must not drop them.
    from rallypoint.model.design import DesignError
    from rallypoint.runtime.session import SessionError
    from rallypoint.wire.fields import DecodeError
    from rallypoint.wire.keys import UnknownKey

    assert issubclass(DecodeError, ValueError)
    assert issubclass(UnknownKey, DecodeError)
    assert issubclass(DesignError, ValueError)
    assert issubclass(SessionError, RuntimeError)
