"""The source tree a before/after benchmark compares with (shared by the benchmarks)."""

from __future__ import annotations

import subprocess
from pathlib import Path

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
