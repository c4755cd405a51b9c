"""The `rallypoint` command: one sub-command per module, errors as one line, exit codes.

Exit codes: 0 success (the fleet reached stationary consensus, where that applies),
1 it did not (or a process died), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rallypoint import __version__
from rallypoint.cli import (
    certs_cmd,
    command_cmd,
    design_cmd,
    process_cmd,
    router_cmd,
    simulate_cmd,
    sweep_cmd,
    up_cmd,
)
from rallypoint.scenario.errors import ConfigError

COMMANDS = (
    design_cmd,
    simulate_cmd,
    up_cmd,
    sweep_cmd,
    command_cmd,
    router_cmd,
    certs_cmd,
    process_cmd,
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # argparse's own message, on one line, with our exit code for bad input.
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every sub-command registered."""
    p = _Parser(
        prog="rallypoint",
        description="Distributed stationary consensus of vehicle fleets over Zenoh.",
    )
    p.add_argument("--version", action="version", version=f"rallypoint {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        code: int = args.run(args)
    except ConfigError as exc:
        print(f"rallypoint: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rallypoint: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
