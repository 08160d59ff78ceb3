"""`sra-controller run`: boot the host bus, then one control cycle per SYNC until done.

The life of a run (exit codes in `ExitCode`, docs/control.md "Running"):

1. `Master.boot` (reset, identities, SDO configuration, start, axes enabled); a refusal
   is exit 3 with the node named. The F/T calibration is read from the sensor (0x2021).
2. The controller's heartbeat runs on SYNC time from the connect on (one beat every
   `timeouts.heartbeat_period` of SYNC time, `HeartbeatProducer`), so the nodes'
   consumers see their configured period whether the bench runs in real time or lockstep.
3. Each SYNC: wait for it (`BusWatch.wait_sync`; none within `timeouts.sync_loss` of wall
   clock is itself a safety trip), collect the cycle's TPDOs, `ControlCycle.step`, send the
   RPDOs, write the cycle log line. A node reboot is handled per `watch.on_reboot`.
4. A trip or a sequence abort has already put quick stop in every axis's RPDO in the
   cycle it was found; the loop keeps sending it until every axis reports stopped (or
   `SAFE_STOP_CONFIRM_S` of SYNC time), then shuts the bus down and exits 4 (trip) or 1.
5. SIGINT / SIGTERM: the same safe stop, exit 130. Logs are flushed on every path.
6. The bus fails (master/bus_guard.py: a receive raised, or the bus refused a frame):
   a quick stop is handed to the bus once, if it still takes frames, and the run ends
   at once with exit 5 and one line naming the loss; the cycle log gets its end line.

The console reports a latched trip once: the trips found in the later cycles of the safe
stop (the same reason, usually, every cycle) are counted by reason and summarised in the
safe-stop line.
"""

from __future__ import annotations

import contextlib
import enum
import json
import math
import signal
import sys
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any, TextIO

import can

from controller.config import ControllerConfig
from controller.control.ft_processing import FtCalibration
from controller.master import BootError, BusWatch, Master, RebootEvent
from controller.master.bus_guard import BusLostError, describe
from controller.master.bus_pump import BusPump
from controller.runtime.cycle import (
    CW_QUICK_STOP,
    ControlCycle,
    CycleInputs,
    CycleOutput,
    axis_stopped,
    warm_up,
)

SIGNAL_POLL_S = 0.05  # s: how often a wait for SYNC looks at SIGINT / SIGTERM
SAFE_STOP_CONFIRM_S = 1.0  # s of SYNC time to see every axis stopped after a quick stop
FT_CALIBRATION = ((0x2021, 0x2F, "force unit"), (0x2021, 0x30, "torque unit"),
                  (0x2021, 0x37, "counts per N"), (0x2021, 0x38, "counts per N·m"))


class ExitCode(enum.IntEnum):
    DONE = 0  # docking done (or --hold / --max-time ended) with no trip
    ABORTED = 1  # the sequence aborted without a safety trip (e.g. capture time-out)
    USAGE = 2  # bad command line or configuration
    BOOT_FAILED = 3  # the bus is not what the configuration says
    SAFETY_TRIP = 4  # the safety supervisor stopped the arm
    BUS_ERROR = 5  # the bus could not be opened, or failed (was lost) while running
    INTERRUPTED = 130  # SIGINT / SIGTERM: safe stop, clean shutdown


@dataclass
class RunResult:
    code: ExitCode
    reason: str
    cycles: int
    final_state: str


class Console:
    """The readable log: one line per state change, trip and phase, prefixed by cycle."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet

    def say(self, text: str, cycle: int | None = None, t: float | None = None) -> None:
        if self.quiet:
            return
        where = "" if cycle is None else f"[cycle {cycle:6d}  t = {t:8.3f} s] "
        print(f"sra-controller: {where}{text}", file=self.stream, flush=True)


class CycleLog:
    """JSON lines, one object per cycle (plus event lines), flushed as written."""

    def __init__(self, path: str | Path | None) -> None:
        self._file: IO[str] | None = None
        if path is not None:
            self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed in close)

    def write(self, record: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=True) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class _BootInterruptedError(BaseException):  # as KeyboardInterrupt: no `except Exception` holds it
    """A signal during the boot: nothing moves yet, so the boot just ends (exit 130)."""


class _Stop:
    """Set by a signal handler; the loop checks it once per cycle. During the boot
    (`booting`) the handler raises instead: the boot's waits (boot-ups, SDO answers) would
    otherwise hold a SIGTERM for up to timeouts.boot."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.booting = False

    def handler(self, signum: int, _frame: FrameType | None) -> None:
        self.reason = f"interrupted by {signal.Signals(signum).name}"
        if self.booting:
            self.booting = False  # once: the shutdown that follows is not interrupted
            raise _BootInterruptedError(self.reason)


@contextmanager
def _signals(stop: _Stop) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, stop.handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class RunLoop:
    """One run of the controller against the bus of `config` (module docstring)."""

    def __init__(
        self,
        config: ControllerConfig,
        *,
        bus: dict[str, Any] | None = None,
        console: Console | None = None,
        cycle_log: str | Path | None = None,
        hold: bool = False,
        max_time: float | None = None,
        law: str | None = None,
    ) -> None:
        self.config = config
        self.master = Master(config, bus=bus)
        self.console = console or Console()
        self.log = CycleLog(cycle_log)
        self.hold = hold
        self.max_time = max_time
        self.law = law
        self._stop = _Stop()
        self._reboots: list[RebootEvent] = []
        self._reboot_lock = threading.Lock()
        self._pump: BusPump | None = None  # the cyclic phase's (bus_pump.py)

    # -- phases ------------------------------------------------------------------------------

    def run(self) -> RunResult:
        with _signals(self._stop):
            try:
                return self._run()
            finally:
                self.log.close()

    def _run(self) -> RunResult:
        say = self.console.say
        warm_up(self.config)
        try:
            self.master.connect()
        except Exception as exc:  # python-can's CanError, OSError, interface errors
            return self._result(ExitCode.BUS_ERROR, f"cannot open the bus: {describe(exc)}",
                                0, "boot")
        try:
            say(f"booting {len(self.config.nodes)} nodes, {len(self.config.axes)} axes "
                f"({self.config.name})")
            try:
                self._stop.booting = True
                try:
                    self.master.boot()
                    calibration = self._calibration()
                finally:
                    self._stop.booting = False
            except _BootInterruptedError as exc:
                return self._result(ExitCode.INTERRUPTED, str(exc), 0, "boot")
            except (BootError, can.CanError) as exc:
                lost = self.master.bus_lost  # no answer because there is no bus any more
                if lost is not None or isinstance(exc, can.CanError):
                    why = lost or f"a frame was refused: {describe(exc)}"
                    return self._result(ExitCode.BUS_ERROR,
                                        f"bus lost: {why} (during the boot)", 0, "boot")
                return self._result(ExitCode.BOOT_FAILED, f"boot failed: {exc}", 0, "boot")
            if self._stop.reason:
                return self._result(ExitCode.INTERRUPTED, self._stop.reason, 0, "boot")
            say("boot complete: every node operational, every axis operation enabled")
            return self._cycles(calibration)
        finally:
            self.master.close()

    def _calibration(self) -> FtCalibration:
        sensor = self.config.ft.sensor
        values = [self.master.read_value(sensor, i, s, what) for i, s, what in FT_CALIBRATION]
        try:
            return FtCalibration.from_device(*values)
        except ValueError as exc:
            raise BootError(f"{sensor}: {exc}") from exc

    def _on_reboot(self, event: RebootEvent) -> None:
        with self._reboot_lock:  # notifier thread: no SDO here, the loop handles it
            self._reboots.append(event)

    def _take_reboots(self) -> list[RebootEvent]:
        with self._reboot_lock:
            events, self._reboots = self._reboots, []
        return events

    def _cycles(self, calibration: FtCalibration) -> RunResult:
        from controller.runtime.pdo_io import CyclicIo  # after boot: needs the PDO maps

        config, say = self.config, self.console.say
        watch = BusWatch(self.master.network, config, on_reboot=self._on_reboot)
        io = CyclicIo(self.master, watch, config)
        cycle = ControlCycle(config, calibration, hold=self.hold, law=self.law)
        watch.start()
        io.start()
        pump = BusPump(self.master.network)
        pump.start()  # from here the loop reads the bus itself while it waits
        watch.pump = io.pump = self._pump = pump
        last = watch.cycle
        first: int | None = None
        confirm_until: int | None = None
        out: CycleOutput | None = None
        sync_lost = False
        trip_reported = False
        later_trips: Counter[str] = Counter()  # trips after the first, by reason
        k = 0
        try:
            while True:
                n = self._next_sync(watch, last)
                if n is None and self._stop.reason:
                    n = last  # interrupted while waiting: stop now, not after a SYNC loss
                elif n is None:
                    sync_lost = True
                    n = last  # no new cycle: the supervisor sees the SYNC age
                if first is None:
                    first = n
                    cycle.start(0, 0.0)
                    say("control loop running on SYNC", n - first, 0.0)
                k = n - first
                t = k * config.period
                frames = io.collect(n) if not sync_lost else None
                abort = self._stop.reason or self._reboot_abort(say, k, t)
                if self.max_time is not None and t >= self.max_time - 1e-9 and not abort:
                    return self._finish(cycle, io, ExitCode.DONE,
                                        f"--max-time {self.max_time:g} s reached", k)
                inputs = CycleInputs(
                    cycle=k,
                    t=t,
                    axes=frames.axes if frames else (None,) * len(config.axes),
                    ft_counts=frames.ft_counts if frames else None,
                    ft_status=frames.ft_status if frames else None,
                    ft_counter=frames.ft_counter if frames else None,
                    emcy=watch.take_emcy(),
                    heartbeat_age=watch.heartbeat_age(),
                    sync_age=watch.sync_age(),
                    missing=frames.missing if frames else ("SYNC",),
                    abort=abort,
                )
                was_stopped = cycle.stopped_at is not None
                out = cycle.step(inputs)
                io.send(out.controlwords, out.positions)
                self.log.write(out.log)
                for tr in out.transitions:
                    say(f"{tr['from']} → {tr['to']}: {tr['reason']}", tr["cycle"], tr["t"])
                for trip in out.trips:
                    name = trip.reason.name.lower()
                    if trip_reported:
                        later_trips[name] += 1  # latched: reported once, then counted
                    else:
                        say(f"SAFETY TRIP {name}: {trip.detail}", k, t)
                        trip_reported = True
                if out.quick_stop and not was_stopped:
                    say("quick stop sent to every axis", k, t)
                    confirm_until = k + math.ceil(SAFE_STOP_CONFIRM_S / config.period)
                if out.quick_stop:
                    assert confirm_until is not None
                    stopped = [sw is not None and axis_stopped(sw)
                               for sw in out.log["statuswords"]]
                    if all(stopped) or k >= confirm_until or sync_lost or self._stop.reason:
                        detail = "every axis stopped" if all(stopped) else (
                            "not every axis confirmed stopped")
                        say(f"safe stop: {detail}{_summary(later_trips)}", k, t)
                        return self._finish(cycle, io, self._stop_code(cycle), "", k)
                elif cycle.finished:
                    return self._finish(cycle, io, ExitCode.DONE, "docking done", k)
                last = n
                sync_lost = False
        except (BusLostError, can.CanError) as exc:  # can.CanError: the bus refused a set-point
            how = str(exc) if isinstance(exc, BusLostError) else f"a frame was refused: {exc}"
            return self._bus_lost(cycle, io, out, k, how)
        finally:
            watch.pump = io.pump = self._pump = None
            pump.stop()
            io.stop()
            watch.stop()

    def _bus_lost(self, cycle: ControlCycle, io: Any, out: CycleOutput | None, k: int,
                  how: str) -> RunResult:
        """The bus failed: one quick stop handed to it if it still takes frames (at the
        last set-point), the end line, exit 5. No wait: nothing can be confirmed."""
        n = len(self.config.axes)
        positions = out.positions if out is not None else (0,) * n
        try:
            io.send((CW_QUICK_STOP,) * n, positions)
            stop = "quick stop handed to the bus"
        except can.CanError:
            stop = "the bus takes no frames: no quick stop sent"
        reason = f"bus lost: {how}; {stop}"
        if cycle.first_trip is not None:  # the loss came during a trip's safe stop
            reason += f" (after the safety trip {cycle.first_trip.reason.value})"
        return self._result(ExitCode.BUS_ERROR, reason, k, cycle.state,
                            where=(k, k * self.config.period))

    def _next_sync(self, watch: BusWatch, last: int) -> int | None:
        """The next SYNC count, None after timeouts.sync_loss (or at once on a signal)."""
        remaining = self.config.timeouts.sync_loss
        while remaining > 0 and not self._stop.reason:
            step = min(SIGNAL_POLL_S, remaining)
            n = watch.wait_sync(last, step)
            if n is not None:
                return n
            remaining -= step
        return None

    def _reboot_abort(self, say: Callable[..., None], k: int, t: float) -> str | None:
        for event in self._take_reboots():
            say(f"node {event.name} (node {event.node}) rebooted", k, t)
            if self.config.watch.on_reboot == "abort":
                return f"node {event.name} (node {event.node}) rebooted mid-run"
            try:
                with self._sdo_work():
                    self.master.reconfigure(event.name)
                say(f"node {event.name} reconfigured", k, t)
            except BootError as exc:
                return f"node {event.name} rebooted and could not be reconfigured: {exc}"
        return None

    def _sdo_work(self) -> contextlib.AbstractContextManager[None]:
        """SDO answers need the notifier thread: give it back for the block."""
        return self._pump.threaded() if self._pump is not None else contextlib.nullcontext()

    def _stop_code(self, cycle: ControlCycle) -> ExitCode:
        if cycle.first_trip is not None:
            return ExitCode.SAFETY_TRIP
        if self._stop.reason:
            return ExitCode.INTERRUPTED
        return ExitCode.ABORTED

    def _finish(self, cycle: ControlCycle, io: Any, code: ExitCode, reason: str,
                k: int) -> RunResult:
        if not reason:
            trip = cycle.first_trip
            reason = (f"{trip.reason.value}: {trip.detail}" if trip is not None
                      else cycle.sequence.abort_reason or cycle.abort_reason
                      or self._stop.reason or cycle.state)
        return self._result(code, reason, k, cycle.state)

    def _result(self, code: ExitCode, reason: str, cycles: int, state: str,
                where: tuple[int, float] | None = None) -> RunResult:
        """Every exit: the cycle log's end line, the console's exit line."""
        self.log.write({"event": "end", "exit_code": int(code), "reason": reason,
                        "cycle": cycles, "state": state})
        cycle, t = where if where is not None else (None, None)
        self.console.say(f"exit {int(code)} ({code.name.lower()}): {reason}", cycle, t)
        return RunResult(code, reason, cycles, state)


def _summary(later: Counter[str]) -> str:
    """The trips after the first, by reason: `; later trips: heartbeat_lost ×20`."""
    if not later:
        return ""
    return "; later trips: " + ", ".join(f"{name} ×{n}" for name, n in later.most_common())
