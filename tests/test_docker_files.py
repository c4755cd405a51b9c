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


def _services() -> dict[str, str]:
    """Service name -> its block of compose.yaml text."""
    body = COMPOSE.split("\nservices:\n", 1)[1]
    blocks = re.split(r"\n  (?=[a-z0-9-]+:\n)", "\n" + body)
    return {b.split(":", 1)[0].strip(): b for b in blocks if b.strip()}


def test_every_container_gets_only_its_own_key_as_a_secret() -> None:
    defined = set(re.findall(r"^  ([a-z0-9-]+): \{ file: ", COMPOSE, flags=re.M))
    services = _services()
    assert len(services) == 8
    for name, block in services.items():
        identity = name if name != "launcher" else "launcher"
        secrets = re.search(r"secrets: \[([^\]]*)\]", block)
        assert secrets, f"{name}: no secrets"
        used = {s.strip() for s in secrets.group(1).split(",")}
        assert used == {"ca", f"{identity}-crt", f"{identity}-key"}, name
        assert used <= defined
        assert f"/run/secrets/{identity}-key" in block and "/run/secrets/ca" in block
    assert "tls/router:7447" in COMPOSE and "tcp/" not in COMPOSE
    assert "tls/router:7447" in DOCKERFILE


def test_rallypoint_certs_writes_every_secret_compose_mounts(tmp_path: Path) -> None:
    from rallypoint.cli.main import main

    out = tmp_path / "secrets"
    code = main(
        [
            "certs",
            str(REPO / "configs" / "paper-leaderless.toml"),
            "--fleet",
            "compose",
            "--host",
            "router",
            "--out",
            str(out),
        ]
    )
    assert code == 0 and out.stat().st_mode & 0o777 == 0o700
    for path in re.findall(r"file: \./secrets/([a-z0-9.-]+) \}", COMPOSE):
        assert (out / path).is_file(), path
        if path.endswith(".key"):
            assert (out / path).stat().st_mode & 0o777 == 0o600
