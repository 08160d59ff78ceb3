"""One control cycle of `sra-controller run`, as pure logic: bus facts in, set-points out.

DESIGN.md "data flow", in this order each SYNC (the same wiring as
tests/controller/test_control_pipeline.py, which checks it against a small plant):

1. the F/T sample of this cycle through `FtProcessor` (stale-sample gate, counts → N,
   bias F_b, lever-arm T(L) with L = L0 − v·(t − t_start), tool axes);
2. the docking sequence (or the compliant hold of `--hold`) decides what moves;
3. approach: the next set-point of the rate-limited joint line; impedance: the law gives
   X_d = X_r − ΔX and `CartesianToJoint` the set-point (θ2 locked at the last set-point's,
   branch nearest it, per-cycle step limit) or a refusal;
4. the safety supervisor checks every reason; a trip (or an IK refusal, which is one)
   turns the controlword of every axis into quick stop at once, in this cycle's RPDOs,
   and the set-point freezes. No later cycle commands motion again.

Nothing here touches the bus or the clock: `RunLoop` (controller/runtime/run.py) feeds
`CycleInputs` from frames and sends `CycleOutput`; tests feed it directly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.config import ControllerConfig
from controller.control.ft_processing import FtCalibration, FtProcessor, lever_arm_length
from controller.control.laws import ControlEvents, make_law
from controller.control.safety import (
    EmcyRecord,
    SafetyInputs,
    SafetySupervisor,
    Trip,
)
from controller.control.sequence import DockingSequence, SequenceInputs, State
from controller.control.trajectory import CartesianToJoint, JointApproach
from controller.kinematics.fk import forward_kinematics
from controller.runtime.pdo_io import AxisFeedback

# Controlwords (SPEC §5): enable operation with bit 4 = enable interpolation (the IP
# stream), and quick stop (mask 0x86 → 0x02; bit 4 cleared ends the stream at once).
CW_ENABLE_IP = 0x001F
CW_QUICK_STOP = 0x0002
FOLLOWING_ERROR_EMCY = 0x8611
HOLD = "hold"  # the state name of the compliant hold (no docking sequence)
NO_EVENTS = ControlEvents()  # what the compliant hold gives its law (frozen, so shared)
# Statusword states that mean an axis has stopped after a quick stop (SPEC §5 table).
STOPPED_STATES = ((0x6F, 0x07), (0x4F, 0x40), (0x4F, 0x00), (0x4F, 0x08), (0x4F, 0x0F))


def warm_up(config: ControllerConfig) -> None:
    """Compile (or load from numba's cache) the IK before the first cycle: a first solve
    inside the loop would stall it for a second or more, and the nodes' heartbeat consumers
    would trip on the controller's missing heartbeat."""
    q = np.array(config.docking.pre_dock_joints)
    CartesianToJoint.from_config(config).solve(forward_kinematics(config.arm, q), q)


def axis_stopped(statusword: int) -> bool:
    """Quick stop active, switch on disabled, not ready to switch on (e.g. a Maestro axis
    after a reset), fault or fault reaction: not moving on command."""
    return any(statusword & mask == value for mask, value in STOPPED_STATES)


@dataclass(frozen=True)
class CycleInputs:
    """What the bus said this cycle (controller/runtime/pdo_io.py, master/watch.py)."""

    cycle: int
    t: float  # s, SYNC time
    axes: Sequence[AxisFeedback | None]  # joint order; None: no TPDO this cycle
    ft_counts: Sequence[int] | None = None
    ft_status: int | None = None
    ft_counter: int | None = None
    emcy: Sequence[EmcyRecord] = ()
    heartbeat_age: Mapping[int, float] = field(default_factory=dict)
    sync_age: float | None = None
    missing: Sequence[str] = ()
    abort: str | None = None  # e.g. a node reboot with reaction "abort", or an interrupt


@dataclass(frozen=True)
class CycleOutput:
    controlwords: tuple[int, ...]
    positions: tuple[int, ...]  # counts, joint order
    setpoint: np.ndarray  # rad
    state: str
    trips: tuple[Trip, ...]
    quick_stop: bool
    transitions: tuple[dict[str, Any], ...]
    log: dict[str, Any]


def _floats(values: Any) -> list[float]:
    """Any float array as a flat list of plain floats (the JSON log's form)."""
    return np.asarray(values, dtype=np.float64).ravel().tolist()


class ControlCycle:
    """The controller's state between cycles and `step`, one SYNC (module docstring)."""

    def __init__(
        self,
        config: ControllerConfig,
        calibration: FtCalibration,
        *,
        hold: bool = False,
        law: str | None = None,
    ) -> None:
        self.config = config
        self.hold = hold
        self.law = make_law(config, law)
        self.ft = FtProcessor.from_config(config.ft, calibration)
        self.sequence = DockingSequence(config.docking)
        self.safety = SafetySupervisor.from_config(config)
        self.converter = CartesianToJoint.from_config(config)
        self.approach: JointApproach | None = None
        self.setpoint: np.ndarray | None = None  # the last commanded joints (rad)
        self.measured: np.ndarray | None = None
        self.reference: np.ndarray | None = None  # X_r of the impedance (4×4)
        self.stopped_at: int | None = None  # the cycle of the quick stop
        self.abort_reason: str | None = None  # why, in hold mode (the sequence keeps its own)
        self.hold_state = "boot"
        self._last_counter = 0
        self._last_status = 0
        self._joint_of_axis = {
            (config.node(a.node).node_id, a.axis): a.joint for a in config.axes
        }

    # -- helpers -----------------------------------------------------------------------------

    @property
    def state(self) -> str:
        if self.hold:
            return "aborted" if self.stopped_at is not None else self.hold_state
        return self.sequence.state.value

    @property
    def finished(self) -> bool:
        return self.stopped_at is not None or (not self.hold and self.sequence.finished)

    def _measured_joints(self, axes: Sequence[AxisFeedback | None]) -> np.ndarray | None:
        previous = self.measured
        q: list[float] = []
        for i, (axis, feedback) in enumerate(zip(self.config.axes, axes, strict=True)):
            if feedback is not None:
                q.append(axis.to_angle(feedback.position))
            elif previous is not None:
                q.append(previous[i])
            else:
                return None
        return np.array(q, dtype=np.float64)

    def _split_emcy(self, records: Sequence[EmcyRecord]) -> tuple[list[EmcyRecord], list[bool]]:
        """A Maestro's forwarded 0x8611 (data[0] = axis) is that joint's following error."""
        flags = [False] * len(self.config.axes)
        others: list[EmcyRecord] = []
        for record in records:
            joint = self._joint_of_axis.get((record.node, record.data[0] if record.data else 0))
            if record.code == FOLLOWING_ERROR_EMCY and joint is not None:
                flags[joint - 1] = True
            else:
                others.append(record)
        return others, flags

    # -- the cycle ---------------------------------------------------------------------------

    def start(self, cycle: int, t: float) -> None:
        """The boot is done: the sequence leaves idle (and boot at the first step)."""
        if not self.hold:
            self.sequence.start(cycle, t)

    def step(self, inputs: CycleInputs) -> CycleOutput:
        config, docking = self.config, self.config.docking
        cycle, t = inputs.cycle, inputs.t
        q_meas = self._measured_joints(inputs.axes)
        self.measured = q_meas
        if self.setpoint is None and q_meas is not None:
            self.setpoint = q_meas.copy()  # never jump: start from where the arm is

        # 1. the F/T sample
        counter = self._last_counter if inputs.ft_counter is None else inputs.ft_counter
        status = self._last_status if inputs.ft_status is None else inputs.ft_status
        if inputs.ft_counts is None:
            counter = self._last_counter  # an incomplete sample is no new sample
        self._last_counter, self._last_status = counter, status
        lever = lever_arm_length(
            t, self.sequence.tighten_start, docking.lever_arm_initial,
            docking.tighten_speed, docking.seat_travel,
        )
        counts = np.asarray(inputs.ft_counts if inputs.ft_counts is not None else [0] * 6)
        reading = self.ft.process(counts, status, counter, lever)

        # 2. what moves
        previous = self.setpoint
        events = NO_EVENTS
        impedance = False
        approach_step = False
        transitions: tuple[dict[str, Any], ...] = ()
        if self.hold:
            if self.hold_state == "boot" and q_meas is not None:
                self.hold_state = "bias"
                self.ft.start_bias_capture()
                transitions = ({"cycle": cycle, "t": t, "from": "boot", "to": "bias",
                                "reason": "capture the F/T bias before holding"},)
            elif self.hold_state == "bias" and reading.bias_ready:
                self.hold_state = HOLD
                transitions = ({"cycle": cycle, "t": t, "from": "bias", "to": HOLD,
                                "reason": "impedance active at the current pose"},)
            impedance = self.hold_state == HOLD and self.stopped_at is None
        elif self.stopped_at is None:
            # Only what the sequence reads in its state is computed (the FK and the arrival
            # test cost as much as the rest of the cycle); the rest it would ignore.
            sequence = self.sequence
            measured_pose = (
                forward_kinematics(config.arm, q_meas)
                if q_meas is not None and sequence.reads_measured_pose
                else None
            )
            out = sequence.step(
                SequenceInputs(
                    cycle=cycle,
                    t=t,
                    boot_complete=q_meas is not None,
                    approach_done=(sequence.reads_approach_done and self.approach is not None
                                   and q_meas is not None
                                   and self.approach.arrived(q_meas, docking.approach_tolerance)),
                    bias_ready=reading.bias_ready,
                    contact_force_z=float(reading.wrench[2]),
                    measured_pose=measured_pose,
                    abort=inputs.abort,
                )
            )
            transitions = tuple(tr.as_dict() for tr in out.transitions)
            if out.start_bias_capture:
                self.ft.start_bias_capture()
            events = out.events
            impedance = out.impedance_active and out.state is not State.ABORTED
            if out.state is State.APPROACH and previous is not None:
                if self.approach is None:
                    # joint_rate only: a joint_step below rate·T makes the first step a
                    # JOINT_LIMIT safe stop (a limit violation stops, it never clips)
                    rate = np.asarray(config.limits.joint_rate) * docking.approach_rate_scale
                    self.approach = JointApproach(
                        previous, np.array(docking.pre_dock_joints), rate, config.period
                    )
                approach_step = True

        # 3. the set-point
        ik_failure: str | None = None
        law_log: dict[str, Any] = {}
        setpoint = previous
        if previous is not None and self.stopped_at is None:
            if approach_step and self.approach is not None:
                setpoint = self.approach.step()
            elif impedance:
                if self.reference is None:
                    self.reference = forward_kinematics(config.arm, previous)
                    self.law.reset()
                command = self.law.step(t, reading.wrench, self.reference, events)
                law_log = command.diagnostics
                joint = self.converter.solve(command.pose, previous)
                if joint.safe_stop:
                    ik_failure = joint.reason
                else:
                    setpoint = joint.q

        # 4. safety
        emcy, fe_flags = self._split_emcy(inputs.emcy)
        trips = self.safety.check(
            SafetyInputs(
                cycle=cycle,
                contact_wrench=reading.wrench if reading.bias_ready else None,
                emcy=emcy,
                heartbeat_age=inputs.heartbeat_age,
                sync_age=inputs.sync_age,
                ft_quality=reading.quality if self._sampling_started() else None,
                following_error_flags=fe_flags,
                ik_failure=ik_failure,
                commanded_step=(None if setpoint is None or previous is None
                                else setpoint - previous),
            )
        )
        abort = inputs.abort if self.hold else None
        if (trips or abort) and self.stopped_at is None:
            self.stopped_at = cycle
            reason = trips[0] if trips else None
            detail = f"{reason.reason.value}: {reason.detail}" if reason else str(abort)
            self.abort_reason = detail
            if not self.hold and self.sequence.state is not State.ABORTED:
                self.sequence.abort(cycle, t, detail)
                transitions += tuple(tr.as_dict() for tr in self.sequence.log[-1:])
            setpoint = previous  # freeze: the rejected command is never sent
        if not self.hold and inputs.abort and self.stopped_at is None:
            self.stopped_at = cycle  # the sequence aborted on the caller's reason
        if not self.hold and self.sequence.state is State.ABORTED and self.stopped_at is None:
            self.stopped_at = cycle  # e.g. a capture or latch time-out
        self.setpoint = setpoint

        quick_stop = self.stopped_at is not None
        n = len(config.axes)
        cw = CW_QUICK_STOP if quick_stop else CW_ENABLE_IP
        q_out = setpoint if setpoint is not None else np.zeros(n)
        q_list = _floats(q_out)
        positions = tuple([axis.to_counts(a) for axis, a in zip(config.axes, q_list, strict=True)])
        state = self.state
        log = {
            "cycle": cycle,
            "t": t,
            "state": state,
            "ft": {
                "quality": reading.quality.value,
                "counter": counter,
                "raw": None if reading.raw is None else _floats(reading.raw),
                "wrench": _floats(reading.wrench),
                "lever_arm": float(lever),
                "bias_ready": reading.bias_ready,
            },
            "q_measured": None if q_meas is None else _floats(q_meas),
            "q_setpoint": q_list,
            "controlword": cw,
            "statuswords": [None if a is None else a.statusword for a in inputs.axes],
            "law": law_log,
            "trips": [trip.as_dict() for trip in trips],
            "missing": list(inputs.missing),
        }
        return CycleOutput(
            controlwords=(cw,) * n,
            positions=positions,
            setpoint=q_out,
            state=state,
            trips=tuple(trips),
            quick_stop=quick_stop,
            transitions=transitions,
            log=log,
        )

    def _sampling_started(self) -> bool:
        """Stale samples count only once the sensor has produced a first sample."""
        return self.ft.gate.last_counter is not None

    @property
    def first_trip(self) -> Trip | None:
        return self.safety.first
