"""`hil monitor`: the decoded live view of a CANopen bus, redrawn every --refresh seconds.

What it is for: watching a bench (or a real bus) the way the controller sees it: NMT
states and heartbeat ages, CiA 402 axes, F/T readings, bus load, SYNC, recent EMCYs. It
only listens; everything comes from the frames (hil/live/state.py). The bus is named by
python-can's conventions (`-i/-c/-b`, then CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, then
can.conf); `--topology` names the nodes; `--log FILE` also records every frame with
python-can's `can.Logger` (format by suffix), stopped in a `finally` so the file is
complete after Ctrl-C too.

`LiveView` is the same view without a bus: `feed(msg)` from wherever frames come from
(a FrameHub tap: `hub.add_tap(view.tap)`), `screen()` whenever a screen is wanted. It
locks, so frames may come from one thread while another draws.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import can

from hil.canopen.bus_loss import BusLostError, RecvFailures
from hil.canopen.busconfig import (
    BusConfig,
    BusConfigError,
    BusOpenError,
    add_bus_arguments,
    close_bus,
    config_from_args,
    open_bus,
)
from hil.commands.terminal import handle_sigterm, is_tty
from hil.exit_codes import EXIT_BUS, EXIT_OK, EXIT_USAGE
from hil.live.render import render
from hil.live.state import DEFAULT_BITRATE, LiveBusState
from hil.topology import DEFAULT_TOPOLOGY, Topology, TopologyError, load_topology

__all__ = ["LiveView", "load_topology_arg", "register", "run", "watch"]


PROG = "hil monitor"
CLEAR_SCREEN = "\x1b[H\x1b[2J"  # cursor home, erase display
_WAKE_S = 0.2  # longest wait in recv: the stop flag and Ctrl-C stay responsive
_TIMESTAMP_TRUST_S = 60.0  # frame timestamps further than this from the wall clock are not


class UsageError(Exception):
    """Bad input: one line on stderr, exit code 2."""


class LiveView:
    """A bus-agnostic live view: a `LiveBusState` and its screen, safe across threads.

    `clock` (seconds, e.g. ``lambda: loop.clock.now_us / 1e6``) times frames fed without
    `t` and is "now" for the screen; without it frames are timed by their timestamps and
    the screen is drawn as of the newest frame.
    """

    def __init__(
        self,
        topology: Topology | None = None,
        *,
        bus: str | None = None,
        bitrate: int | None = None,
        label: str = "",
        emcy_history: int = 10,
        width: int = 120,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.state = LiveBusState(topology, bus=bus, bitrate=bitrate, label=label,
                                  emcy_history=emcy_history)
        self.width = width
        self.clock = clock
        self._lock = threading.Lock()

    def feed(self, msg: can.Message, t: float | None = None) -> None:
        """One frame seen at `t` s (default: the clock, else the frame's timestamp)."""
        if t is None and self.clock is not None:
            t = self.clock()
        with self._lock:
            self.state.feed(msg, t)

    def tap(self, msg: can.Message, direction: Any = None) -> None:
        """FrameHub tap signature: `hub.add_tap(view.tap)`."""
        self.feed(msg)

    def screen(self, now: float | None = None, width: int | None = None) -> str:
        """The text screen as of `now` (default: the clock, else the newest frame)."""
        if now is None and self.clock is not None:
            now = self.clock()
        with self._lock:
            return render(self.state, self.width if width is None else width, now)


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "monitor",
        help="decoded live view of a CANopen bus (NMT, CiA 402 axes, F/T, load, EMCY)",
        description=(
            "Listen on a bus and redraw a decoded view of it every --refresh seconds: node "
            "NMT states and heartbeat ages, CiA 402 axis states, positions and controlwords, "
            "F/T readings, bus load at the nominal bitrate, SYNC, recent EMCYs. PDOs are "
            "decoded with the EDS defaults of each node's kind and the remaps seen on the "
            "bus. Ctrl-C stops it."
        ),
        epilog=(
            'exit codes: 0 stopped (--duration, Ctrl-C, SIGTERM); 2 bad input; 5 the bus '
            'could not be opened, or was lost (docs/cli.md "Exit codes")'
        ),
    )
    parser.add_argument("--topology", metavar="FILE_OR_NAME", default=None,
                        help="bench topology naming the nodes: a YAML file or a packaged "
                        f"name ({DEFAULT_TOPOLOGY.stem}); default: nodes are 'node N'")
    parser.add_argument("--bus", metavar="NAME", default=None,
                        help="which bus of the topology this is (default: its host bus)")
    parser.add_argument("--refresh", type=float, default=0.5, metavar="S",
                        help="seconds between screens (default %(default)s)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument("--once", action="store_true",
                        help="print a single screen, at the end (after --duration, or after "
                        "one --refresh period without it)")
    parser.add_argument("--log", metavar="FILE", default=None,
                        help="also record every frame with python-can's can.Logger, format by "
                        "suffix: .blf (suggested), .asc, .csv, .log, .trc, .txt, .db")
    parser.add_argument("--width", type=int, default=120, metavar="N",
                        help="screen width in characters (default %(default)s)")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(
    args: argparse.Namespace,
    *,
    stop: threading.Event | None = None,
    out: TextIO | None = None,
) -> int:
    """The command: exit code 0 after --duration, Ctrl-C, SIGTERM or `stop`; 2 on bad input;
    5 when the bus cannot be opened or is lost (one line each).

    Tests and a bench call it from a thread with their own `stop` event and `out`.
    """
    out = sys.stdout if out is None else out
    try:
        _check_numbers(args)
        topology = load_topology_arg(args.topology)
        bus_name = _bus_name(topology, args.bus)
        config = _resolve(args)
    except (UsageError, TopologyError) as exc:
        return _error(str(exc))
    bitrate = config.bitrate
    if bitrate is None and topology is not None and bus_name is not None:
        bitrate = topology.bus(bus_name).bitrate
    try:
        bus = open_bus(config)
    except BusOpenError as exc:
        return _error(f"{_what(args, 'channel')} {config.channel!r} (interface "
                      f"{config.interface!r}): {exc}", EXIT_BUS)
    except KeyboardInterrupt:
        return EXIT_OK
    try:
        try:
            logger = _open_logger(args.log)
        except UsageError as exc:
            return _error(str(exc))
        view = LiveView(topology, bus=bus_name, bitrate=bitrate or DEFAULT_BITRATE,
                        label=str(config), width=args.width)
        try:
            watch(bus, view, refresh=args.refresh, duration=args.duration, once=args.once,
                  logger=logger, out=out, stop=stop)
        except KeyboardInterrupt:
            pass  # Ctrl-C is the normal way to stop
        except BusLostError as exc:
            return _error(f"bus {config} lost: {exc}", EXIT_BUS)
        except BrokenPipeError:  # `hil monitor | head`: the reader left; that is a stop too
            _silence_stdout(out)
        finally:
            if logger is not None:
                logger.stop()  # flushes and closes: a BLF file is complete only after this
    except KeyboardInterrupt:
        pass  # a second Ctrl-C during shut-down; the bus is closed below
    finally:
        close_bus(bus)
    return EXIT_OK


def watch(
    bus: can.BusABC,
    view: LiveView,
    *,
    refresh: float = 0.5,
    duration: float | None = None,
    once: bool = False,
    logger: can.Listener | None = None,
    out: TextIO | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Receive, feed, redraw until `duration`, `stop` or Ctrl-C; returns frames received.

    KeyboardInterrupt propagates to the caller (which owns the bus and the logger).
    Without `stop`, in the main thread, SIGTERM stops it like Ctrl-C. A bus whose `recv`
    keeps failing (hil/canopen/bus_loss.py) raises `BusLostError`.
    """
    out = sys.stdout if out is None else out
    tty = is_tty(out)
    own_stop = stop is None
    stop = threading.Event() if stop is None else stop
    restore = handle_sigterm(stop) if own_stop else None
    start = time.monotonic()
    end = start + (duration if duration is not None else (refresh if once else float("inf")))
    next_draw = start + refresh
    frames = 0
    failures = RecvFailures()
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            if not once and now >= next_draw:
                _draw(view, out, tty)
                next_draw = max(next_draw + refresh, now + refresh / 2)
            wake = min(end, next_draw if not once else end)
            try:
                msg = bus.recv(timeout=max(0.0, min(_WAKE_S, wake - now)))
            except Exception as exc:  # an interface's own failure: a hiccup, or the end
                lost = failures.failed(exc)
                if lost is not None:
                    raise BusLostError(lost) from None
                stop.wait(0.01)  # do not spin on a broken bus
                continue
            failures.ok()
            if msg is None:
                continue
            frames += 1
            if logger is not None:
                logger(msg)
            view.feed(msg, _frame_time(msg))
        if once or not tty:
            _draw(view, out, tty and not once)
    finally:
        if restore is not None:
            restore()
    return frames


# -- helpers ------------------------------------------------------------------------------------


def load_topology_arg(value: str | None) -> Topology | None:
    """--topology: a file, or the name of a packaged topology (hil/data/NAME.yaml)."""
    if value is None:
        return None
    path = Path(value)
    if path.is_file():
        return load_topology(path)
    packaged = DEFAULT_TOPOLOGY.parent / f"{value}.yaml"
    if "/" not in value and packaged.is_file():
        return load_topology(packaged)
    known = sorted(p.stem for p in DEFAULT_TOPOLOGY.parent.glob("*.yaml"))
    raise UsageError(f"--topology {value}: no such file, and no packaged topology of that "
                     f"name (packaged: {', '.join(known) or 'none'})")


def _bus_name(topology: Topology | None, name: str | None) -> str | None:
    if topology is None:
        if name is not None:
            raise UsageError("--bus names a bus of a topology: give --topology too")
        return None
    if name is None:
        return topology.host_bus
    known = [b.name for b in topology.buses]
    if name not in known:
        raise UsageError(f"--bus {name}: topology {topology.name!r} has no such bus; "
                         f"expected one of {', '.join(known)}")
    return name


def _check_numbers(args: argparse.Namespace) -> None:
    if not args.refresh > 0:
        raise UsageError(f"--refresh: expected seconds > 0, got {args.refresh}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: expected seconds > 0, got {args.duration}")
    if args.width < 40:
        raise UsageError(f"--width: expected at least 40 characters, got {args.width}")


_FLAGS = {"interface": "-i/--interface", "channel": "-c/--channel", "bitrate": "-b/--bitrate"}


def _what(args: argparse.Namespace, key: str) -> str:
    """Where a bus setting came from, for an error message: flag, variable or can.conf."""
    if getattr(args, key, None) is not None:
        return _FLAGS[key]
    variable = f"CAN_{key.upper()}"
    if os.environ.get(variable):
        return variable
    return f"{key} (from can.conf)"


def _resolve(args: argparse.Namespace) -> BusConfig:
    try:
        return config_from_args(args)
    except BusConfigError as exc:
        text = str(exc)
        if "known interfaces" in text:
            raise UsageError(f"{_what(args, 'interface')}: {text}") from None
        if text.startswith("bitrate"):
            raise UsageError(f"{_what(args, 'bitrate')}: {text}") from None
        raise UsageError(text) from None


def _open_logger(path: str | None) -> can.Listener | None:
    if path is None:
        return None
    if not Path(path).suffix:
        raise UsageError(f"--log {path}: the suffix names the format; e.g. {path}.blf "
                         "(suggested), .asc, .csv, .log, .trc, .txt")
    try:
        return can.Logger(path)
    except ValueError as exc:
        raise UsageError(f"--log {path}: {exc}; use .blf (suggested), .asc, .csv, .log, .trc, "
                         ".txt or .db") from None
    except ImportError as exc:
        raise UsageError(f"--log {path}: this format needs an optional package: {exc}") from None
    except OSError as exc:
        raise UsageError(f"--log {path}: cannot open for writing: {exc.strerror or exc}"
                         ) from None


def _frame_time(msg: can.Message) -> float:
    """The frame's timestamp when it is wall-clock time (virtual, socketcan), else now."""
    wall = time.time()
    ts = float(msg.timestamp or 0.0)
    return ts if ts > 0 and abs(ts - wall) < _TIMESTAMP_TRUST_S else wall


def _draw(view: LiveView, out: TextIO, clear: bool) -> None:
    screen = view.screen(now=time.time())
    out.write((CLEAR_SCREEN + screen) if clear else (screen + "\n"))
    out.flush()


def _silence_stdout(out: TextIO) -> None:
    """After a broken pipe, point stdout at /dev/null so the exit flush does not fail."""
    if out is sys.stdout:
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())






def _error(message: str, code: int = EXIT_USAGE) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return code
