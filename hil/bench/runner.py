"""A bench run: the emulated arm and its physics on one side, the controller process on the other.

What one run does (docs/harness.md):

1. Build the topology's buses and nodes (`build_emulated_arm`), the drives at the plant's
   start pose, the host bus served on a LoopbackBridge (127.0.0.1, ephemeral port), the
   plant (`DockingWorld`: arm FK from the drives' angles, docking contact, wrench into the
   tool F/T sensor) stepped at each host SYNC right before the sensor samples.
2. Record every frame of every bus to a python-can log as it passes, and at each SYNC of
   the control phase one row of truth and decoded signals (`SIGNALS`).
3. Start the controller (`ControllerProcess`), bus passed the python-can way.
4. Boot phase: lockstep with no expected responses, each SYNC sent once the controller has
   been quiet for `BOOT_QUIET_S` (its boot is SDO exchanges and waits for SYNC), or real
   time. The control phase starts at the SYNC after which the controller's first set-point
   RPDO is seen: its time is t = 0 of the record, so a record does not depend on how long
   the boot took.
5. Control phase: lockstep expecting, after each SYNC, every device TPDO and every
   controller RPDO (or real time). The plant's capture is enabled `capture_at` seconds
   into it (the controller first captures the F/T bias with the tool unloaded), the
   timeline's faults fire at their times, and the run ends when the controller exits, at
   `duration`, or on a stop event.
6. Whatever happens (failure, Ctrl-C): the controller is stopped, every thread, bus and the
   bridge closed, the bus logs completed; the caller writes the record.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.assembly import EmulatedArm, build_emulated_arm
from hil.bench.buslog import BusLog
from hil.bench.controller_process import CYCLE_LOG_FILE, ControllerProcess, default_argv
from hil.bench.placement import CpuPlacement
from hil.canopen.busconfig import BusConfig
from hil.canopen.faults import FaultInjector, FaultRule
from hil.canopen.hub import Direction
from hil.canopen.lateness import LatenessSummary
from hil.canopen.loop import ExpectedResponses
from hil.plant.arm import ArmPlant
from hil.plant.arm_data import load_dh_table
from hil.plant.dh_chain import DHChain
from hil.plant.docking import DockingEnvironment, DockingParameters, DockingSample
from hil.plant.world import DockingWorld
from hil.scenario.columns import SIGNALS
from hil.scenario.events import Event
from hil.topology import Topology

BOOT_QUIET_S = 0.02  # s of wall clock with nothing from the controller: it waits for SYNC
BOOT_TIMEOUT_S = 60.0  # s of wall clock for the controller to start its cycles
LOCKSTEP_TIMEOUT_S = 2.0  # s of wall clock to wait for one cycle's responses
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
QUICK_STOP_MASK, QUICK_STOP_VALUE = 0x86, 0x02
# quick stop active, switch on disabled, not ready to switch on, fault, fault reaction
STOPPED = ((0x6F, 0x07), (0x4F, 0x40), (0x4F, 0x00), (0x4F, 0x08), (0x4F, 0x0F))
AXIS_STRIDE = 0x800
LOAD_WINDOW_CYCLES = 2


class BenchError(RuntimeError):
    """The run could not happen as configured (the message says which part)."""


@dataclass(frozen=True)
class TimedAction:
    """A timeline entry resolved for the bench: when (control-phase time, or an event plus
    an offset) and what (a callable taking the bench)."""

    label: str
    action: Callable[[Bench], None]
    time_s: float | None = None
    cycle: int | None = None
    event: str | None = None
    offset_s: float = 0.0


@dataclass
class BenchSettings:
    name: str
    topology: Topology
    docking: DockingParameters
    start_joints: tuple[float, ...]  # rad, the drives' initial angles
    controller_config: Path  # the controller YAML the process is given
    controller_argv: Sequence[str] | None = None  # None: this project's sra-controller run
    mode: str = "lockstep"  # lockstep | realtime
    duration_s: float = 150.0  # s of control-phase time at most
    capture_at_s: float = 3.0  # s into the control phase the plant's capture is enabled
    stop_on: str = "controller_exit"  # controller_exit | duration | event
    stop_event: str | None = None
    stop_after_s: float = 0.0
    timeline: Sequence[TimedAction] = ()
    log_suffix: str = ".blf"
    frame_loss_seed: int = 0
    # A bench for someone else's controller (hil bench): the host bus on this python-can
    # bus (e.g. socketcan vcan0) instead of a bridge, and no controller process started.
    host_bus: BusConfig | None = None
    start_controller: bool = True
    # Called with the assembled bench before the controller starts (e.g. a live view's
    # taps); runs in the caller's thread.
    on_ready: Callable[[Bench], None] | None = None
    # The docking mechanism's interlock: once every axis is quick-stopped (the safe_stop
    # event) the reel stops pulling, as a real mechanism told by the same bus would.
    reel_interlock: bool = True
    after_exit_s: float = 1.0  # s of SYNC time the bench goes on after the controller exits


@dataclass
class BenchResult:
    """What the run produced; the record is built from it (hil/bench/record.py)."""

    rows: list[dict[str, float]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    bus_logs: dict[str, Path] = field(default_factory=dict)
    controller_exit: int | None = None
    controller_stopped: bool = False  # still running at the end: the bench stopped it
    controller_stderr: str = ""
    controller_argv: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    boot_wall_s: float = 0.0
    control_wall_s: float = 0.0
    bench_s: float = 0.0
    lockstep_timeouts: int = 0
    emulator_lateness: LatenessSummary | None = None  # real time only (issue 19)
    errors: list[str] = field(default_factory=list)
    interrupted: bool = False

    def first(self, name: str) -> Event | None:
        return next((e for e in self.events if e.name == name), None)


@functools.cache
def _joint_columns(joints: int) -> tuple[tuple[str, str, str, str], ...]:
    """Per joint the row's q, cmd_q, sw and cw column names (made once, not every row)."""
    return tuple((f"q{j}", f"cmd_q{j}", f"sw{j}", f"cw{j}") for j in range(1, joints + 1))


class Bench:
    """One run (module docstring); `run` returns a BenchResult, always closing everything."""

    def __init__(self, settings: BenchSettings, directory: Path) -> None:
        self.settings = settings
        self.directory = directory
        self.result = BenchResult()
        self.arm: EmulatedArm | None = None
        self.controller: ControllerProcess | None = None
        self.world: DockingWorld | None = None
        self.faults: dict[str, FaultInjector] = {}
        self._logs: list[BusLog] = []
        self._period_s = settings.topology.sync_period_us * 1e-6
        self._start_sync: int | None = None  # host SYNC count at the control start
        self._start_us: int | None = None  # bench time of that SYNC
        self._sync_us = 0
        self._heard_controller = False
        self._axes: list[tuple[Any, int, float]] | None = None
        self._armed = False
        self._pending = list(settings.timeline)
        self._rpdo_ids: frozenset[int] = frozenset()
        self._controller_cob_ids: set[int] = set()
        self._safe_stop_seen = False
        self._stop_requested: str | None = None
        self._sample: DockingSample | None = None
        self._frozen_wall_s = 0.0
        self._later: list[tuple[int, Callable[[], None]]] = []
        self._ahead: int | None = None  # the host SYNC being prepared before it is sent
        self._prepared_us: int | None = None  # bench time of the SYNC prepared ahead
        self.wrench_offset = np.zeros(6)  # N, N·m added to what the tool sensor feels

    # -- public ------------------------------------------------------------------------------

    def run(self) -> BenchResult:
        t0 = time.perf_counter()
        try:
            self._build()
            self._start_controller()
            self._boot_phase()
            if self._start_sync is not None:
                self._control_phase()
        except KeyboardInterrupt:
            self.result.interrupted = True
            self.result.errors.append("interrupted (Ctrl-C)")
        except BenchError as exc:
            self.result.errors.append(str(exc))
        finally:
            if not self.result.bench_s:  # interrupted or failed: the bench time reached
                self.result.bench_s = self.control_time
            self._shutdown()
            self.result.wall_s = time.perf_counter() - t0
        return self.result

    @property
    def control_time(self) -> float:
        """s since the control start (SYNC time of the host bus)."""
        return self.control_cycle * self._period_s

    @property
    def control_start_s(self) -> float | None:
        """Bench-clock time (s) of t = 0, the control start (None before it): the clock of
        the bus logs' time stamps."""
        return None if self._start_us is None else self._start_us * 1e-6

    @property
    def bus_log_starts(self) -> dict[str, float | None]:
        """Per bus, the bench time of its log's first frame (BusLog.first_time)."""
        return {name: log.first_time
                for name, log in zip(self.result.bus_logs, self._logs, strict=False)}

    @property
    def control_cycle(self) -> int:
        if self._start_sync is None or self.arm is None:
            return 0
        return self._sync_number - self._start_sync

    @property
    def _sync_number(self) -> int:
        """The host SYNC the bench is at: the last one sent, or the next while it is
        prepared ahead of time (`_before_host_sync`)."""
        assert self.arm is not None
        return self.arm.sync_hub.sync_count if self._ahead is None else self._ahead

    def event(self, name: str, detail: str = "") -> None:
        self.result.events.append(Event(name, round(self.control_time, 9), self.control_cycle,
                                        detail))

    # -- fault hooks for timeline actions (loop thread) -----------------------------------------

    def node(self, name: str) -> Any:
        assert self.arm is not None
        if name not in self.arm.nodes:
            raise BenchError(f"no node {name!r} in topology {self.settings.topology.name}")
        return self.arm.nodes[name]

    def injector(self, bus: str | None = None) -> FaultInjector:
        assert self.arm is not None
        bus = self.settings.topology.host_bus if bus is None else bus
        if bus not in self.faults:
            self.faults[bus] = FaultInjector(self.arm.hubs[bus],
                                             rng_seed=self.settings.frame_loss_seed)
        return self.faults[bus]

    def add_frame_fault(self, rule: FaultRule, bus: str | None = None) -> Any:
        return self.injector(bus).add(rule)

    def freeze_time(self, seconds: float) -> None:
        """Hold the bench clock for `seconds` of wall time (a SYNC producer that stops):
        frames are still dispatched, nothing is scheduled."""
        assert self.arm is not None
        self._frozen_wall_s += seconds
        self.arm.loop.hold(seconds)

    def release_faults(self) -> None:
        """Undo every fault still acting: frame rules, silenced heartbeats, frozen TPDOs,
        sensor dropouts, blocked joints, the bias offset (the timeline's `release`)."""
        assert self.arm is not None
        for injector in self.faults.values():
            injector.clear()
        for node in self.arm.nodes.values():
            node.silence_heartbeat(False)
            node.freeze_tpdos(False)
        for sensor in self.arm.sensors.values():
            sensor.inject_dropout(False)
        for drive in self.arm.drives:
            drive.block_joint(False)
        self.wrench_offset[:] = 0.0

    def enable_capture(self) -> None:
        self._armed = True

    @property
    def period_s(self) -> float:
        return self._period_s

    def after_cycles(self, cycles: int, fn: Callable[[], None]) -> None:
        """Run `fn` (loop thread) at the host SYNC `cycles` from now."""
        assert self.arm is not None
        self._later.append((self._sync_number + max(1, int(cycles)), fn))

    # -- building ----------------------------------------------------------------------------

    def _build(self) -> None:
        s = self.settings
        self.directory.mkdir(parents=True, exist_ok=True)
        try:
            if s.host_bus is not None:
                self.arm = build_emulated_arm(s.topology, host_bus_config=s.host_bus)
            else:
                self.arm = build_emulated_arm(s.topology, bridge=True)
        except Exception as exc:
            raise BenchError(f"the emulated arm did not come up: {exc}") from exc
        arm = self.arm
        for name, hub in arm.hubs.items():
            log = BusLog(self.directory / f"bus_{name}{s.log_suffix}")
            log.attach(hub)
            self._logs.append(log)
            self.result.bus_logs[name] = log.path
        table, base = load_dh_table()
        plant = ArmPlant(DHChain.from_table(table, base), arm.drives)
        self.world = DockingWorld(plant, DockingEnvironment(s.docking),
                                  _SensorFeed(arm.sensors["tool"], self.wrench_offset))
        maestros = [n for n in s.topology.nodes if n.kind == "maestro"]
        ids = {base + spec.node_id for spec in maestros for base in RPDO_BASES}
        self._rpdo_ids = frozenset(ids)
        arm.sync_hub.add_tap(self._control_tap)
        sensor = arm.sensors["tool"]
        original = sensor.on_sync

        def on_sync(counter: int | None) -> None:
            self._on_host_sync()
            original(counter)

        sensor.on_sync = on_sync  # the plant steps right before this SYNC's sample

    def _control_tap(self, msg: can.Message, direction: Direction) -> None:
        """Frames of the host bus: the controller's RPDOs mark the control start."""
        if direction == "tx":
            return
        self._heard_controller = True
        if msg.arbitration_id not in self._rpdo_ids:
            return
        self._controller_cob_ids.add(msg.arbitration_id)
        if self._start_sync is None and self.arm is not None:
            self._start_sync = self.arm.sync_hub.sync_count
            self._start_us = self._sync_us
            for sensor in self.arm.sensors.values():  # identical runs from here on
                sensor.model.restart_physics(self.arm.loop.clock.now_us)

    def _start_controller(self) -> None:
        assert self.arm is not None
        s = self.settings
        if s.on_ready is not None:
            s.on_ready(self)
        if not s.start_controller:
            return
        if self.arm.bridge is None:
            raise BenchError("a bench that starts the controller serves its bus on a bridge")
        argv = list(s.controller_argv) if s.controller_argv else default_argv()
        bus = {"interface": "remote", "channel": self.arm.bridge.url}
        self.controller = ControllerProcess(
            argv, bus, self.directory,
            {"config": str(s.controller_config),
             "cycle_log": str(self.directory / CYCLE_LOG_FILE)},
        )
        self.result.controller_argv = self.controller.argv
        self.controller.start()
        threading.Thread(target=self._watch_controller, name="bench-controller-watch",
                         daemon=True).start()

    def _watch_controller(self) -> None:
        """When the controller exits, stop a lockstep wait for its answer at once."""
        process = self.controller.process if self.controller is not None else None
        if process is None:
            return
        process.wait()
        if self.arm is not None and self.settings.mode != "realtime":
            self.arm.loop.stop()  # real time: the control phase polls the process itself

    # -- phases ------------------------------------------------------------------------------

    def _boot_phase(self) -> None:
        assert self.arm is not None
        t0 = time.perf_counter()
        deadline = t0 + BOOT_TIMEOUT_S
        arm, controller = self.arm, self.controller
        if controller is None and self.settings.start_controller:
            raise BenchError("the controller was not started")

        def started() -> bool:
            if self._start_sync is not None or self._stop_requested:
                return True
            if controller is None:  # someone else's controller: wait for it, or the end
                if arm.loop.clock.now_us * 1e-6 >= self.settings.duration_s:
                    self._stop_requested = "duration"
                    return True
                return False
            if not controller.running:
                raise BenchError(self._died("during its boot"))
            if time.perf_counter() > deadline:
                raise BenchError(f"the controller did not start its cycles within "
                                 f"{BOOT_TIMEOUT_S:g} s")
            return False

        if self.settings.mode == "realtime":
            arm.loop.start_realtime()
            while not started():
                time.sleep(0.01)
        else:
            # Bench time stands still until the controller's first frame (its start-up
            # takes however long it takes); from then on a SYNC each time it is quiet.
            while not self._heard_controller and not started():
                arm.loop.poll(0.01)
            arm.run_lockstep(expected=ExpectedResponses(frozenset()), until=started,
                             timeout_s=LOCKSTEP_TIMEOUT_S, quiet_s=BOOT_QUIET_S)
        self.result.boot_wall_s = time.perf_counter() - t0
        if self._start_sync is None and not self._stop_requested:
            started()  # raises: the controller died or timed out
            raise BenchError("the bench stopped before the controller started its cycles")
        if self._start_sync is not None:
            self.event("control_start")

    def _control_phase(self) -> None:
        assert self.arm is not None
        arm = self.arm
        t0 = time.perf_counter()
        if self.settings.mode == "realtime":
            while not self._should_stop():
                time.sleep(0.01)
        else:
            # Only the controller's set-points: the devices' TPDOs go out within the SYNC
            # step itself, and a frame the bench drops on purpose would never come.
            expected = ExpectedResponses(self._rpdo_ids & frozenset(self._cob_ids()))
            placement = CpuPlacement.claim()  # hil/bench/placement.py: why, and when not
            try:
                if placement is not None:
                    placement.pin(self._helper_pids())
                result = arm.run_lockstep(expected=expected, until=self._should_stop,
                                          timeout_s=LOCKSTEP_TIMEOUT_S,
                                          before_sync=self._before_host_sync)
            finally:
                if placement is not None:
                    placement.release()
            self.result.lockstep_timeouts = result.timeouts
            self._should_stop()  # records why, when the watcher stopped the loop
        self.result.control_wall_s = time.perf_counter() - t0 - self._frozen_wall_s
        self.result.bench_s = self.control_time
        if self._stop_requested == "controller_exit" and self.settings.after_exit_s > 0:
            self._after_exit()
        if arm.loop.running:  # real time: the loop thread runs the rows still queued
            arm.loop.call(lambda: None)
        else:
            arm.loop.poll(0.0)

    def _helper_pids(self) -> list[int]:
        """The controller's and the bus-log writer's processes."""
        pids = {log.writer_pid for log in self._logs}
        process = self.controller.process if self.controller is not None else None
        if process is not None:
            pids.add(process.pid)
        return sorted(pids)

    def _after_exit(self) -> None:
        """Go on for `after_exit_s` without the controller: what the arm does on its own
        (the Maestros' reaction to the lost master heartbeat, a quick stop still queued in
        their RPDOs, the contact force afterwards) is part of the run."""
        assert self.arm is not None
        arm = self.arm
        cycles = max(1, round(self.settings.after_exit_s / self._period_s))
        if self.settings.mode == "realtime":
            end = arm.sync_hub.sync_count + cycles
            deadline = time.perf_counter() + 2.0 * self.settings.after_exit_s + 1.0
            while arm.sync_hub.sync_count < end and time.perf_counter() < deadline:
                time.sleep(0.01)
        else:
            arm.run_lockstep(cycles=cycles, expected=ExpectedResponses(),
                             timeout_s=LOCKSTEP_TIMEOUT_S)

    def _cob_ids(self) -> set[int]:
        """The controller's RPDO COB-IDs: one per configured axis (what its first cycle
        sent; frames of the same cycle may still be in flight, so wait for the 7)."""
        assert self.arm is not None
        deadline = time.perf_counter() + LOCKSTEP_TIMEOUT_S
        joints = len(self.settings.topology.joints)
        while len(self._controller_cob_ids) < joints and time.perf_counter() < deadline:
            self.arm.loop.poll(0.01)
        return set(self._controller_cob_ids)

    def request_stop(self, why: str = "stop requested") -> None:
        """End the run at the next SYNC (any thread)."""
        self._stop_requested = why

    def _should_stop(self) -> bool:
        s = self.settings
        controller = self.controller
        if self._stop_requested:
            return True
        if controller is not None and not controller.running:
            self.event("controller_exit", f"exit code {controller.returncode}")
            self._stop_requested = "controller_exit"
            return True
        if self.control_time >= s.duration_s - 1e-9:
            self.event("end", f"duration {s.duration_s:g} s")
            self._stop_requested = "duration"
            return True
        if s.stop_on == "event" and s.stop_event:
            ev = self.result.first(s.stop_event)
            if ev is not None and self.control_time >= ev.t + s.stop_after_s - 1e-9:
                self.event("end", f"{s.stop_after_s:g} s after {s.stop_event}")
                self._stop_requested = "event"
                return True
        return False

    # -- each host SYNC (loop thread) --------------------------------------------------------

    def _on_host_sync(self) -> None:
        """At each host SYNC, right before the tool sensor samples: the SYNC prepared
        (unless that was done ahead of it), then the record row queued."""
        if self.arm is None or self.world is None:
            return
        now_us = self.arm.loop.clock.now_us
        if self._prepared_us != now_us:
            self._prepare_sync()
        self._prepared_us = None
        if self._start_sync is None:
            self._sync_us = now_us  # the latest SYNC's bench time
            return
        self.arm.loop.call_soon(self._row_now(self.control_time, self._sample))

    def _before_host_sync(self) -> None:
        """Lockstep, at the next SYNC's bench time before the controller's frames of this
        cycle are delivered: prepare that SYNC now, while the controller computes. Nothing
        they carry reaches the plant before the SYNC (set-points are synchronous RPDOs)."""
        if self.arm is None or self._start_sync is None:
            return
        self._ahead = self.arm.sync_hub.sync_count + 1
        try:
            self._prepare_sync()
        finally:
            self._ahead = None
        self._prepared_us = self.arm.loop.clock.now_us

    def _prepare_sync(self) -> None:
        """What a host SYNC needs before the sensor samples: what is due on the timeline,
        and the plant stepped to the SYNC's time (its wrench fed to the sensor)."""
        assert self.arm is not None and self.world is not None
        self._run_later()
        if self._start_sync is None:
            return
        t = self.control_time
        if not self._armed and t >= self.settings.capture_at_s - 1e-9:
            self._armed = True
            self.event("capture_enabled")
        self._fire_due(t)
        if self._armed:
            sample = self.world.step(self.arm.loop.clock.now_us)
            self._track_events(self._sample, sample)
            self._sample = sample
        else:
            self.world.arm.update()

    def _run_later(self) -> None:
        """What `after_cycles` scheduled for this host SYNC."""
        if not self._later:
            return
        now = self._sync_number
        due = [fn for c, fn in self._later if c <= now]
        self._later = [(c, fn) for c, fn in self._later if c > now]
        for fn in due:
            fn()

    def _fire_due(self, t: float) -> None:
        still: list[TimedAction] = []
        for item in self._pending:
            due: float | None = item.time_s
            if item.cycle is not None:
                due = item.cycle * self._period_s
            if item.event is not None:
                ev = self.result.first(item.event)
                due = None if ev is None else ev.t + item.offset_s
            if due is not None and t >= due - 1e-9:
                self.event("fault" if item.label != "release" else "release", item.label)
                try:
                    item.action(self)
                except Exception as exc:  # a broken action fails the run, once
                    self.result.errors.append(f"timeline action {item.label}: {exc}")
            else:
                still.append(item)
        self._pending = still

    def _track_events(self, before: DockingSample | None, now: DockingSample) -> None:
        """Plant events, each the first time it happens: capture, seated (the effector
        reaches the seat), latch, lift_off (the adapter leaves the floor)."""
        flags = (("capture", now.captured), ("seated", now.seat_force > 0.0 or now.latched),
                 ("latch", now.latched), ("lift_off", now.adapter_airborne))
        for name, happened in flags:
            if happened and self.result.first(name) is None:
                self.event(name)

    def _row_now(self, t: float, sample: DockingSample | None) -> Callable[[], None]:
        """The row of this SYNC, recorded once this SYNC's frames are out (call_soon: in
        lockstep it runs while the bench waits for the controller's answer). The Maestros'
        and sensor's objects it reads change only at the next SYNC."""
        return lambda: self._row(t, sample)

    def _row(self, t: float, sample: DockingSample | None) -> None:
        arm, world = self.arm, self.world
        assert arm is not None and world is not None
        state = world.arm.state
        row: dict[str, float] = {"t": round(t, 9), "cycle": float(self.control_cycle)}
        if self._axes is None:
            self._axes = self._joint_axes()
        stopped_all = True
        for (maestro, off, rad_per_count), q, (k_q, k_cmd, k_sw, k_cw) in zip(
                self._axes, state.q.tolist(), _joint_columns(len(self._axes)), strict=False):
            get = maestro.od.get
            row[k_q] = q
            row[k_cmd] = float(get(0x60C1 + off, 1)) * rad_per_count
            sw = int(get(0x6041 + off, 0))
            cw = int(get(0x6040 + off, 0))
            row[k_sw], row[k_cw] = float(sw), float(cw)
            if stopped_all:  # halted? (once one axis is not, the rest need not be asked)
                stopped_all = cw & QUICK_STOP_MASK == QUICK_STOP_VALUE or any(
                    sw & m == v for m, v in STOPPED)
        if stopped_all and not self._safe_stop_seen:
            self._safe_stop_seen = True
            self.event("safe_stop")
            if self.settings.reel_interlock:
                world.environment.stop_reel(arm.loop.clock.now_us)
        row["tool_x"], row["tool_y"], row["tool_z"] = state.tool_pose[:3, 3].tolist()
        if sample is not None:
            row.update(gap=sample.gap, lateral_offset=sample.lateral_offset,
                       misalignment=sample.misalignment, lever_arm=sample.lever_arm,
                       cable_tension=sample.cable_tension,
                       cable_free_length=sample.cable_free_length,
                       seat_force=sample.seat_force, adapter_lift=sample.adapter_lift,
                       contact_fz=sample.cable_tension - sample.seat_force,
                       captured=float(sample.captured), latched=float(sample.latched))
            fx, fy, _fz, tx, ty, tz = sample.wrench_contact
            row.update(contact_fx=float(fx), contact_fy=float(fy), contact_tx=float(tx),
                       contact_ty=float(ty), contact_tz=float(tz))
        else:
            for key in SIGNALS:
                row.setdefault(key, math.nan)  # no plant yet: not a zero force
        reading = arm.sensors["tool"].reading()
        for key, value in zip(("ft_fx", "ft_fy", "ft_fz", "ft_tx", "ft_ty", "ft_tz"), reading,
                              strict=True):
            row[key] = float(value)
        self.result.rows.append(row)

    def _joint_axes(self) -> list[tuple[Any, int, float]]:
        """Per joint: its Maestro node, that axis's object offset, and radians per count
        of its drive (the factor group) — what each row reads, worked out once."""
        assert self.arm is not None
        topology = self.settings.topology
        by_drive: dict[int, tuple[Any, int]] = {}
        for spec in topology.nodes:
            if spec.kind == "maestro":
                ids = topology.resolved_options(spec).get("drive_ids", ())
                for k, drive_id in enumerate(ids, start=1):
                    by_drive[drive_id] = (self.arm.nodes[spec.name], (k - 1) * AXIS_STRIDE)
        out = []
        for spec, drive in zip(topology.joints, self.arm.drives, strict=True):
            maestro, off = by_drive[spec.node_id]
            per_rev = drive.motion.servo.params.factor_group().increments_per_joint_rev
            out.append((maestro, off, 2.0 * math.pi / per_rev))
        return out

    # -- shutdown ----------------------------------------------------------------------------

    def _died(self, when: str) -> str:
        assert self.controller is not None
        return (f"the controller exited {when} with code {self.controller.returncode}; "
                f"its stderr ends:\n{self.controller.stderr_tail()}")

    def _shutdown(self) -> None:
        if self.controller is not None:
            self.result.controller_stopped = self.controller.running
            self.result.controller_exit = self.controller.stop()
            self.result.controller_stderr = self.controller.stderr_tail()
        for injector in self.faults.values():
            try:
                injector.close()
            except Exception as exc:  # closing must go on
                self.result.errors.append(f"fault injector: {exc}")
        if self.arm is not None:
            try:
                self.arm.close()
            except Exception as exc:
                self.result.errors.append(f"closing the arm: {exc}")
            if self.settings.mode == "realtime" and self.arm.loop.lateness is not None:
                self.result.emulator_lateness = self.arm.loop.lateness.summary()
        for log in self._logs:
            try:
                log.close()
            except Exception as exc:
                self.result.errors.append(f"bus log {log.path.name}: {exc}")
        self._add_bus_load()
        self._logs = []

    def _add_bus_load(self) -> None:
        """Columns load_<bus> (%): the frames of the last LOAD_WINDOW_CYCLES cycles at the
        bus's nominal bitrate. Two cycles = 100 ms, the heartbeat period: every periodic
        frame is counted once whatever its phase against the cycle."""
        if self.arm is None or self._start_us is None or not self.result.rows:
            return
        window = LOAD_WINDOW_CYCLES * self._period_s
        starts = [self._start_us * 1e-6 + row["t"] + self._period_s - window
                  for row in self.result.rows]
        for name, log in zip(self.arm.hubs, self._logs, strict=True):
            loads = log.load_per_cycle(starts, window, self.arm.bitrates[name])
            for row, load in zip(self.result.rows, loads, strict=True):
                row[f"load_{name}"] = load


class _SensorFeed:
    """The plant's sensor output plus the bench's offset (the ft_bias_step fault)."""

    def __init__(self, sensor: Any, offset: np.ndarray) -> None:
        self.sensor = sensor
        self.offset = offset

    def set_true_wrench(self, fx: float, fy: float, fz: float, tx: float, ty: float,
                        tz: float) -> None:
        o = self.offset
        self.sensor.set_true_wrench(fx + o[0], fy + o[1], fz + o[2], tx + o[3], ty + o[4],
                                    tz + o[5])


def start_pose_topology(topology: Topology, joints: Sequence[float]) -> Topology:
    """The topology with every joint's drive starting at `joints` (rad)."""
    nodes = []
    for spec in topology.nodes:
        if spec.joint is not None:
            options = dict(spec.options)
            options["joint_angle"] = float(joints[spec.joint - 1])
            spec = dataclasses.replace(spec, options=options)
        nodes.append(spec)
    return dataclasses.replace(topology, nodes=tuple(nodes))


def with_queue_depth(topology: Topology, depth: int | None) -> Topology:
    return topology if depth is None else dataclasses.replace(topology, queue_depth=depth)

