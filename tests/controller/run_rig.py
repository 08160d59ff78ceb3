"""The rig of the run-loop tests (test_run_*.py): an emulated sra7 arm, a bus recorder,
one `RunLoop` per test in a thread, and the reading of the recorded frames.

Why this shape:

* The arm is `hil.assembly.build_emulated_arm` (two Maestros with their Elmo drives on
  private drive buses, two F/T sensors) on a fresh virtual host channel, its loop in
  real-time mode, the drives started at the non-singular pose START_POSE_DEG. Booting it
  takes a while, so a test module shares one arm (`ArmRig`); every test gets a fresh
  controller, whose boot (reset communication, configuration, fault reset, enable)
  brings the axes back after the previous test's quick stop. Each fault a test injects
  is undone by `ArmRig.heal` before the next test.
* Everything a test asserts about timing comes from the frames on the host bus, seen by
  a second python-can instance of the channel (`Recorder`: bus order, wall-clock
  stamps), never from the controller's internals. `Timeline` cuts them into SYNC cycles.
* The controller runs in this process on another instance of the same channel (it never
  imports the emulation; the tests may).
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import yaml

from controller.config import ControllerConfig, load_config
from controller.runtime.run import Console, RunLoop, RunResult
from drives.cia402 import State
from hil.assembly import EmulatedArm, build_emulated_arm
from hil.canopen.busconfig import BusConfig, unique_virtual_channel
from hil.canopen.faults import FaultInjector
from hil.topology import DEFAULT_TOPOLOGY, Topology, parse_topology

START_POSE_DEG = (0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0)

SYNC = 0x080
CONTROLLER_HEARTBEAT = 0x77F
NMT = 0x000
MAESTROS = (1, 2)
FT_TOOL = 20
FT_BASE = 21
# The CiA 301 pre-defined connection set, which the controller's boot keeps (it rewrites
# mappings only): axis k of Maestro n uses RPDO k / TPDO k, joints 1–4 on node 1, 5–7 on 2.
_PDO_OFFSETS = (0x000, 0x100, 0x200, 0x300)
JOINT_AXES = ((1, 1), (1, 2), (1, 3), (1, 4), (2, 1), (2, 2), (2, 3))  # (node, axis)
RPDO_JOINT = {0x200 + _PDO_OFFSETS[a - 1] + n: j for j, (n, a) in enumerate(JOINT_AXES, 1)}
TPDO_JOINT = {0x180 + _PDO_OFFSETS[a - 1] + n: j for j, (n, a) in enumerate(JOINT_AXES, 1)}
FT_TOOL_TPDOS = tuple(0x180 + off + FT_TOOL for off in _PDO_OFFSETS)  # Fx Fy | Fz Tx | Ty Tz | st
CYCLE_INPUTS = frozenset(TPDO_JOINT) | frozenset(FT_TOOL_TPDOS)  # what the controller collects
CONTROLLER_NODES = (1, 2, FT_TOOL, FT_BASE)
CONTROLLER_COB_IDS = (
    frozenset(RPDO_JOINT) | {CONTROLLER_HEARTBEAT, NMT}
    | {0x600 + n for n in CONTROLLER_NODES}  # SDO requests
)

CI_TIMEOUTS = {"pdo": 0.04, "heartbeat": 1.0}  # s, see ArmRig.config
CW_ENABLE_IP = 0x001F
CW_QUICK_STOP = 0x0002
# CiA 402 statusword states of an axis that no longer follows set-points.
QUICK_STOP_ACTIVE = (0x6F, 0x07)
SWITCH_ON_DISABLED = (0x4F, 0x40)
FAULT = (0x4F, 0x08)
FAULT_REACTION = (0x4F, 0x0F)
STOPPED = (QUICK_STOP_ACTIVE, SWITCH_ON_DISABLED, FAULT, FAULT_REACTION)


def stopped(statusword: int, states: Iterable[tuple[int, int]] = STOPPED) -> bool:
    return any(statusword & mask == value for mask, value in states)


# ====================================================================== the arm


def start_topology(pose_deg: Sequence[float] = START_POSE_DEG) -> Topology:
    """The packaged sra7 topology with every drive started at `pose_deg`."""
    data = yaml.safe_load(DEFAULT_TOPOLOGY.read_text(encoding="utf-8"))
    for node in data["nodes"]:
        if node["kind"] == "elmo":
            node.setdefault("options", {})["joint_angle"] = math.radians(
                pose_deg[node["joint"] - 1])
    return parse_topology(data, source=DEFAULT_TOPOLOGY, label="sra7 at the start pose")


class Recorder:
    """Every frame of a virtual channel, in bus order, stamped with the wall clock
    (`time.time()`, python-can's virtual bus stamps at send)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._frames: list[can.Message] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                with self._lock:
                    self._frames.append(msg)

    def frames(self, since: float = 0.0) -> list[can.Message]:
        with self._lock:
            return [m for m in self._frames if m.timestamp >= since]

    def clear(self) -> None:
        with self._lock:
            self._frames.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


class ArmRig:
    """The emulated arm on its own host channel, with a recorder and undo of faults."""

    def __init__(self) -> None:
        self.channel = unique_virtual_channel("run-host")
        self.arm: EmulatedArm = build_emulated_arm(
            start_topology(), host_bus_config=BusConfig(interface="virtual", channel=self.channel)
        )
        try:
            self.arm.loop.start_realtime(tick_us=100)
            self.host = self.arm.sync_hub
            self.faults = FaultInjector(self.host)
            self.recorder = Recorder(self.channel)
        except BaseException:
            self.arm.close()
            raise
        self._undo: list[Callable[[], None]] = []

    # -- the nodes -------------------------------------------------------------------------

    def node(self, name: str) -> Any:
        return self.arm.nodes[name]

    @property
    def tool_sensor(self) -> Any:
        return self.arm.sensors["tool"]

    def drive(self, joint: int) -> Any:
        return self.arm.drives[joint - 1]

    def call(self, fn: Callable[[], Any]) -> Any:
        return self.arm.loop.call(fn)

    # -- faults ----------------------------------------------------------------------------

    def inject(self, node: Any, name: str, undo: Callable[[], None] | None = None,
               **kwargs: Any) -> None:
        """A node-level fault through the injector (loop thread, recorded), with its undo."""
        if undo is not None:
            self._undo.append(undo)
        self.faults.node_fault(node, name, **kwargs)

    def on_frame(self, pred: Callable[[can.Message], bool],
                 fn: Callable[[], None]) -> threading.Event:
        """Run `fn` once, in the loop thread, as the first host frame with `pred` is
        dispatched (before the hub's nodes see it); frames `fn` sends follow it at once
        (hub FIFO order). The event is set when it ran."""
        done = threading.Event()

        def tap(msg: can.Message, direction: str) -> None:
            if not done.is_set() and pred(msg):
                done.set()
                self.host.remove_tap(tap)
                fn()

        self.call(lambda: self.host.add_tap(tap))
        self._undo.append(lambda: self.call(lambda: self.host.remove_tap(tap)))
        return done

    def at_next_sync(self, fn: Callable[[], None]) -> threading.Event:
        """Run `fn` as the next host SYNC is dispatched, before any node has answered it:
        frames `fn` sends go out right after that SYNC, before the cycle's TPDOs."""
        return self.on_frame(lambda m: m.arbitration_id == SYNC, fn)

    def on_undo(self, fn: Callable[[], None]) -> None:
        self._undo.append(fn)

    def heal(self) -> None:
        """Undo every fault of the test (last first) and clear the frame rules."""
        while self._undo:
            self._undo.pop()()
        self.faults.clear()

        def neutral() -> None:
            for sensor in self.arm.sensors.values():
                sensor.set_true_wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                sensor.inject_dropout(False)
                sensor.force_error(False)
            for node in self.arm.nodes.values():
                node.silence_heartbeat(False)
                node.freeze_tpdos(False)
            for drive in self.arm.drives:
                drive.set_load_torque(0.0)
                drive.block_joint(False)

        self.call(neutral)
        # The next controller's boot resets a drive in FAULT but takes one still in FAULT
        # REACTION ACTIVE for healthy and then times out enabling it (reported as a bug of
        # Master.enable_axis): let a drive that was faulted (and pushed) finish its reaction.
        def reacting() -> list[str]:
            return [d.name for d in self.arm.drives
                    if d.cia402_state is State.FAULT_REACTION_ACTIVE]

        assert wait(lambda: not self.call(reacting), 5.0), self.call(reacting)

    # -- the controller --------------------------------------------------------------------

    def config(self, **changes: Any) -> ControllerConfig:
        """The packaged controller configuration; `changes` are `dataclasses.replace` of
        sections: e.g. limits={"contact_force": 300.0}. Two time-outs are longer unless a
        test says otherwise (`CI_TIMEOUTS`), because the emulation and the controller
        share one process (one GIL) on a CI machine that may be busy: timeouts.pdo 40 ms
        instead of 20 (still under the 50 ms period), so that a cycle whose TPDOs reach
        the controller's thread late does not count as a stale F/T sample (three in a row
        would trip FT_STALE in a test about another reason); timeouts.heartbeat 1 s
        instead of 0.3 (both ways: the nodes' 0x1016 and the controller's watch), so that
        a stalled heartbeat thread does not make a Maestro quick-stop on its own during
        the boot. (The bus is the `bus=` of `controller`, which overrides this one's.)"""
        config = load_config()
        changes = dict(changes)
        changes["timeouts"] = {**CI_TIMEOUTS, **changes.get("timeouts", {})}
        sections: dict[str, Any] = {}
        for name, fields in changes.items():
            current = getattr(config, name)
            sections[name] = (dataclasses.replace(current, **fields)
                              if isinstance(fields, dict) else fields)
        return dataclasses.replace(config, **sections)

    def controller(self, config: ControllerConfig, log: Path, *, hold: bool = True,
                   max_time: float = 20.0, console: Console | None = None) -> ControllerRun:
        return ControllerRun(RunLoop(
            config, bus={"interface": "virtual", "channel": self.channel},
            console=console or Console(quiet=True), cycle_log=log, hold=hold,
            max_time=max_time,
        ), log)

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            self.arm.close()


@dataclass
class Finished:
    result: RunResult
    exit_wall: float  # time.time() right after run() returned (the bus is shut down)


class ControllerRun:
    """`RunLoop.run` in a thread; the cycle log is read back as the controller wrote it."""

    def __init__(self, loop: RunLoop, log: Path) -> None:
        self.loop = loop
        self.log = log
        self._result: RunResult | None = None
        self._error: BaseException | None = None
        self._exit_wall: float | None = None
        self._thread = threading.Thread(target=self._run, name="controller-run", daemon=True)

    def _run(self) -> None:
        try:
            self._result = self.loop.run()
        except BaseException as exc:  # reported by finish()
            self._error = exc
        finally:
            self._exit_wall = time.time()

    def start(self) -> ControllerRun:
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def lines(self) -> list[dict[str, Any]]:
        if not self.log.exists():
            return []
        text = self.log.read_text(encoding="utf-8")
        return [json.loads(line) for line in text.splitlines() if line.endswith("}")]

    def wait_state(self, state: str, timeout: float = 20.0) -> dict[str, Any]:
        """The first cycle-log line in `state` (e.g. "hold": impedance active)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines():
                if line.get("state") == state and "cycle" in line and "event" not in line:
                    return line
            if not self._thread.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"the controller never reached state {state!r}: "
                             f"{self.lines()[-1:] or 'no cycle log'}, result {self._result}")

    def finish(self, timeout: float = 25.0) -> Finished:
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise AssertionError(f"the controller did not exit within {timeout} s")
        if self._error is not None:
            raise self._error
        assert self._result is not None and self._exit_wall is not None
        return Finished(self._result, self._exit_wall)


# ====================================================================== the frames


@dataclass(frozen=True)
class Rpdo:
    index: int  # in the recording
    joint: int
    controlword: int
    position: int


class Timeline:
    """Recorded host-bus frames cut into SYNC cycles: cycle m runs from the m-th SYNC of
    the recording (0-based) to the next one; frames before the first SYNC are cycle −1."""

    def __init__(self, frames: Sequence[can.Message]) -> None:
        self.frames = list(frames)
        self.sync_index = [i for i, m in enumerate(self.frames) if m.arbitration_id == SYNC]
        self.cycle_of_frame: list[int] = []
        cycle = -1
        for m in self.frames:
            if m.arbitration_id == SYNC:
                cycle += 1
            self.cycle_of_frame.append(cycle)
        self.rpdos: list[Rpdo] = []
        for i, m in enumerate(self.frames):
            joint = RPDO_JOINT.get(m.arbitration_id)
            if joint is not None and len(m.data) >= 6:
                cw = int.from_bytes(m.data[0:2], "little")
                pos = int.from_bytes(m.data[2:6], "little", signed=True)
                self.rpdos.append(Rpdo(i, joint, cw, pos))

    def cycle(self, index: int) -> int:
        return self.cycle_of_frame[index]

    def find(self, pred: Callable[[can.Message], bool], start: int = 0) -> int | None:
        for i in range(start, len(self.frames)):
            if pred(self.frames[i]):
                return i
        return None

    def find_last(self, pred: Callable[[can.Message], bool], end: int | None = None) -> int | None:
        stop = len(self.frames) if end is None else end
        for i in range(stop - 1, -1, -1):
            if pred(self.frames[i]):
                return i
        return None

    def batch(self, cycle: int) -> list[Rpdo]:
        """The controller's RPDOs sent in SYNC cycle `cycle`."""
        return [r for r in self.rpdos if self.cycle(r.index) == cycle]

    def cycle_inputs_done(self, cycle: int) -> int | None:
        """Index of the last frame of `cycle` that the controller waits for (its axis and
        tool-sensor TPDOs), or None if none came."""
        found = [i for i, m in enumerate(self.frames)
                 if self.cycle_of_frame[i] == cycle and m.arbitration_id in CYCLE_INPUTS]
        return found[-1] if found else None

    def statuswords(self, cycle: int) -> dict[int, int]:
        """Joint → the statusword of its Maestro TPDO in `cycle`."""
        out: dict[int, int] = {}
        for i, m in enumerate(self.frames):
            if self.cycle_of_frame[i] == cycle and m.arbitration_id in TPDO_JOINT:
                out[TPDO_JOINT[m.arbitration_id]] = int.from_bytes(m.data[0:2], "little")
        return out

    def ft_tool(self, cycle: int) -> dict[int, bytes]:
        """COB-ID → data of the tool sensor's TPDOs in `cycle`."""
        return {m.arbitration_id: bytes(m.data) for i, m in enumerate(self.frames)
                if self.cycle_of_frame[i] == cycle and m.arbitration_id in FT_TOOL_TPDOS}

    def last_cycle(self) -> int:
        return len(self.sync_index) - 1

    def cycles(self, first: int = 0) -> Iterator[int]:
        yield from range(first, self.last_cycle() + 1)


def expected_stop_cycle(tl: Timeline, trigger: int) -> set[int]:
    """The SYNC cycle(s) whose RPDOs must carry the quick stop, for a trip condition that
    became true on the bus with frame `trigger` (the bound of "within one cycle").

    The controller takes a cycle's inputs once every TPDO it collects for that SYNC is in,
    and drains the EMCYs it has received at that moment, then sends that cycle's RPDOs. So
    a trigger frame of cycle n that precedes (or is one of) those TPDOs acts in cycle n; one
    that comes after the controller's cycle-n RPDOs started acts in cycle n + 1; in the few
    milliseconds between the two either is right.
    """
    n = tl.cycle(trigger)
    inputs_done = tl.cycle_inputs_done(n)
    batch = tl.batch(n)
    if inputs_done is not None and trigger <= inputs_done:
        return {n}
    if batch and trigger > batch[0].index:
        return {n + 1}
    return {n, n + 1}


def assert_quick_stop(tl: Timeline, stop_cycles: set[int], *, axes: int = 7,
                      no_sync: bool = False) -> int:
    """The RPDOs of one of `stop_cycles` carry quick stop on every axis and nothing before
    it does; every RPDO from then on is quick stop; the set-point is the last one sent
    with the stream enabled (frozen). Returns the cycle of the first quick-stop batch.
    `no_sync`: the quick stop follows that cycle's own enabled RPDOs (SYNC lost)."""
    first = next((r for r in tl.rpdos if r.controlword != CW_ENABLE_IP), None)
    assert first is not None, "the controller never left controlword 0x001F"
    cycle = tl.cycle(first.index)
    assert cycle in stop_cycles, (
        f"first quick stop RPDO in SYNC cycle {cycle}, expected in {sorted(stop_cycles)}")
    batch = [r for r in tl.rpdos if r.index >= first.index][:axes]
    assert sorted(r.joint for r in batch) == list(range(1, axes + 1)), batch
    assert all(r.controlword == CW_QUICK_STOP and tl.cycle(r.index) == cycle
               for r in batch), batch
    before = [r for r in tl.rpdos if r.index < first.index]
    assert before, "no RPDO before the quick stop: the trip came before the hold"
    assert all(r.controlword == CW_ENABLE_IP for r in before)
    if no_sync:
        assert len(tl.batch(cycle)) == 2 * axes, "not one enabled batch, then the stop"
    else:
        assert all(tl.cycle(r.index) < cycle for r in before), "a mixed batch"
    later = [r for r in tl.rpdos if r.index >= first.index]
    assert all(r.controlword == CW_QUICK_STOP for r in later), (
        f"an RPDO after the quick stop: {[r for r in later if r.controlword != CW_QUICK_STOP]}")
    last_enabled = {r.joint: r.position for r in before[-axes:]}
    for r in later:
        assert r.position == last_enabled[r.joint], (
            f"joint {r.joint}: set-point {r.position} after the quick stop, "
            f"{last_enabled[r.joint]} before (not frozen)")
    return cycle


def assert_axes_stop(tl: Timeline, stop_cycle: int, within: int = 4,
                     faulted: Iterable[int] = ()) -> int:
    """Every axis's statusword (Maestro TPDOs) shows quick stop active or switch on
    disabled (the `faulted` joints, whose drive had the fault: fault or fault reaction
    active) in one cycle no later than `within` cycles after the quick stop was sent;
    returns that cycle."""
    faulted = frozenset(faulted)
    for cycle in range(stop_cycle + 1, stop_cycle + within + 1):
        words = tl.statuswords(cycle)
        if len(words) == 7 and all(
            stopped(sw, STOPPED if j in faulted else (QUICK_STOP_ACTIVE, SWITCH_ON_DISABLED))
            for j, sw in words.items()
        ):
            return cycle
    seen = {c: {j: f"0x{sw:04X}" for j, sw in tl.statuswords(c).items()}
            for c in range(stop_cycle, stop_cycle + within + 1)}
    raise AssertionError(f"not every axis stopped within {within} cycles: {seen}")


def assert_silent_after_exit(rig: ArmRig, finished: Finished, quiet_s: float = 0.35) -> None:
    """Nothing from the controller on the bus once `run()` returned (its heartbeat 0x77F
    stopped too), over `quiet_s` (> 3 heartbeat periods of 0.1 s)."""
    time.sleep(max(0.0, finished.exit_wall + quiet_s - time.time()))
    frames = rig.recorder.frames()
    assert any(m.arbitration_id == CONTROLLER_HEARTBEAT for m in frames), "no heartbeat at all"
    late = [m for m in frames if m.timestamp > finished.exit_wall
            and m.arbitration_id in CONTROLLER_COB_IDS]
    assert not late, f"controller frames after it exited: {late[:5]}"


def end_line(run: ControllerRun) -> dict[str, Any]:
    lines = run.lines()
    assert lines, "empty cycle log"
    assert lines[-1].get("event") == "end", lines[-1]
    return lines[-1]


def wait(pred: Callable[[], bool], timeout: float = 5.0, step: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()
