"""The `rallypoint` command: one sub-command per module, errors as one line, exit codes.

Exit codes: 0 success (the fleet reached stationary consensus, where that applies),
1 it did not (or a process died), 2 bad input.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence

from rallypoint import __version__
from rallypoint.cli import (
    certs_cmd,
    check_cmd,
    command_cmd,
    design_cmd,
    logs_cmd,
    process_cmd,
    ps_cmd,
    router_cmd,
    simulate_cmd,
    sweep_cmd,
    up_cmd,
)
from rallypoint.scenario.errors import ConfigError

__all__ = ["COMMANDS", "build_parser", "join_negative_values", "main"]

COMMANDS = (
    design_cmd,
    simulate_cmd,
    check_cmd,
    up_cmd,
    sweep_cmd,
    ps_cmd,
    logs_cmd,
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


#: A value that starts with a minus sign: ``-5ms``, ``-1e3``, ``-.5``, ``-inf``.
_NEGATIVE_VALUE = re.compile(r"^-(\.?[0-9]|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--delay -5ms`` as ``--delay=-5ms``.

    argparse takes a token starting with ``-`` for an option unless it is a plain number
    (``-5``), so ``--delay -5ms`` or ``--rally-point -1e3`` would fail with "expected one
    argument" instead of reaching the flag's own check (which says what is allowed). No
    option of this command is ``-<digit>``, ``-inf`` or ``-nan``, so such a token is always
    a value.
    """
    out: list[str] = []
    for token in argv:
        prev = out[-1] if out else ""
        is_flag = prev.startswith("--") and prev != "--" and "=" not in prev
        if is_flag and _NEGATIVE_VALUE.match(token):
            out[-1] = f"{prev}={token}"
        else:
            out.append(token)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    tokens = join_negative_values(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(tokens)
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
