"""The layer contract (pyproject.toml [tool.importlinter]) holds, can fail, and is the README's.

``lint-imports`` runs in ``make lint``; these tests pin what it checks: the real tree keeps
the contract, a copy with one upward import breaks it, and the README's diagram lists the
same layers in the same order.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")

pytestmark = pytest.mark.skipif(not LINT.exists(), reason="import-linter not installed")


def _layers() -> list[str]:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    contracts = cfg["tool"]["importlinter"]["contracts"]
    (layers,) = [c["layers"] for c in contracts if c["id"] == "layers"]
    return [str(x) for x in layers]


def _lint(src_root: Path, config: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(src_root)}
    return subprocess.run(
        [str(LINT), "--no-cache", str(config)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_tree_keeps_the_layer_contract(tmp_path: Path) -> None:
    out = _lint(REPO / "src", REPO / "pyproject.toml", tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "upward"),
    [
        ("runtime/clock.py", "rallypoint.fleet.launcher"),  # runtime must not know the fleet
        ("model/topology.py", "rallypoint.wire.keys"),  # the maths does no I/O
        ("runtime/mailbox.py", "rallypoint.scenario.schema"),  # siblings are independent
        ("dashboard/layout.py", "rallypoint.cli.main"),
    ],
)
def test_an_upward_import_breaks_the_contract(tmp_path: Path, module: str, upward: str) -> None:
    src = tmp_path / "src"
    shutil.copytree(REPO / "src" / "rallypoint", src / "rallypoint")
    victim = src / "rallypoint" / module
    victim.write_text(victim.read_text() + f"\nimport {upward}  # injected by the test\n")
    out = _lint(src, REPO / "pyproject.toml", tmp_path)
    assert out.returncode != 0
    assert "BROKEN" in out.stdout
    importer = "rallypoint." + module.removesuffix(".py").replace("/", ".")
    assert f"{importer} -> {upward}" in out.stdout, out.stdout


def test_the_readme_diagram_is_the_contract() -> None:
    readme = (REPO / "README.md").read_text()
    m = re.search(r"^## Layers\n(?:.*\n)*?\n    (.+)\n", readme, re.MULTILINE)
    assert m, "README.md: no '## Layers' section with an indented diagram line"
    drawn = [part.strip() for part in m.group(1).split("←")]
    assert drawn == list(reversed(_layers())), (drawn, _layers())
