"""The safety supervisor: pure logic, one `check` per cycle, the first trip latches.

The run loop gathers what it learned from the bus this cycle into `SafetyInputs` and calls
`check`; any trip means: quick-stop every axis within this cycle (controlword quick stop to
both Maestros, all axes), stop sending set-points, abort the sequence with the first
trip's reason. The supervisor only decides; it never touches the bus.

Reasons (each `TripReason`, docs/control.md):

* contact force |F| or contact torque |M| (corrected contact wrench) above its limit;
* any EMCY with a code other than 0x0000 (error reset) from any node;
* a node's heartbeat older than timeouts.heartbeat, or no SYNC for timeouts.sync_loss
  (both ages measured by the caller on the wall clock: the only wall-clock use, DESIGN.md);
* an F/T sample with status bit 31 (any error) or 30 (range exceeded): at once;
* ft.stale_cycles consecutive unusable F/T samples (stale counter, no sample, counter
  gone back, or flagged);
* a following error above limits.following_error, or a joint's following-error flag (its
  statusword bit, or the drive's EMCY 0x8611 forwarded by its Maestro);
* an IK failure (the trajectory refused the command: no branch within one cycle's step);
* a commanded joint step above limits.joint_step or above joint_rate × T.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from controller.config import ControllerConfig
from controller.control.frames import vector_norm
from controller.control.ft_processing import SampleQuality

STEP_SLACK = 1e-9  # relative: a step at the limit, rounded, is not a violation


class TripReason(Enum):
    CONTACT_FORCE = "contact force above limit"
    CONTACT_TORQUE = "contact torque above limit"
    EMCY = "emergency message"
    HEARTBEAT_LOST = "heartbeat lost"
    SYNC_LOST = "SYNC lost"
    FT_STATUS = "F/T status error"
    FT_STALE = "stale F/T samples"
    FOLLOWING_ERROR = "following error"
    IK_FAILURE = "IK failure"
    JOINT_LIMIT = "joint rate or step limit"


@dataclass(frozen=True)
class Trip:
    reason: TripReason
    cycle: int
    detail: str
    node: int | None = None  # CANopen node id, when one node is to blame
    joint: int | None = None  # 1–7, when one joint is to blame

    def as_dict(self) -> dict[str, object]:
        return {
            "reason": self.reason.name.lower(),
            "cycle": self.cycle,
            "detail": self.detail,
            "node": self.node,
            "joint": self.joint,
        }


@dataclass(frozen=True)
class EmcyRecord:
    """One EMCY frame as decoded by the run loop (0x80 + node id, SPEC §5 layout)."""

    node: int
    code: int
    register: int = 0
    data: bytes = b""


@dataclass(frozen=True)
class SafetyLimits:
    contact_force: float  # N
    contact_torque: float  # N·m
    joint_step: np.ndarray  # (7,) rad per cycle: min(limits.joint_step, joint_rate × T)
    following_error: float  # rad
    heartbeat_timeout: float  # s
    sync_timeout: float  # s
    stale_cycles: int

    @classmethod
    def from_config(cls, config: ControllerConfig) -> SafetyLimits:
        limits = config.limits
        step = np.minimum(
            np.asarray(limits.joint_step), np.asarray(limits.joint_rate) * config.period
        )
        return cls(
            contact_force=limits.contact_force,
            contact_torque=limits.contact_torque,
            joint_step=step,
            following_error=limits.following_error,
            heartbeat_timeout=config.timeouts.heartbeat,
            sync_timeout=config.timeouts.sync_loss,
            stale_cycles=config.ft.stale_cycles,
        )


@dataclass(frozen=True)
class SafetyInputs:
    """One cycle's facts; a None (or empty) field is not checked this cycle."""

    cycle: int
    contact_wrench: np.ndarray | None = None  # (6,) N, N·m at the contact point
    emcy: Sequence[EmcyRecord] = ()
    heartbeat_age: Mapping[int, float] = field(default_factory=dict)  # node id → s
    sync_age: float | None = None  # s since the last SYNC
    ft_quality: SampleQuality | None = None  # this cycle's sample of the control sensor
    following_error: np.ndarray | None = None  # (7,) rad, e.g. 0x60F4 of each axis
    following_error_flags: Sequence[bool] = ()  # per joint: statusword bit or EMCY 0x8611
    ik_failure: str | None = None  # why the trajectory refused this cycle's command
    commanded_step: np.ndarray | None = None  # (7,) rad: set-point minus the previous one


class SafetySupervisor:
    """Checks every reason each cycle; `first` is the latched trip (None while healthy)."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self.first: Trip | None = None
        self.trips: list[Trip] = []
        self._unusable = 0

    @classmethod
    def from_config(cls, config: ControllerConfig) -> SafetySupervisor:
        return cls(SafetyLimits.from_config(config))

    @property
    def tripped(self) -> bool:
        return self.first is not None

    def check(self, inputs: SafetyInputs) -> list[Trip]:
        """All trips found this cycle (the first ever found also latches into `first`)."""
        found: list[Trip] = []
        cycle = inputs.cycle
        lim = self.limits

        if inputs.contact_wrench is not None:
            wrench = np.asarray(inputs.contact_wrench, dtype=np.float64)
            force = vector_norm(wrench[:3])
            torque = vector_norm(wrench[3:])
            if not force <= lim.contact_force:  # NaN trips too
                found.append(
                    Trip(
                        TripReason.CONTACT_FORCE,
                        cycle,
                        f"|F| = {force:.1f} N > {lim.contact_force:g} N",
                    )
                )
            if not torque <= lim.contact_torque:
                found.append(
                    Trip(
                        TripReason.CONTACT_TORQUE,
                        cycle,
                        f"|M| = {torque:.1f} N·m > {lim.contact_torque:g} N·m",
                    )
                )

        for emcy in inputs.emcy:
            if emcy.code != 0x0000:
                found.append(
                    Trip(
                        TripReason.EMCY,
                        cycle,
                        f"EMCY 0x{emcy.code:04X} (error register 0x{emcy.register:02X})"
                        f" from node {emcy.node}",
                        node=emcy.node,
                    )
                )

        for node, age in sorted(inputs.heartbeat_age.items()):
            if not age <= lim.heartbeat_timeout:
                found.append(
                    Trip(
                        TripReason.HEARTBEAT_LOST,
                        cycle,
                        f"no heartbeat from node {node} for {age:.3f} s "
                        f"(> {lim.heartbeat_timeout:g} s)",
                        node=node,
                    )
                )

        if inputs.sync_age is not None and not inputs.sync_age <= lim.sync_timeout:
            found.append(
                Trip(
                    TripReason.SYNC_LOST,
                    cycle,
                    f"no SYNC for {inputs.sync_age:.3f} s (> {lim.sync_timeout:g} s)",
                )
            )

        quality = inputs.ft_quality
        if quality is not None:
            if quality in (SampleQuality.ERROR, SampleQuality.RANGE_EXCEEDED):
                found.append(Trip(TripReason.FT_STATUS, cycle, f"F/T sample: {quality.value}"))
            self._unusable = 0 if quality.usable else self._unusable + 1
            if self._unusable >= lim.stale_cycles:
                found.append(
                    Trip(
                        TripReason.FT_STALE,
                        cycle,
                        f"{self._unusable} consecutive unusable F/T samples "
                        f"(last: {quality.value})",
                    )
                )

        if inputs.following_error is not None:
            errors = np.abs(np.asarray(inputs.following_error, dtype=np.float64))
            for j, error in enumerate(errors):
                if not error <= lim.following_error:
                    found.append(
                        Trip(
                            TripReason.FOLLOWING_ERROR,
                            cycle,
                            f"joint {j + 1}: {error:.5f} rad > {lim.following_error:g} rad",
                            joint=j + 1,
                        )
                    )
        for j, flag in enumerate(inputs.following_error_flags):
            if flag:
                found.append(
                    Trip(
                        TripReason.FOLLOWING_ERROR,
                        cycle,
                        f"joint {j + 1}: following error reported by its drive",
                        joint=j + 1,
                    )
                )

        if inputs.ik_failure is not None:
            found.append(Trip(TripReason.IK_FAILURE, cycle, inputs.ik_failure))

        if inputs.commanded_step is not None:
            steps = np.abs(np.asarray(inputs.commanded_step, dtype=np.float64))
            limit = (lim.joint_step * (1.0 + STEP_SLACK)).tolist()
            for j, step in enumerate(steps.tolist()):
                if not step <= limit[j]:
                    found.append(
                        Trip(
                            TripReason.JOINT_LIMIT,
                            cycle,
                            f"joint {j + 1}: step {steps[j]:.6f} rad > "
                            f"{lim.joint_step[j]:.6f} rad per cycle",
                            joint=j + 1,
                        )
                    )

        if found and self.first is None:
            self.first = found[0]
        self.trips.extend(found)
        return found
