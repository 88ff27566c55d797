"""The `fefarm` command line: one entry point, one sub-command per role.

Each package contributes its sub-commands through a `register(subparsers, common)` function,
declared as an entry point of the group COMMANDS_GROUP in pyproject.toml (so this package names
none of them); `common` is the parent parser that carries `--connect` and
`--namespace`, so every sub-command accepts them. Command modules import heavy dependencies inside
their handlers, so `fefarm --help` stays fast.
"""

from __future__ import annotations

import argparse
import faulthandler
import math
import signal
import sys
from collections.abc import Callable
from importlib.metadata import entry_points

from services.contract import MESH_LEVELS

COMMANDS_GROUP = "fefarm.commands"


def number(low: float = 0.0, *, strict: bool = True) -> Callable[[str], float]:
    """An argparse type: a finite float > low (>= low unless strict)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (v <= low if strict else v < low):
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a finite number {'>' if strict else '>='} {low:g}"
            )
        return v

    return parse


def count(minimum: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= minimum."""

    def parse(text: str) -> int:
        if not text.strip().lstrip("-").isdigit() or int(text) < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= {minimum}")
        return int(text)

    return parse


def mesh_option(parser: argparse.ArgumentParser, help: str) -> None:
    """`--mesh LEVEL`, one of the FE mesh levels, default `default`; help ends with the default."""
    parser.add_argument(
        "--mesh", default="default", choices=MESH_LEVELS, help=f"{help} (%(default)s)"
    )


def common_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: that one)",
    )
    common.add_argument(
        "--namespace",
        default="default",
        help="deployment namespace: keys live under fefarm/<namespace>/ (default: %(default)s)",
    )
    common.add_argument(
        "--security",
        metavar="FILE",
        help="security file (TLS, user/password); default: $FEFARM_SECURITY if set",
    )
    return common


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fefarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = common_parser()
    for command in sorted(entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
        command.load()(sub, common)
    return parser


def main(argv: list[str] | None = None) -> int:
    from services.supervisor import die_with_parent

    # `kill -USR1 PID` prints every thread's stack to the process's stderr (its file descriptor,
    # also when sys.stderr is replaced): what a stuck process is doing
    faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
    die_with_parent()  # a supervised child must not outlive `fefarm up`
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        from services.config import ConfigError

        if isinstance(e, ConfigError | ConnectionError):  # the user's input, not a bug
            print(f"fefarm {args.command}: {e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
