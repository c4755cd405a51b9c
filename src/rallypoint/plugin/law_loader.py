"""A law named by reference: ``"package.module:Name"`` or ``"path/to/law.py:Name"``.

A scenario's ``controller`` is either a built-in law's name (``leaderless``,
``leader_follower``, ``conventional``) or such a reference. A path (it ends in ``.py`` before
the colon) is relative to the scenario file's folder; a module is imported as Python imports
it (installed, or on ``PYTHONPATH``). The class must have ``shares`` (a tuple of names),
``initial`` and ``step`` (docs/laws.md; :mod:`rallypoint.model.law`), and is built once with
the scenario's ``[law]`` table: ``Name(params)``.

Each failure is a :class:`LawRefError` whose ``expected`` and ``got`` make the scenario
loader's one-line error; nothing here prints or exits.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rallypoint.model.errors import RallypointError
from rallypoint.model.law import Law

__all__ = [
    "BUILTIN_LAWS",
    "LawRefError",
    "build_law",
    "is_reference",
    "load_law_class",
    "resolve_path",
]

#: the built-in laws' names and the classes that implement them (model/)
BUILTIN_LAWS: dict[str, str] = {
    "leaderless": "rallypoint.model.stationary_law:StationaryLaw",
    "leader_follower": "rallypoint.model.stationary_law:StationaryLaw",
    "conventional": "rallypoint.model.stationary_law:ConventionalLaw",
}


class LawRefError(ValueError, RallypointError):
    """A law reference that cannot be loaded or built: what was expected, what was found."""

    def __init__(self, key: str, expected: str, got: str) -> None:
        self.key, self.expected, self.got = key, expected, got
        super().__init__(f"{key}: expected {expected}, got {got}")


def is_reference(controller: str) -> bool:
    """Whether ``controller`` names a law by reference rather than a built-in's name."""
    return ":" in controller


def _split(ref: str) -> tuple[str, str]:
    target, sep, name = ref.rpartition(":")
    if not sep or not target or not name.isidentifier():
        raise LawRefError(
            "controller",
            "'package.module:Name' or 'path/to/law.py:Name' (or a built-in law's name)",
            repr(ref),
        )
    return target, name


def resolve_path(ref: str, base_dir: Path | None) -> str:
    """The reference with a relative file path made absolute against ``base_dir`` (so a
    vehicle process started anywhere finds the same file); module references unchanged."""
    target, name = _split(ref)
    if not target.endswith(".py"):
        return ref
    path = Path(target)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return f"{path.resolve()}:{name}"


def _module_of_file(path: Path) -> Any:
    if not path.is_file():
        raise LawRefError("controller", "a Python file that exists", f"no file {path}")
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:12]
    mod_name = f"rallypoint_user_law_{path.stem}_{digest}"
    if mod_name in sys.modules:
        return sys.modules[mod_name]
    spec = importlib.util.spec_from_file_location(mod_name, path)
    if spec is None or spec.loader is None:
        raise LawRefError("controller", "a Python file", f"{path} (not importable)")
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[mod_name]
        raise LawRefError(
            "controller", f"{path} to import", f"{type(exc).__name__}: {exc}"[:300]
        ) from exc
    return module


def load_law_class(ref: str, base_dir: Path | None = None) -> type:
    """The class a reference names, its methods checked (LawRefError on any failure)."""
    target, name = _split(resolve_path(ref, base_dir))
    if target.endswith(".py"):
        module = _module_of_file(Path(target))
    else:
        try:
            module = importlib.import_module(target)
        except ModuleNotFoundError as exc:
            raise LawRefError(
                "controller", "an importable module", f"no module {exc.name!r}"
            ) from exc
        except Exception as exc:
            raise LawRefError(
                "controller", f"module {target} to import", f"{type(exc).__name__}: {exc}"[:300]
            ) from exc
    cls = getattr(module, name, None)
    if not isinstance(cls, type):
        raise LawRefError("controller", f"a class {name} in {target}", "none")
    for method in ("initial", "step"):
        if not callable(getattr(cls, method, None)):
            raise LawRefError(
                "controller", f"{name} to have a method {method}(...) (docs/laws.md)", "none"
            )
    return cls


def _check_shares(name: str, law: object) -> None:
    shares = getattr(law, "shares", None)
    if (
        not isinstance(shares, tuple)
        or not shares
        or not all(isinstance(s, str) and s for s in shares)
    ):
        raise LawRefError(
            "controller",
            f"{name}.shares to be a non-empty tuple of names (the floats it shares)",
            repr(shares)[:100],
        )


def build_law(ref: str, params: Mapping[str, Any], base_dir: Path | None = None) -> Law:
    """Load the class and build it with ``params`` (the ``[law]`` table).

    A ValueError, TypeError or KeyError from the constructor is the law rejecting its
    parameters: LawRefError on key ``law``, with the law's own message.
    """
    cls = load_law_class(ref, base_dir)
    try:
        law = cls(dict(params))
    except (ValueError, TypeError, KeyError) as exc:
        raise LawRefError(
            "law", f"parameters {cls.__name__} accepts", f"{type(exc).__name__}: {exc}"[:300]
        ) from exc
    _check_shares(cls.__name__, law)
    return law  # type: ignore[no-any-return]
