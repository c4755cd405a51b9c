"""The public surface: every public module imports and defines ``__all__``, every ``__all__``
names what exists, and a vehicle process stays free of the launcher's heavy imports.

Modules are found on disk (not through imports), so a new module is covered as soon as it
exists; ``__all__`` is found in each module's source, so a module cannot drop out of the
check by failing to import.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import rallypoint

SRC = Path(rallypoint.__file__).resolve().parent
PACKAGES = (
    "model",
    "wire",
    "plugin",
    "scenario",
    "runtime",
    "report",
    "dashboard",
    "fleet",
    "sweep",
    "cli",
)
# A vehicle started from its brief never needs them (docs/runtime.md: the brief carries the
# sampled matrices), and each costs resident memory in every one of N vehicle processes.
HEAVY = ("numpy", "scipy", "matplotlib", "rerun")


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _public_modules() -> list[str]:
    names = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).with_suffix("").parts
        if any(p.startswith("_") and p != "__init__" for p in rel):
            continue
        names.append(_module_name(path))
    return names


def _defines_all(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in tree.body:
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, ast.AnnAssign | ast.AugAssign):
            targets = [node.target]
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            return True
    return False


PUBLIC = _public_modules()
WITH_ALL = [_module_name(p) for p in sorted(SRC.rglob("*.py")) if _defines_all(p)]


def test_every_listed_package_is_found_on_disk() -> None:
    for pkg in PACKAGES:
        assert f"rallypoint.{pkg}" in PUBLIC, pkg
        assert any(m.startswith(f"rallypoint.{pkg}.") for m in PUBLIC), f"{pkg} has no modules"
    # The package __init__s that define __all__ are checked (a sanity floor for the scan).
    assert {"rallypoint.wire", "rallypoint.runtime", "rallypoint.fleet"} <= set(WITH_ALL)


@pytest.mark.parametrize("name", PUBLIC)
def test_every_public_module_defines_all(name: str) -> None:
    # What a module offers is written down (and checked below), not guessed from its names.
    assert name in WITH_ALL, f"{name} defines no __all__"


@pytest.mark.parametrize("name", PUBLIC)
def test_public_module_imports(name: str) -> None:
    module = importlib.import_module(name)
    assert module.__name__ == name


def test_every_public_module_imports_on_its_own() -> None:
    # Each module from a cold start of rallypoint (its modules dropped from sys.modules
    # before each import; third-party ones stay loaded, so this is cheap), in a fresh
    # interpreter with warnings as errors: an import that works only because another
    # module was imported first fails here, not in a user's process.
    probe = textwrap.dedent(
        """
        import importlib, json, sys
        failed = {}
        for name in sys.argv[1:]:
            for m in [m for m in sys.modules if m.split(".")[0] == "rallypoint"]:
                del sys.modules[m]
            try:
                importlib.import_module(name)
            except Exception as exc:
                failed[name] = f"{type(exc).__name__}: {exc}"
        print(json.dumps(failed))
        """
    )
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", probe, *PUBLIC],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MPLBACKEND": "Agg"},
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    failed = json.loads(proc.stdout.strip().splitlines()[-1])
    assert failed == {}, failed


@pytest.mark.parametrize("name", WITH_ALL)
def test_all_names_only_what_exists(name: str) -> None:
    module = importlib.import_module(name)
    exported = module.__all__
    assert isinstance(exported, list | tuple), f"{name}.__all__ is a {type(exported).__name__}"
    assert all(isinstance(x, str) for x in exported), exported
    assert len(set(exported)) == len(exported), f"{name}.__all__ repeats a name"
    missing = [x for x in exported if not hasattr(module, x)]
    assert not missing, f"{name}.__all__ names what it does not define: {missing}"


def test_a_vehicle_process_does_not_import_the_heavy_libraries() -> None:
    # A fresh interpreter: this test process has long since imported all of them.
    probe = (
        "import json, sys\n"
        "import rallypoint.runtime.vehicle_node, rallypoint.fleet.programs\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "error"},
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    assert loaded == [], f"a vehicle process imports {loaded}"
