"""The docking sequence as a state machine: pure logic, one `step` per SYNC cycle.

    idle → boot → ready → approach → capture → tighten → latched → done
                    (any state) → aborted (with a reason)

What moves it on, from what the bus provides (docs/control.md):

* boot → ready: the master reports every node booted, identified and configured;
  a boot failure aborts.
* ready → approach: at once on the next cycle (no operator in the loop).
* approach → capture: the approach trajectory ended and the measured joints are at the
  pre-dock goal (the caller decides; `trajectory.JointApproach.arrived`).
* capture: first the F/T bias is captured (the tool is unloaded and at its docking
  orientation here, so the zero drift includes the end effector's own weight); then the
  capture event is |F_z| ≥ capture.force for capture.cycles consecutive cycles, F_z the
  corrected contact force along the docking axis. Its time is the first cycle of that
  run; the pull-in is taken to start tighten_delay later (t_start, for the improved law's
  feed-forward and for L = L0 − v·(t − t_start)). Time-out: capture.timeout.
* tighten → latched: the pull-in travel inside the seat band (the nominal seat travel
  less seat_tolerance + latch.travel_tolerance, or farther) and the seat pushing back,
  F_z ≤ −latch.push_force, for latch.cycles consecutive cycles. A cable only pulls, so a
  push is the seat; with the mechanism latching at the seat face (the plants' latch_depth
  0) the push comes after the latch, never before, whatever the cable does (slack or
  taut: a travel and a low force cannot tell approaching from seated). The travel is
  seat_travel − gap when a gap is measured, else the measured tool displacement along
  the docking axis since capture (FK of the measured joints), else the estimate
  v·(t − t_start). Time-out: latch.timeout.
* latched → done: settle_time after the latch.

Every transition is logged with its cycle number, time and reason. The sequence never
commands the devices itself: its output tells the run loop what to do this cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from controller.config import DockingConfig
from controller.control.frames import pose_offset_position
from controller.control.laws import DOCKING_AXIS, ControlEvents


class State(Enum):
    IDLE = "idle"
    BOOT = "boot"
    READY = "ready"
    APPROACH = "approach"
    CAPTURE = "capture"
    TIGHTEN = "tighten"
    LATCHED = "latched"
    DONE = "done"
    ABORTED = "aborted"


TIME_EPSILON = 1e-9  # s: cycle × period rounding must not add or drop a cycle
IMPEDANCE_STATES = frozenset({State.TIGHTEN, State.LATCHED, State.DONE})
FINAL_STATES = frozenset({State.DONE, State.ABORTED})
POSE_STATES = frozenset({State.CAPTURE, State.TIGHTEN})  # where `step` reads measured_pose


@dataclass(frozen=True)
class Transition:
    cycle: int
    t: float
    source: State
    target: State
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "cycle": self.cycle,
            "t": self.t,
            "from": self.source.value,
            "to": self.target.value,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class SequenceInputs:
    """One cycle's facts, as the run loop learned them from the bus."""

    cycle: int
    t: float  # s, SYNC time (counter × period)
    boot_complete: bool = False
    boot_failure: str | None = None
    approach_done: bool = False
    bias_ready: bool = False
    contact_force_z: float = 0.0  # N: F_c along the docking axis (tool z)
    measured_pose: np.ndarray | None = None  # 4×4 tool pose from the measured joints
    gap: float | None = None  # m still to pull in, if something measures it
    abort: str | None = None  # a safety trip or an operator's abort


@dataclass(frozen=True)
class SequenceOutput:
    state: State
    events: ControlEvents
    impedance_active: bool  # run the control law (else command the trajectory or hold)
    start_bias_capture: bool  # True on the cycle capture is entered: start F_b now
    pull_in: float | None  # m: the travel the latch test used (None before tighten)
    transitions: tuple[Transition, ...]  # taken during this step


class DockingSequence:
    """The docking state machine; `start` leaves idle, `step` runs one cycle."""

    def __init__(self, docking: DockingConfig) -> None:
        self.docking = docking
        self.state = State.IDLE
        self.abort_reason: str | None = None
        self.log: list[Transition] = []
        self.capture_time: float | None = None
        self.latch_time: float | None = None
        self._entered = 0.0  # t the current state was entered
        self._capture_run: list[float] = []  # t of the consecutive over-threshold cycles
        self._latch_run = 0
        self._capture_pose: np.ndarray | None = None
        self._pending: list[Transition] = []

    # --- helpers ------------------------------------------------------------------------

    @property
    def tighten_start(self) -> float | None:
        """t_start = capture time + tighten_delay, once captured."""
        if self.capture_time is None:
            return None
        return self.capture_time + self.docking.tighten_delay

    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES

    @property
    def reads_measured_pose(self) -> bool:
        """Whether the next `step` reads SequenceInputs.measured_pose (capture, tighten):
        elsewhere a caller may leave it None instead of computing it."""
        return self.state in POSE_STATES

    @property
    def reads_approach_done(self) -> bool:
        """Whether the next `step` reads SequenceInputs.approach_done (approach only)."""
        return self.state is State.APPROACH

    def _go(self, target: State, cycle: int, t: float, reason: str) -> None:
        transition = Transition(cycle, float(t), self.state, target, reason)
        self.log.append(transition)
        self._pending.append(transition)
        self.state = target
        self._entered = float(t)

    def start(self, cycle: int, t: float) -> None:
        """idle → boot (the run loop starts the master's boot now)."""
        if self.state is not State.IDLE:
            raise RuntimeError(f"start: the sequence is {self.state.value}, not idle")
        self._go(State.BOOT, cycle, t, "start")

    def abort(self, cycle: int, t: float, reason: str) -> None:
        """Any state → aborted; the first reason sticks, later aborts are ignored."""
        if self.state is State.ABORTED:
            return
        self.abort_reason = reason
        self._go(State.ABORTED, cycle, t, reason)

    def _pull_in(self, inputs: SequenceInputs) -> float:
        d = self.docking
        if inputs.gap is not None and math.isfinite(inputs.gap):
            return d.seat_travel - inputs.gap
        if inputs.measured_pose is not None and self._capture_pose is not None:
            offset = pose_offset_position(self._capture_pose, inputs.measured_pose)
            return float(offset[DOCKING_AXIS])
        start = self.tighten_start
        return 0.0 if start is None else max(0.0, d.tighten_speed * (inputs.t - start))

    def _output(self, pull_in: float | None = None) -> SequenceOutput:
        transitions = tuple(self._pending)
        self._pending = []
        bias = any(tr.target is State.CAPTURE for tr in transitions)
        return SequenceOutput(
            state=self.state,
            events=ControlEvents(
                tighten_start=self.tighten_start,
                latched=self.latch_time is not None,
                measured_travel=pull_in,
            ),
            impedance_active=self.state in IMPEDANCE_STATES,
            start_bias_capture=bias,
            pull_in=pull_in,
            transitions=transitions,
        )

    # --- the cycle ----------------------------------------------------------------------

    def step(self, inputs: SequenceInputs) -> SequenceOutput:
        """Advance by one cycle (at most one transition per cycle, except to aborted)."""
        d = self.docking
        cycle, t = inputs.cycle, inputs.t
        if inputs.abort is not None and self.state is not State.ABORTED:
            self.abort(cycle, t, inputs.abort)
        state = self.state
        pull_in: float | None = None

        if state is State.BOOT:
            if inputs.boot_failure is not None:
                self.abort(cycle, t, f"boot failed: {inputs.boot_failure}")
            elif inputs.boot_complete:
                self._go(State.READY, cycle, t, "all nodes booted and configured")
        elif state is State.READY:
            self._go(State.APPROACH, cycle, t, "approach to the pre-dock pose")
        elif state is State.APPROACH:
            if inputs.approach_done:
                self._go(State.CAPTURE, cycle, t, "at the pre-dock pose")
        elif state is State.CAPTURE:
            self._step_capture(inputs)
        elif state is State.TIGHTEN:
            pull_in = self._pull_in(inputs)
            near = pull_in >= d.seat_band[0]
            pushed = inputs.contact_force_z <= -d.latch.push_force
            self._latch_run = self._latch_run + 1 if (near and pushed) else 0
            if self._latch_run >= d.latch.cycles:
                self.latch_time = t
                self._go(
                    State.LATCHED,
                    cycle,
                    t,
                    f"seated: pull-in {pull_in:.4f} m, the seat pushing F_z "
                    f"{inputs.contact_force_z:.1f} N for {d.latch.cycles} cycles",
                )
            elif t - self._entered > d.latch.timeout:
                self.abort(
                    cycle,
                    t,
                    f"no latch within {d.latch.timeout:g} s "
                    f"(pull-in {pull_in:.4f} m of {d.seat_travel:g} m)",
                )
        elif state is State.LATCHED and t - self._entered >= d.settle_time - TIME_EPSILON:
            self._go(State.DONE, cycle, t, f"settled {d.settle_time:g} s after latch")
        return self._output(pull_in)

    def _step_capture(self, inputs: SequenceInputs) -> None:
        d = self.docking
        cycle, t = inputs.cycle, inputs.t
        if t - self._entered > d.capture.timeout:
            what = "capture" if inputs.bias_ready else "F/T bias"
            self.abort(cycle, t, f"no {what} within {d.capture.timeout:g} s")
            return
        if not inputs.bias_ready:
            self._capture_run = []
            return
        if abs(inputs.contact_force_z) >= d.capture.force:
            self._capture_run.append(t)
        else:
            self._capture_run = []
        if len(self._capture_run) >= d.capture.cycles:
            self.capture_time = self._capture_run[0]
            if inputs.measured_pose is not None:
                self._capture_pose = np.array(inputs.measured_pose, dtype=np.float64)
            self._latch_run = 0
            self._go(
                State.TIGHTEN,
                cycle,
                t,
                f"captured: |F_z| >= {d.capture.force:g} N for {d.capture.cycles} cycles "
                f"since t = {self.capture_time:.3f} s",
            )
