"""`hil`: the harness command line. Each subcommand lives in its own module of hil.commands."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hil.exit_codes import EXIT_USAGE

# Subcommand modules; each exposes register(subparsers) that adds a parser with func set.
COMMAND_MODULES: tuple[str, ...] = ("bench", "bridge", "device", "monitor", "run", "accept",
                                     "report")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil", description="sra-hil: emulated CANopen devices and the harness around them"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"hil.commands.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
