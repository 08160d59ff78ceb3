"""`sra-controller`: the central-computer program's command line.

Exit codes: 0 success, 1 the command ran but found no answer (e.g. no valid IK branch) or
the docking aborted, 2 bad input (usage, unreadable or invalid file, non-finite numbers);
`run` adds 3 boot failed, 4 safety trip, 5 bus error, 130 interrupted (docs/cli.md).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from controller import cli_kinematics, cli_run
from controller.cli_common import EXIT_BAD_INPUT, EXIT_OK, UsageError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sra-controller",
        description="Central computer of the 7-DOF space arm: kinematics, CANopen master, control",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    cli_kinematics.register(subparsers)
    cli_run.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"sra-controller: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: not an error of ours; keep Python quiet too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
