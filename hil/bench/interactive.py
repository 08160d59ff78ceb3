"""An interactive bench session: someone else's controller on the host bus, a person at a prompt.

Why a module of its own: `hil bench` (hil/commands/bench.py) is argument handling; what it
runs is here, so tests drive the same session with their own stdin and stdout.

* `BenchFaults` is the `FaultTarget` of the prompt language (hil/live/commands.py) on a
  `Bench`: every fault is carried out in the emulation loop's thread (`loop.call`), where
  node code runs, and acts on the emulated nodes only; the controller learns of it over
  the bus.
* `BenchSession` runs `Bench.run()` in a background thread and, in the caller's thread,
  redraws the live view (a `LiveView` tapped on the host hub, timed by the bench clock),
  prints the bench's events and applies the command lines a reader thread takes from
  stdin. `quit`, end of input, Ctrl-C, SIGTERM, `stop` or `duration` end it; the bench
  then closes everything and completes its bus logs, whose paths are printed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import queue
import shutil
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import can

from hil.bench.runner import RPDO_BASES, Bench, BenchError, BenchResult, BenchSettings
from hil.canopen.faults import EMCY, HB, RPDO, SDO, TPDO, FaultRule, frame_kind
from hil.canopen.hub import Direction, FrameHub
from hil.commands.monitor import LiveView
from hil.commands.terminal import handle_sigterm, is_tty
from hil.exit_codes import EXIT_BUS
from hil.live.commands import CommandError, NodeRef, apply_command, parse_command

__all__ = ["BenchFaults", "BenchSession", "SessionReport"]

CLEAR_SCREEN = "\x1b[H\x1b[2J"  # cursor home, erase display
PROMPT_HINT = "fault> type a command ('help' lists them), 'quit' to stop"
#: Frame kinds whose COB-ID names a node (the node id is its low 7 bits).
_NODE_KINDS = frozenset({EMCY, TPDO, RPDO, SDO, HB})
_EOF = None  # the reader's sentinel: end of input
_WAKE_S = 0.1  # longest wait of the session loop: Ctrl-C and stop stay responsive
_READY_POLL_S = 0.05
_CALL_TIMEOUT_S = 5.0
_RECENT = 5  # command results kept on the screen


class BenchFaults:
    """The prompt's `FaultTarget` on a running `Bench` (module docstring).

    `attach(hub)` puts its SYNC counter on the host hub (before the loop runs): the F/T
    dropout ends after a number of host SYNCs, also before the controller's control phase
    starts, which `Bench.after_cycles` does not count.
    """

    def __init__(self, bench: Bench) -> None:
        self.bench = bench
        self._hub: FrameHub | None = None
        self._later: list[tuple[int, Callable[[], None]]] = []  # (host SYNC count, fn)

    # -- wiring (bench thread, before the loop runs) -----------------------------------------

    def attach(self, hub: FrameHub) -> None:
        self._hub = hub
        hub.add_tap(self._tap)

    def _tap(self, msg: can.Message, direction: Direction) -> None:
        """Loop thread, every host frame: run what is due at this SYNC count."""
        if not self._later or self._hub is None:
            return
        now = self._hub.sync_count
        due = [fn for count, fn in self._later if count <= now]
        if due:
            self._later = [(count, fn) for count, fn in self._later if count > now]
            for fn in due:
                fn()

    def _after_syncs(self, cycles: int, fn: Callable[[], None]) -> None:
        """Loop thread: `fn` at the host SYNC `cycles` from now."""
        assert self._hub is not None
        self._later.append((self._hub.sync_count + max(1, int(cycles)), fn))

    # -- FaultTarget -------------------------------------------------------------------------

    def frame_fault(self, rule: FaultRule) -> object:
        bus = self._bus_of(rule)
        return self._call(lambda: self.bench.add_frame_fault(rule, bus))

    def node_fault(self, node: NodeRef | None, name: str, **kwargs: Any) -> object:
        if node is None:
            topology = self.bench.settings.topology
            targets = [self._node(NodeRef(spec.name, spec.node_id))
                       for spec in topology.nodes_on(topology.host_bus)]
        else:
            targets = [self._node(node)]
        hooks = []
        for target in targets:
            hook = getattr(target, name, None)
            if not callable(hook):
                raise ValueError(f"node {target.name!r} has no fault hook {name!r}")
            hooks.append(hook)

        def run() -> None:
            for hook in hooks:
                hook(**kwargs)

        return self._call(run)

    def drive_fault(self, joint: int, fault: str) -> object:
        drives = self._arm().drives
        if not 1 <= joint <= len(drives):
            raise ValueError(f"no joint {joint}; the arm has joints 1..{len(drives)}")
        drive = drives[joint - 1]
        try:
            return self._call(lambda: drive.inject_fault(fault))
        except KeyError as exc:
            raise ValueError(f"the drive of joint {joint} knows no fault {fault!r}") from exc

    def ft_dropout(self, sensor: NodeRef, cycles: int) -> object:
        node = self._node(sensor)
        if not callable(getattr(node, "inject_dropout", None)):
            raise ValueError(f"node {sensor.text()!r} is not an F/T sensor")

        def run() -> None:
            node.inject_dropout(True)
            self._after_syncs(cycles, lambda: node.inject_dropout(False))

        return self._call(run)

    def clear(self) -> object:
        arm = self._arm()

        def run() -> None:
            self._later.clear()
            self.bench.release_faults()  # frame rules, silence, tool dropout, blocks, bias
            for node in arm.nodes.values():
                node.freeze_tpdos(False)  # not undone by release_faults
            for sensor in arm.sensors.values():
                sensor.inject_dropout(False)  # release_faults covers the tool sensor only

        return self._call(run)

    # -- helpers -----------------------------------------------------------------------------

    def _arm(self) -> Any:
        if self.bench.arm is None:
            raise ValueError("the bench is not up")
        return self.bench.arm

    def _call(self, fn: Callable[[], object]) -> object:
        """Run node code in the loop thread (at once, if no loop runs)."""
        return self._arm().loop.call(fn, timeout=_CALL_TIMEOUT_S)

    def _node(self, ref: NodeRef) -> Any:
        name = ref.name
        if name is None:
            topology = self.bench.settings.topology
            found = [n.name for n in topology.nodes if n.node_id == ref.node_id]
            if len(found) != 1:
                raise ValueError(f"no single node with id {ref.node_id} in topology "
                                 f"{topology.name!r}")
            name = found[0]
        try:
            return self.bench.node(name)
        except BenchError as exc:
            raise ValueError(str(exc)) from exc

    def _bus_of(self, rule: FaultRule) -> str:
        """The bus a frame rule goes on: the host bus, unless every COB-ID it names belongs
        to nodes of one other bus (a drive's heartbeat, `drop HB@joint3`)."""
        topology = self.bench.settings.topology
        host = topology.host_bus
        if rule.kinds or not rule.cob_ids:
            return host
        ids = {cob & 0x7F for cob in rule.cob_ids if frame_kind(cob) in _NODE_KINDS}
        if len(ids) != len(rule.cob_ids):
            return host
        buses = {spec.bus for spec in topology.nodes if spec.node_id in ids}
        return buses.pop() if len(buses) == 1 else host


@dataclass
class SessionReport:
    """How a session ended: the bench's result, the exit code, why it stopped."""

    result: BenchResult
    exit_code: int
    reason: str


class BenchSession:
    """A `Bench` in a background thread with a live view and a fault prompt (module docstring).

    The session builds the bench from `settings` with its own `on_ready` (which calls the
    settings' own one after it). `bus_label` names the host bus for the status line (a
    bridge's URL is shown once the bench is up). `view=False` prints only events and
    command results (piped stdin). `duration` (s of bench time from the moment the bench
    is up, whether or not a controller has started) ends the session by itself.
    `controller_hint(channel)` gives the command line that starts a controller on the
    host bus (the bridge's URL, or "" for a python-can bus), printed in the banner.
    """

    def __init__(
        self,
        settings: BenchSettings,
        directory: Path,
        *,
        stdin: TextIO | None = None,
        out: TextIO | None = None,
        refresh: float = 0.5,
        view: bool = True,
        duration: float | None = None,
        bus_label: str = "",
        stop: threading.Event | None = None,
        controller_hint: Callable[[str], str] | None = None,
    ) -> None:
        self._previous_ready = settings.on_ready
        self.bench = Bench(dataclasses.replace(settings, on_ready=self.on_ready), directory)
        self.stdin = sys.stdin if stdin is None else stdin
        self.out = sys.stdout if out is None else out
        self.refresh = refresh
        self.show_view = view
        self.duration = duration
        self.bus_label = bus_label
        self.stop = threading.Event() if stop is None else stop
        self.controller_hint = controller_hint
        self.faults = BenchFaults(self.bench)
        self.live: LiveView | None = None
        self.control_seen = False  # the controller's first set-point RPDO was seen
        self.bus_lost: str | None = None  # how the host bus was lost (the session ends, 5)
        self.recent: deque[str] = deque(maxlen=_RECENT)
        self._ready = threading.Event()
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._events_shown = 0
        self._start_s = 0.0
        self._rpdo_ids: frozenset[int] = frozenset()
        self._thread: threading.Thread | None = None
        self._tty = is_tty(self.out)

    # -- the bench thread's side -------------------------------------------------------------

    def on_ready(self, bench: Bench) -> None:
        """`BenchSettings.on_ready` (bench thread, the loop not yet running): the taps.

        Taps added here miss the drive-bus boot frames; the view is of the host bus, whose
        nodes it learns from their heartbeats anyway.
        """
        assert bench.arm is not None
        arm = bench.arm
        topology = bench.settings.topology
        hub = arm.hubs[topology.host_bus]
        maestros = [n.node_id for n in topology.nodes if n.kind == "maestro"]
        self._rpdo_ids = frozenset(base + i for i in maestros for base in RPDO_BASES)
        label = arm.bridge.url if arm.bridge is not None else self.bus_label
        self.live = LiveView(topology, bus=topology.host_bus,
                             bitrate=arm.bitrates[topology.host_bus], label=label,
                             width=self._width(),
                             clock=lambda: arm.loop.clock.now_us / 1e6)
        hub.add_tap(self.live.tap)
        hub.add_tap(self._control_tap)
        self.faults.attach(hub)
        if self._previous_ready is not None:
            self._previous_ready(bench)
        self._ready.set()

    def _control_tap(self, msg: can.Message, direction: Direction) -> None:
        if not self.control_seen and direction == "rx" and msg.arbitration_id in self._rpdo_ids:
            self.control_seen = True

    # -- the caller's side -------------------------------------------------------------------

    def run(self) -> SessionReport:
        """The whole session; returns once the bench has shut down (module docstring)."""
        restore = handle_sigterm(self.stop)
        reason = "quit"
        try:
            self._thread = threading.Thread(target=self._run_bench, name="hil-bench",
                                            daemon=True)
            self._thread.start()
            try:
                if not self._wait_ready():
                    return self._finish("the bench did not come up")
                self._banner()
                threading.Thread(target=self._read_lines, name="hil-bench-stdin",
                                 daemon=True).start()
                reason = self._loop()
            except KeyboardInterrupt:
                reason = "Ctrl-C"
            return self._finish(reason)
        finally:
            if restore is not None:
                restore()

    def _run_bench(self) -> None:
        """Bench thread: `Bench.run` (which closes everything and completes the logs in its
        own `finally`); an exception it lets through becomes one error of the result."""
        try:
            self.bench.run()
        except Exception as exc:
            self.bench.result.errors.append(f"bench: {type(exc).__name__}: {exc}")

    def _wait_ready(self) -> bool:
        """Until the bench is up and its loop runs; False if the bench ended first."""
        assert self._thread is not None
        while not self.stop.is_set():
            arm = self.bench.arm
            if self._ready.is_set() and arm is not None and arm.loop.running:
                self._start_s = arm.loop.clock.now_s
                return True
            if not self._thread.is_alive():
                return False
            self._thread.join(_READY_POLL_S)
        return self._ready.is_set()

    def _loop(self) -> str:
        assert self._thread is not None
        next_draw = 0.0
        while True:
            if self.stop.is_set():
                return "stopped"
            if not self._thread.is_alive():
                return "the bench ended"
            lost = self._host_bus_lost()
            if lost is not None:
                self.bus_lost = lost
                return f"host bus lost: {lost}"
            if self.duration is not None and self.bench_time() >= self.duration:
                return f"duration {self.duration:g} s"
            try:
                line = self._lines.get(timeout=_WAKE_S)
            except queue.Empty:
                line = ""
            else:
                if line is _EOF:
                    return "end of input"
                if self._handle(line):
                    return "quit"
            now = time.monotonic()
            if self.show_view and now >= next_draw:
                self._draw()
                next_draw = now + self.refresh
            elif not self.show_view:
                self._print_events()

    def _handle(self, line: str) -> bool:
        """One input line: a command applied and its result printed; True for quit."""
        text = line.strip()
        if not text or text.startswith("#"):
            return False  # blank lines and comments: a scripted stdin may have them
        try:
            command = parse_command(text, self.bench.settings.topology)
        except CommandError as exc:
            self._result(text, f"error: {exc}")
            return False
        if command.is_quit:
            return True
        try:
            result = apply_command(command, self.faults)
        except CommandError as exc:
            result = f"error: {exc}"
        except Exception as exc:  # a loop that timed out or closed: say so, go on
            result = f"error: {command.verb}: {type(exc).__name__}: {exc}"
        if command.verb == "help":
            self._say(result)
        else:
            self._result(text, result)
        return False

    def _result(self, text: str, result: str) -> None:
        self._say(f"> {text}: {result}")
        self.recent.append(f"{self.bench_time():8.2f} s  {text}: {result}")

    def _finish(self, reason: str) -> SessionReport:
        """Stop the bench, wait for its shutdown (logs completed), print where things are."""
        self.bench.request_stop(reason)
        thread = self._thread
        while thread is not None and thread.is_alive():
            try:
                thread.join(0.2)
            except KeyboardInterrupt:  # a second Ctrl-C: the shutdown goes on all the same
                continue
        result = self.bench.result
        if self._ready.is_set():
            self._print_events()
            seen = "" if self.control_seen else "; no controller set-point seen"
            self._say(f"hil bench: stopped ({reason}) after {self.bench_time():.1f} s of bench "
                      f"time{seen}")
        else:
            self._say(f"hil bench: stopped ({reason})")
        for error in result.errors:
            self._say(f"hil bench: error: {error}")
        if result.emulator_lateness is not None and result.emulator_lateness.affected:
            self._say(f"hil bench: {result.emulator_lateness.warning()}")
        for name, path in result.bus_logs.items():
            size = path.stat().st_size if path.exists() else 0
            self._say(f"bus log {name}: {path} ({size} bytes)")
        if self.bus_lost is not None:
            code = EXIT_BUS
        else:
            code = 1 if result.errors and not result.interrupted else 0
        return SessionReport(result, code, reason)

    def _host_bus_lost(self) -> str | None:
        """How the host bus was lost (its hub's reader: hil/canopen/bus_loss.py), if it was."""
        arm = self.bench.arm
        if arm is None:
            return None
        hub = arm.hubs.get(self.bench.settings.topology.host_bus)
        return None if hub is None else hub.bus_lost

    # -- output ------------------------------------------------------------------------------

    def bench_time(self) -> float:
        """s of bench time since the bench came up."""
        arm = self.bench.arm
        if arm is None or not self._ready.is_set():
            return 0.0
        return max(0.0, arm.loop.clock.now_s - self._start_s)

    def status(self) -> str:
        """One line: bus, bench time, control phase, plant, events, log directory."""
        bench = self.bench
        if self.control_seen:
            control = f"control t={bench.control_time:.2f} s"
        else:
            control = "control: waiting for the controller's first set-point"
        armed = "armed" if bench.result.first("capture_enabled") is not None else "not armed"
        events = ", ".join(f"{e.name}@{e.t:.1f}" for e in self._events()
                           if e.name not in ("control_start", "capture_enabled")) or "none"
        return (f"{self._bus_text()} | bench {self.bench_time():.1f} s | {control} | plant "
                f"{armed} | events: {events} | logs: {bench.directory}")

    def _bus_text(self) -> str:
        arm = self.bench.arm
        if arm is not None and arm.bridge is not None:
            return f"host bus {arm.bridge.url}"
        return f"host bus {self.bus_label}"

    def _banner(self) -> None:
        arm = self.bench.arm
        assert arm is not None
        s = self.bench.settings
        topology = s.topology
        self._say(f"hil bench: {s.name} on topology {topology.name}, real time, SYNC "
                  f"{topology.sync_period_us / 1000:g} ms")
        channel = arm.bridge.url if arm.bridge is not None else None
        if channel is not None:
            self._say(f"host bus: served at {channel} (python-can-remote bridge)")
        else:
            self._say(f"host bus: {self.bus_label}")
        if self.controller_hint is not None:
            self._say(f"  start your controller: {self.controller_hint(channel or '')}")
        for name, config in arm.bus_configs.items():
            if name != topology.host_bus:
                self._say(f"drive bus {name}: {config} (in-process)")
        self._say(f"logs: {self.bench.directory}")
        self._say(PROMPT_HINT)

    def _draw(self) -> None:
        assert self.live is not None
        parts = [self.live.screen(), self.status(), ""]
        if self.recent:
            parts += ["recent commands:", *(f"  {r}" for r in self.recent), ""]
        parts.append(PROMPT_HINT)
        text = "\n".join(parts) + "\n"
        self._write(CLEAR_SCREEN + text if self._tty else text)

    def _print_events(self) -> None:
        events = self._events()
        for event in events[self._events_shown:]:
            detail = f" ({event.detail})" if event.detail else ""
            self._say(f"event {event.name} at t={event.t:.2f} s, cycle {event.cycle}{detail}")
        self._events_shown = len(events)

    def _events(self) -> list[Any]:
        """The bench's events so far, without the `control_start` a bench that stopped
        before any controller set-point still records."""
        events = list(self.bench.result.events)
        if self.control_seen:
            return events
        return [e for e in events if e.name != "control_start"]

    def _say(self, text: str) -> None:
        self._write(text + "\n")

    def _write(self, text: str) -> None:
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.out.write(text)
            self.out.flush()

    def _width(self) -> int:
        if self._tty:
            return max(80, shutil.get_terminal_size((120, 40)).columns)
        return 120

    # -- input -------------------------------------------------------------------------------

    def _read_lines(self) -> None:
        """Reader thread: stdin lines into the queue, then the end-of-input sentinel."""
        try:
            for line in iter(self.stdin.readline, ""):
                self._lines.put(line)
        except (OSError, ValueError):  # stdin closed under us: that is an end of input too
            pass
        self._lines.put(_EOF)



