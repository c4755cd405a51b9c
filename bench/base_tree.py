"""The source tree a before/after benchmark compares with (shared by the benchmarks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def base_src(arg: str | None, tmp: Path) -> Path:
    """The ``src`` to compare with: a directory, or ``main`` / None (a ``git archive`` of
    main's ``src`` under ``tmp``)."""
    if arg and arg != "main":
        return Path(arg).resolve()
    out = tmp / "base"
    out.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", "main", "src"], capture_output=True, check=True
    )
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive.stdout, check=True)
    return out / "src"


def run_child(script: str, src: Path, what: str, arg: int) -> dict[str, Any]:
    """``script --child what arg`` in a fresh interpreter with ``src`` first on its path;
    the JSON its last line prints (exits with the child's stderr if it failed)."""
    env = {**os.environ, "PYTHONPATH": f"{src}{os.pathsep}{REPO}", "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, script, "--child", what, str(arg)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(f"child {what} ({src}) failed:\n{proc.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result
