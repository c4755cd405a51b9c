"""Static checks of docker/ (no Docker engine here): every compose command is one our CLI
parses, every file the Dockerfile copies exists, and the environment names the runtime reads
are the ones compose sets."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rallypoint.cli.main import build_parser

REPO = Path(__file__).resolve().parents[1]
COMPOSE = (REPO / "docker" / "compose.yaml").read_text()
DOCKERFILE = (REPO / "docker" / "Dockerfile").read_text()


def _commands() -> list[list[str]]:
    out = []
    for m in re.finditer(r"command:\s*(\[[^\]]*\])", COMPOSE, flags=re.S):
        out.append(json.loads(m.group(1)))
    return out


def test_compose_has_router_launcher_physics_and_five_vehicles() -> None:
    cmds = _commands()
    roles = [c[0] for c in cmds]
    assert roles.count("router") == 1 and roles.count("up") == 1
    assert roles.count("physics") == 1 and roles.count("vehicle") == 5
    ids = sorted(int(c[c.index("--id") + 1]) for c in cmds if c[0] == "vehicle")
    assert ids == [1, 2, 3, 4, 5]
    fleets = {c[c.index("--fleet") + 1] for c in cmds if "--fleet" in c}
    assert fleets == {"compose"}  # everyone on the same key prefix


@pytest.mark.parametrize("argv", _commands(), ids=lambda a: a[0])
def test_every_compose_command_parses(argv: list[str]) -> None:
    argv = [
        a.replace("/scenario.toml", str(REPO / "configs" / "paper-leaderless.toml")) for a in argv
    ]
    args = build_parser().parse_args(argv)
    assert args.command == argv[0]


def test_dockerfile_copies_what_exists_and_sets_the_env_the_runtime_reads() -> None:
    for m in re.finditer(r"^COPY\s+(.+?)\s+\S+$", DOCKERFILE, flags=re.M):
        for src in m.group(1).split():
            assert (REPO / src).exists(), f"Dockerfile copies missing {src}"
    session = (REPO / "src/rallypoint/runtime/session.py").read_text()
    for var in ("RALLYPOINT_CONNECT", "RALLYPOINT_MODE"):
        assert var in DOCKERFILE and var in COMPOSE and var in session
