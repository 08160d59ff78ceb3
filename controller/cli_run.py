"""`sra-controller run` and `sra-controller check-config`.

The bus of a run is python-can's, in python-can's words (DESIGN.md "Buses"): the
configuration file's `bus:` section, overridden by CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE, overridden by -i / -c / -b; a setting left null by all three is python-can's
own (can.conf). Exit codes: controller/runtime/run.py `ExitCode` and docs/cli.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from controller.cli_common import EXIT_BAD_INPUT, EXIT_OK
from controller.config import (
    DEFAULT_CONFIG_FILE,
    ConfigError,
    ControllerConfig,
    error_location,
    load_config,
)

BUS_VARIABLES = (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL"),
                 ("bitrate", "CAN_BITRATE"))


def bus_settings(config: ControllerConfig, args: argparse.Namespace,
                 environ: dict[str, str] | None = None) -> dict[str, Any]:
    """python-can keyword arguments: file, then CAN_* variables, then -i/-c/-b."""
    env = os.environ if environ is None else environ
    settings: dict[str, Any] = {}
    from_file = {"interface": config.bus.interface, "channel": config.bus.channel,
                 "bitrate": config.bus.bitrate}
    for key, variable in BUS_VARIABLES:
        value = getattr(args, key, None)
        if value is None:
            value = env.get(variable) or from_file[key]
        if value is not None:
            settings[key] = value
    if "bitrate" in settings:
        try:
            settings["bitrate"] = int(settings["bitrate"])
        except ValueError as exc:
            raise ConfigError(f"bitrate: expected an integer, got {settings['bitrate']!r}") from exc
    return settings


def _load(path: str | None) -> ControllerConfig:
    return load_config(path)


def cmd_check_config(args: argparse.Namespace) -> int:
    try:
        config = _load(args.file)
    except ConfigError as exc:
        print(f"sra-controller: error: {exc}", file=sys.stderr)
        if args.json:
            source = args.file if args.file is not None else f"<packaged {DEFAULT_CONFIG_FILE}>"
            key, problem = error_location(str(exc), source)
            print(json.dumps({"ok": False, "file": source, "key": key, "problem": problem,
                              "message": str(exc)}))
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps({"ok": True, "file": config.source_file, "name": config.name}))
        return EXIT_OK
    nodes = ", ".join(f"{n.name} ({n.node_id})" for n in config.nodes)
    print(f"{config.source_file}: OK: {config.name}, law {config.control.law}, "
          f"SYNC {config.period * 1e3:g} ms, nodes {nodes}")
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from controller.runtime.run import Console, RunLoop  # canopen only when running

    try:
        config = _load(args.config)
        bus = bus_settings(config, args)
    except ConfigError as exc:
        print(f"sra-controller: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.max_time is not None and not args.max_time > 0:
        print("sra-controller: error: --max-time: expected seconds > 0", file=sys.stderr)
        return EXIT_BAD_INPUT
    loop = RunLoop(
        config,
        bus=bus,
        console=Console(quiet=args.quiet),
        cycle_log=args.cycle_log,
        hold=args.hold,
        max_time=args.max_time,
        law=args.law,
    )
    return int(loop.run().code)


def register(subparsers: argparse._SubParsersAction) -> None:
    run = subparsers.add_parser(
        "run",
        help="boot the host bus and run the docking (or a compliant hold) on SYNC",
        description="Boot the devices of the configuration, then run one control cycle "
        "per SYNC: F/T sample, bias and lever arm, admittance law, IK, set-points to the "
        "Maestros. Exit codes: 0 done, 1 aborted, 2 bad input, 3 boot failed, "
        "4 safety trip, 5 the bus could not be opened or was lost, 130 interrupted.",
    )
    run.add_argument("--config", metavar="FILE", help="controller YAML (default: packaged sra7)")
    run.add_argument("-i", "--interface", help="python-can interface (overrides CAN_INTERFACE)")
    run.add_argument("-c", "--channel", help="python-can channel (overrides CAN_CHANNEL)")
    run.add_argument("-b", "--bitrate", type=int, help="bitrate (overrides CAN_BITRATE)")
    run.add_argument("--cycle-log", metavar="FILE",
                     help="write one JSON line per cycle (inputs, filter state, set-points)")
    run.add_argument("--hold", action="store_true",
                     help="no docking: capture the F/T bias, then hold the current pose "
                     "with the impedance active (a compliant hold)")
    run.add_argument("--max-time", type=float, metavar="S",
                     help="stop (exit 0) after S seconds of SYNC time")
    run.add_argument("--law", choices=("paper", "improved"),
                     help="override control.law of the configuration")
    run.add_argument("-q", "--quiet", action="store_true", help="no console log")
    run.set_defaults(func=cmd_run)

    check = subparsers.add_parser("check-config", help="validate a controller configuration")
    check.add_argument("file", nargs="?", help="controller YAML (default: the packaged one)")
    check.add_argument("--json", action="store_true",
                       help="also print one JSON line on stdout: ok, file, and for a bad file "
                       "the dotted key (\"\" for the file itself) and the problem")
    check.set_defaults(func=cmd_check_config)
