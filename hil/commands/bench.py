"""`hil bench`: a real-time bench session for someone else's controller, with a live view
and a fault prompt (issue #6).

What it is for: a controller under development (this project's `sra-controller` or any
other CANopen master) runs against the emulated arm and its physics in real time, while a
person watches the decoded host bus (NMT and CiA 402 states, positions, following errors,
F/T, bus load, EMCYs) and types faults (`drop TPDO1@maestro_a count 3`, `silence ft_tool`,
`drive-fault 3`; hil/live/commands.py).

The host bus is named the python-can way (`-i/-c/-b`, CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE, can.conf), e.g. `-i socketcan -c vcan0`; with none of them, or with
`--bridge`, it is served on a LoopbackBridge (127.0.0.1, ephemeral port) whose URL is
printed: `sra-controller run -i remote -c ws://127.0.0.1:PORT/`. The drive buses stay
in-process (the topology's). The plant, start pose and derived controller config come
from a scenario (`hil.bench.session.build_settings`; default the built-in fig8_paper);
the controller.yaml that fits the plant is written to the log directory for the user's
controller. No controller is started; the bench waits for one and its control phase
starts at the first set-point RPDO. Every bus is logged; the logs are complete on exit
(quit, end of input, Ctrl-C, SIGTERM, --duration) and their paths printed.

`run(args, stdin=..., out=..., stop=...)` is the whole command; tests call it from a
thread with their own streams.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

from hil.bench.interactive import BenchSession
from hil.bench.session import build_settings
from hil.canopen.busconfig import (
    BusConfig,
    BusConfigError,
    BusOpenError,
    add_bus_arguments,
    close_bus,
    config_from_args,
    open_bus,
)
from hil.commands.monitor import UsageError as MonitorUsageError
from hil.commands.monitor import load_topology_arg
from hil.exit_codes import EXIT_BUS, EXIT_OK, EXIT_USAGE
from hil.plant.reference import DATA_DIR as PLANT_DIR
from hil.scenario.spec import Scenario, ScenarioError, load_scenario
from hil.topology import TopologyError

__all__ = ["DEFAULT_SCENARIO", "register", "run"]


PROG = "hil bench"
DEFAULT_SCENARIO = "fig8_paper"
DEFAULT_LOG_ROOT = Path("hil-bench")
_NO_INTERFACE = "no CAN interface configured"  # busconfig's message when nothing names one


class UsageError(Exception):
    """Bad input: one line on stderr, exit code 2."""


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "bench",
        help="real-time bench for your controller: live decoded view and a fault prompt",
        description=(
            "Run the emulated arm and its physics in real time on a host bus for a controller "
            "you start yourself; redraw a decoded view of the host bus every --refresh "
            "seconds and read fault commands from stdin ('help' lists them). The host bus is "
            "-i/-c/-b (or CAN_* / can.conf), else a loopback bridge whose URL is printed. "
            "'quit', end of input, Ctrl-C or --duration stop it; the bus logs are complete "
            "on exit."
        ),
        epilog=(
            'exit codes: 0 stopped (quit, end of input, Ctrl-C, SIGTERM, --duration); 1 the '
            'bench failed; 2 bad input; 5 the host bus could not be opened, or was lost '
            '(docs/cli.md "Exit codes")'
        ),
    )
    parser.add_argument("--bridge", action="store_true",
                        help="serve the host bus on a python-can-remote bridge on 127.0.0.1 "
                        "(the default when no bus is configured)")
    parser.add_argument("--scenario", metavar="FILE_OR_NAME", default=DEFAULT_SCENARIO,
                        help="scenario giving topology, plant and start pose (default "
                        "%(default)s); its own controller is not started")
    parser.add_argument("--topology", metavar="FILE_OR_NAME", default=None,
                        help="bench topology, a YAML file or a packaged name (default: the "
                        "scenario's)")
    parser.add_argument("--plant", metavar="FILE_OR_NAME", default=None,
                        help="plant reference, a YAML file or a packaged name such as "
                        "fig8_bench (default: the scenario's)")
    parser.add_argument("--log-dir", metavar="DIR", default=None,
                        help=f"where the bus logs and controller.yaml go (default "
                        f"{DEFAULT_LOG_ROOT}/YYYYmmdd-HHMMSS)")
    parser.add_argument("--refresh", type=float, default=0.5, metavar="S",
                        help="seconds between screens (default %(default)s)")
    parser.add_argument("--no-view", action="store_true",
                        help="no live view: print events and command results only (for a "
                        "piped stdin)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds of bench time (default: until quit)")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(
    args: argparse.Namespace,
    *,
    stdin: TextIO | None = None,
    out: TextIO | None = None,
    stop: threading.Event | None = None,
) -> int:
    """The command: 0 after quit / end of input / Ctrl-C / --duration, 1 if the bench
    failed, 2 on bad input, 5 when the host bus cannot be opened or is lost."""
    out = sys.stdout if out is None else out
    try:
        _check_numbers(args)
        host_bus = _host_bus(args)
        scenario = _scenario(args)
        directory = _log_dir(args.log_dir)
        settings, _ref, _topology = build_settings(scenario, directory, mode="realtime")
    except (UsageError, ScenarioError, TopologyError) as exc:
        return _error(str(exc), EXIT_USAGE)
    except (OSError, ValueError) as exc:  # an unreadable plant file, a log dir not writable
        return _error(f"{type(exc).__name__}: {exc}", EXIT_USAGE)
    if host_bus is not None:
        try:  # before the bench is built: a bus nobody serves is one line, exit 5
            close_bus(open_bus(host_bus))
        except BusOpenError as exc:
            return _error(f"host bus {host_bus}: {exc}", EXIT_BUS)
    # --duration is the session's (from the moment the bench is up); the bench runs on
    settings = dataclasses.replace(
        settings, start_controller=False, mode="realtime", host_bus=host_bus,
        duration_s=math.inf,
    )
    config_file = settings.controller_config

    def hint(channel: str) -> str:
        bus = ["-i", "remote", "-c", channel] if host_bus is None else host_bus.cli_args()
        return " ".join(["sra-controller", "run", "--config", str(config_file), *bus])

    session = BenchSession(
        settings, directory, stdin=stdin, out=out, refresh=args.refresh,
        view=not args.no_view, duration=args.duration,
        bus_label="bridge" if host_bus is None else str(host_bus),
        stop=stop, controller_hint=hint,
    )
    try:
        report = session.run()
    except KeyboardInterrupt:  # Ctrl-C during the shutdown itself: the bench closes anyway
        return EXIT_OK
    if session.bus_lost is not None:
        label = "bridge" if host_bus is None else str(host_bus)
        return _error(f"host bus {label} lost: {session.bus_lost}", EXIT_BUS)
    return report.exit_code


# -- input -------------------------------------------------------------------------------------


def _check_numbers(args: argparse.Namespace) -> None:
    if not args.refresh > 0:
        raise UsageError(f"--refresh: expected seconds > 0, got {args.refresh}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: expected seconds > 0, got {args.duration}")


def _host_bus(args: argparse.Namespace) -> BusConfig | None:
    """The host bus: a python-can configuration, or None for a bridge of the bench's own."""
    given = [flag for flag, key in (("-i", "interface"), ("-c", "channel"), ("-b", "bitrate"),
                                    ("--bus-kwarg", "bus_kwarg"))
             if getattr(args, key, None) is not None]
    if args.bridge:
        if given:
            raise UsageError(f"--bridge serves the host bus itself; drop {'/'.join(given)} "
                             "or --bridge")
        return None
    try:
        return config_from_args(args)
    except BusConfigError as exc:
        if not given and str(exc).startswith(_NO_INTERFACE):
            return None  # no bus configured anywhere: the bridge
        raise UsageError(str(exc)) from None


def _scenario(args: argparse.Namespace) -> Scenario:
    """The scenario, with --topology and --plant put in its bench section."""
    scenario = load_scenario(args.scenario)
    bench = scenario.bench
    if args.topology is not None:
        try:
            load_topology_arg(args.topology)  # checked here: a clear message, exit 2
        except MonitorUsageError as exc:
            raise UsageError(str(exc)) from None
        bench = dataclasses.replace(bench, topology=_absolute(args.topology))
    if args.plant is not None:
        bench = dataclasses.replace(bench, plant=_absolute(args.plant))
    scenario = dataclasses.replace(scenario, bench=bench)
    if args.plant is not None and not scenario.plant_path().is_file():
        known = ", ".join(sorted(p.stem for p in PLANT_DIR.glob("*.yaml"))) or "none"
        raise UsageError(f"--plant {args.plant}: no such file, and no packaged plant of that "
                         f"name (packaged: {known})")
    return scenario


def _absolute(value: str) -> str:
    """A file given relative to the working directory, as the scenario must resolve it; a
    packaged name as it is."""
    path = Path(value)
    return str(path.resolve()) if path.is_file() else value


def _log_dir(value: str | None) -> Path:
    directory = (Path(value) if value is not None
                 else DEFAULT_LOG_ROOT / time.strftime("%Y%m%d-%H%M%S"))
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--log-dir {directory}: cannot create it: {exc.strerror or exc}"
                         ) from None
    return directory


def _error(message: str, code: int) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return code
