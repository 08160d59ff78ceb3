"""`hil device KIND`: one emulated CANopen node, standalone, in real time, on any bus.

What it is for: poking a device with a third-party master (canopen, CANopen Magic, a
controller under development) without a whole bench. The node runs in the emulation
loop's real-time mode, so its heartbeat and event-timer PDOs keep their periods whether
or not anyone sends SYNC (DESIGN "Time is SYNC"). The kind comes from `hil.devices`.

`run(args, stop=..., out=...)` is the whole command; the CLI calls it from the main thread
(Ctrl-C / SIGTERM end it), tests and benchmarks call it from a thread with their own
`stop` event, so one piece of code serves the command line and the in-process checks.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TextIO

import can
from canopen.objectdictionary import ObjectDictionary

from hil.canopen.busconfig import (
    BusConfig,
    BusConfigError,
    BusOpenError,
    add_bus_arguments,
    close_bus,
    config_from_args,
    open_bus,
)
from hil.canopen.decode import FrameDecoder, format_frame
from hil.canopen.eds import load_od
from hil.canopen.loop import EmulationLoop
from hil.canopen.node import EmulatedNode
from hil.canopen.od import set_start_value
from hil.commands.terminal import handle_sigterm
from hil.devices import DEVICE_KINDS, UnknownDeviceKindError, device_kind
from hil.exit_codes import EXIT_BUS, EXIT_FAILED, EXIT_OK, EXIT_USAGE

PROG = "hil device"
#: CiA 301 objects every EDS must have (device type, error register, identity).
MANDATORY_OBJECTS = {0x1000: "device type", 0x1001: "error register", 0x1018: "identity"}
HEARTBEAT_INDEX = 0x1017
_WAKE_S = 0.2  # how often the main thread looks at the stop flag


Builder = Callable[..., tuple[EmulatedNode, list[EmulatedNode]]]
"""A kind's ``build(args, od, node_id, hub, loop, name) -> (node, companions)``."""


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""


def register(subparsers: Any) -> argparse.ArgumentParser:
    kinds = "; ".join(f"{name}: {kind.summary}" for name, kind in sorted(DEVICE_KINDS.items()))
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "device",
        help="run one emulated CANopen device standalone, in real time",
        description=(
            "Run one emulated CANopen node on a bus, in real time (heartbeat and event "
            "timers keep their periods without SYNC), until Ctrl-C or SIGTERM. "
            f"Kinds: {kinds}."
        ),
        epilog=(
            'exit codes: 0 stopped (Ctrl-C, SIGTERM); 1 node code raised; 2 bad input; 5 the '
            'bus could not be opened, or was lost (docs/cli.md "Exit codes")'
        ),
    )
    parser.add_argument("kind", metavar="KIND", help="device kind: " + ", ".join(DEVICE_KINDS))
    parser.add_argument("--eds", metavar="FILE", default=None,
                        help="EDS file (default: the kind's packaged EDS)")
    parser.add_argument("--node-id", type=int, required=True, metavar="N",
                        help="CANopen node id, 1..127")
    parser.add_argument("--heartbeat", type=int, default=None, metavar="MS",
                        help="producer heartbeat time 0x1017 in ms, 0..65535, as the "
                        "device's default (kept through resets); default: the EDS value")
    parser.add_argument("--log", metavar="FILE", default=None,
                        help="append every frame, decoded, to FILE")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="print every frame, decoded, on stdout")
    for name, kind in sorted(DEVICE_KINDS.items()):
        if kind.options:
            group = parser.add_argument_group(f"options of kind {name}")
            for option in kind.options:
                group.add_argument(*option.flags, **dict(option.kwargs))
    add_bus_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(
    args: argparse.Namespace,
    *,
    stop: threading.Event | None = None,
    out: TextIO | None = None,
) -> int:
    """Run the device until ``stop`` is set (CLI: until Ctrl-C or SIGTERM); exit code.

    Without ``stop`` and in the main thread, SIGTERM is handled like Ctrl-C.
    """
    out = sys.stdout if out is None else out
    try:
        node_cls, builder, od, eds = _prepare(args)
        config = config_from_args(args)
        log_file = _open_log(args.log)
    except (UsageError, BusConfigError) as exc:
        return _error(str(exc), EXIT_USAGE)
    except KeyboardInterrupt:  # Ctrl-C while starting: stopped before it ran
        return EXIT_OK
    try:
        try:
            bus = open_bus(config)
        except BusOpenError as exc:
            return _error(str(exc), EXIT_BUS)
        try:
            return _serve(args, node_cls, builder, od, eds, config, bus, stop, out, log_file)
        finally:
            close_bus(bus)
    except KeyboardInterrupt:  # during start-up or shut-down; everything is closed by now
        return EXIT_OK
    finally:
        if log_file is not None:
            log_file.close()


# -- input checks -------------------------------------------------------------------------------


def _prepare(
    args: argparse.Namespace,
) -> tuple[type[EmulatedNode], Builder | None, ObjectDictionary, Path]:
    """Kind, node id, heartbeat and EDS checked; the dictionary parsed for this node id."""
    try:
        kind = device_kind(args.kind)
    except UnknownDeviceKindError as exc:
        raise UsageError(str(exc)) from None
    if not 1 <= args.node_id <= 127:
        raise UsageError(f"--node-id: expected a node id 1..127, got {args.node_id}")
    if args.heartbeat is not None and not 0 <= args.heartbeat <= 0xFFFF:
        raise UsageError(f"--heartbeat: expected 0..65535 ms (UNSIGNED16), got {args.heartbeat}")
    if args.eds is not None:
        eds, what = Path(args.eds), f"--eds {args.eds}"
    else:
        eds = kind.default_eds()
        what = f"default EDS of kind {args.kind!r} ({eds})"
    if not eds.is_file():
        problem = "is a directory" if eds.is_dir() else "does not exist"
        raise UsageError(f"{what}: {problem}; expected a CiA 306 EDS file")
    try:
        node_cls = kind.load_class()
        builder = kind.load_builder()
    except (ImportError, AttributeError, TypeError) as exc:
        raise UsageError(f"device kind {args.kind!r}: cannot load {kind.target}: {exc}") from None
    with _held_warnings("canopen") as warnings:
        try:
            od = load_od(eds, args.node_id)
        except Exception as exc:  # configparser, decoding, value errors: all "not an EDS"
            raise UsageError(f"{what}: not a readable CiA 306 EDS file: {_one_line(exc)}") from None
    missing = [f"0x{i:04X} ({name})" for i, name in MANDATORY_OBJECTS.items() if i not in od]
    if missing:
        raise UsageError(
            f"{what}: not a CiA 301 device description: no object {', '.join(missing)}"
        )
    for record in warnings:  # the parser's complaints about a usable EDS still get shown
        logging.getLogger(record.name).handle(record)
    if args.heartbeat is not None:
        if HEARTBEAT_INDEX not in od:
            raise UsageError(f"--heartbeat: {what} has no object 0x1017 (producer heartbeat)")
        set_start_value(od[HEARTBEAT_INDEX], args.heartbeat)
    return node_cls, builder, od, eds


class _Collector(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextlib.contextmanager
def _held_warnings(name: str) -> Iterator[list[logging.LogRecord]]:
    """Hold back a logger's warnings: a rejected EDS gets one error line, not two."""
    logger = logging.getLogger(name)
    collector, propagate = _Collector(), logger.propagate
    logger.addHandler(collector)
    logger.propagate = False
    try:
        yield collector.records
    finally:
        logger.removeHandler(collector)
        logger.propagate = propagate


def _open_log(path: str | None) -> IO[str] | None:
    if path is None:
        return None
    try:
        return open(path, "a", encoding="utf-8", buffering=1)  # closed by run()
    except OSError as exc:
        raise UsageError(f"--log {path}: cannot open for appending: {exc.strerror}") from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _error(message: str, code: int) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return code


# -- running ------------------------------------------------------------------------------------


def _serve(
    args: argparse.Namespace,
    node_cls: type[EmulatedNode],
    builder: Builder | None,
    od: ObjectDictionary,
    eds: Path,
    config: BusConfig,
    bus: can.BusABC,
    stop: threading.Event | None,
    out: TextIO,
    log_file: IO[str] | None,
) -> int:
    loop = EmulationLoop()
    try:
        hub = loop.add_hub("bus", bus)
        name = f"{args.kind}{args.node_id}"
        companions: list[EmulatedNode] = []
        try:
            if builder is None:
                node = node_cls(od, args.node_id, hub, loop.clock, name=name)
            else:
                node, companions = builder(args, od, args.node_id, hub, loop, name)
        except (ValueError, KeyError, TypeError) as exc:
            return _error(f"cannot build a {args.kind!r} node from {eds}: {_one_line(exc)}",
                          EXIT_USAGE)
        lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        if args.verbose or log_file is not None:
            decoder = FrameDecoder(node.pdo_layout)

            def tap(msg: can.Message, direction: str) -> None:
                # Decoded here, in the loop thread, while the PDO layouts are those of the
                # frame's moment; written by the main thread, so a slow stdout never
                # holds up the node.
                lines.put(f"{direction}  {format_frame(msg, decoder.decode(msg))}")

            hub.add_tap(tap)
        if stop is None:
            stop = threading.Event()
            restore = handle_sigterm(stop)
        else:
            restore = None
        heartbeat = node.od.get(HEARTBEAT_INDEX, 0) if node.od.has(HEARTBEAT_INDEX) else 0
        beat = f"heartbeat {heartbeat} ms" if heartbeat else "heartbeat off"
        t0 = time.monotonic()
        try:
            loop.start_realtime()
            for companion in companions:  # e.g. a Maestro's drives, before the Maestro
                loop.call(companion.power_on)
            loop.call(node.power_on)
            print(f"{PROG}: {args.kind} node {args.node_id} on {config}, EDS {eds}, {beat}; "
                  "real time; Ctrl-C to stop", file=out, flush=True)
            _pump(lines, stop, out if args.verbose else None, log_file,
                  lost=lambda: hub.bus_lost is not None)
        except KeyboardInterrupt:
            pass
        finally:
            if restore is not None:
                restore()
            loop.stop()
        _drain(lines, out if args.verbose else None, log_file)
        counts = (f"{hub.frames_tx - hub.send_errors} frames sent"
                  + (f" ({hub.send_errors} more not taken by the bus)" if hub.send_errors else "")
                  + f", {hub.frames_rx} received")
        if hub.bus_lost is not None:
            return _error(f"bus {config} lost after {time.monotonic() - t0:.1f} s: "
                          f"{hub.bus_lost}; {counts}", EXIT_BUS)
        print(f"{PROG}: stopped after {time.monotonic() - t0:.1f} s; {counts}", file=out,
              flush=True)
    finally:
        loop.close()
    if loop.errors:
        first = loop.errors[0]
        return _error(f"{len(loop.errors)} exception(s) in node code; first: {first}",
                      EXIT_FAILED)
    return EXIT_OK




def _pump(
    lines: queue.SimpleQueue[str],
    stop: threading.Event,
    out: TextIO | None,
    log_file: IO[str] | None,
    lost: Callable[[], bool] = lambda: False,
) -> None:
    """Write frame lines as they come until ``stop`` is set or the bus is ``lost``
    (short waits: Ctrl-C works, a lost bus ends it within ``_WAKE_S``)."""
    while not stop.is_set() and not lost():
        try:
            line = lines.get(timeout=_WAKE_S)
        except queue.Empty:
            continue
        _write(line, out, log_file)
        _drain(lines, out, log_file)


def _drain(lines: queue.SimpleQueue[str], out: TextIO | None, log_file: IO[str] | None) -> None:
    while True:
        try:
            line = lines.get_nowait()
        except queue.Empty:
            break
        _write(line, out, log_file)
    for stream in (out, log_file):
        if stream is not None:
            with contextlib.suppress(OSError, ValueError):
                stream.flush()


def _write(line: str, out: TextIO | None, log_file: IO[str] | None) -> None:
    if out is not None:
        out.write(line + "\n")
    if log_file is not None:
        log_file.write(line + "\n")
