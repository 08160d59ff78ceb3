"""Cartesian ↔ joint conversion for the run loop, and the rate-limited approach trajectories.

`CartesianToJoint.solve(pose, q_current)` is the one way a Cartesian command becomes a joint
set-point: the paper's locked-θ2 IK with θ2 held at its current value (SPEC §2.3), the
valid branch nearest the current joints (L∞, mapped into the joint limits), and a per-cycle
step limit per joint of min(limits.joint_step, joint_rate × T). The answer is either a
set-point within one cycle's step of the current joints, or a safe stop with the reason:
no valid branch (out of reach, singular, limits) or the nearest branch further than one
step (a branch switch, a 2π wrap forced by a joint limit, or a command moving too fast).
It never returns a jump, and never silently clips a step: a clipped step would put the
tool somewhere the law did not command.

`JointApproach` and `CartesianApproach` generate the approach to the pre-dock pose: straight
lines (joint space or tool-frame offset) sampled once per cycle, every joint's or axis's
step under its rate limit, all finishing together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.arm_model import JOINT_COUNT, ArmModel
from controller.config import ControllerConfig
from controller.control.frames import offset_pose, pose_offset
from controller.kinematics.ik import (
    BranchSelector,
    SelectionReason,
    as_kernel_pose,
    is_kernel_pose,
)

STEP_SLACK = 1e-12  # relative, so a step computed exactly at the limit passes


@dataclass(frozen=True)
class JointCommand:
    """The set-point for this cycle, or a safe stop (q None) with the reason."""

    q: np.ndarray | None  # (7,) rad
    reason: str  # "ok" or why the command was refused
    step: np.ndarray | None = None  # (7,) q − q_current of the chosen branch, if any
    branch: int | None = None
    selection: SelectionReason | None = None

    @property
    def safe_stop(self) -> bool:
        return self.q is None


def _joint_vector(value: np.ndarray | float, name: str) -> np.ndarray:
    array = np.broadcast_to(np.asarray(value, dtype=np.float64), (JOINT_COUNT,)).copy()
    if not np.all(array > 0.0) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected 7 finite values > 0, got {value!r}")
    return array


class CartesianToJoint:
    """Locked-θ2 IK, nearest branch, per-cycle step limit: a set-point or a safe stop."""

    def __init__(
        self,
        arm: ArmModel,
        period: float,
        joint_rate: np.ndarray | float | None = None,
        joint_step: np.ndarray | float | None = None,
        singularity_margin: float = 0.0,
    ) -> None:
        if not period > 0.0:
            raise ValueError(f"period: expected T > 0 s, got {period!r}")
        self.arm = arm
        self.period = float(period)
        rate = _joint_vector(arm.max_rate if joint_rate is None else joint_rate, "joint_rate")
        step = rate * self.period
        if joint_step is not None:
            step = np.minimum(step, _joint_vector(joint_step, "joint_step"))
        self.max_step = step
        self.singularity_margin = float(singularity_margin)
        self._selector: BranchSelector | None = None  # built at the first solve

    @classmethod
    def from_config(cls, config: ControllerConfig) -> CartesianToJoint:
        return cls(
            config.arm,
            config.period,
            np.asarray(config.limits.joint_rate),
            np.asarray(config.limits.joint_step),
        )

    def solve(self, pose: np.ndarray, q_current: np.ndarray) -> JointCommand:
        """The set-point for `pose` (4×4, base frame) from the current joints (7,).

        One kernel call solves and selects (`BranchSelector.choose`, the same rules and
        numbers as `select_branch(solve_ik(…))`); the checks that can fail are made in the
        same order as they were separately: current joints, pose, arm.
        """
        q_now = np.asarray(q_current, dtype=np.float64)
        if q_now.shape != (JOINT_COUNT,):
            return JointCommand(None, f"invalid current joints {q_current!r}")
        selector = self._selector
        if selector is None or not is_kernel_pose(pose):
            # The first call (the arm is packed, which may raise) or a pose to convert.
            if not np.all(np.isfinite(q_now)):
                return JointCommand(None, f"invalid current joints {q_current!r}")
            pose = as_kernel_pose(pose)
            if selector is None:
                selector = self._selector = BranchSelector(self.arm)
        seed = q_now
        if not (seed.flags.c_contiguous and seed.flags.writeable):
            seed = seed.copy()
        q = np.empty(JOINT_COUNT)
        branch, _distance, reason = selector.choose(pose, seed, float(self.singularity_margin), q)
        if branch < 0:
            if reason is SelectionReason.INVALID_INPUT and not np.all(np.isfinite(q_now)):
                return JointCommand(None, f"invalid current joints {q_current!r}")
            return JointCommand(None, f"IK: {reason.value}", selection=reason)
        step = q - q_now
        limit = self.max_step * (1.0 + STEP_SLACK)
        if (np.abs(step) > limit).any():
            j = int(np.argmax(np.abs(step) / self.max_step))
            return JointCommand(
                None,
                f"step limit: joint {j + 1} would move {step[j]:+.6f} rad "
                f"(limit {self.max_step[j]:.6f} rad per cycle; branch {branch})",
                step=step,
                branch=branch,
                selection=reason,
            )
        return JointCommand(q, "ok", step=step, branch=branch, selection=reason)


class JointApproach:
    """A straight line in joint space, all joints arriving together, each under its rate.

    N = ceil(max_j |Δq_j| / (rate_j·T)) cycles; set-point k is q0 + Δq·min(k/N, 1).
    """

    def __init__(
        self, start: np.ndarray, goal: np.ndarray, rate: np.ndarray | float, period: float
    ) -> None:
        self.start = np.asarray(start, dtype=np.float64).copy()
        self.goal = np.asarray(goal, dtype=np.float64).copy()
        if self.start.shape != (JOINT_COUNT,) or self.goal.shape != (JOINT_COUNT,):
            raise ValueError("start and goal: expected 7 joint angles each")
        per_cycle = _joint_vector(rate, "rate") * float(period)
        delta = self.goal - self.start
        self.cycles = max(0, math.ceil(float(np.max(np.abs(delta) / per_cycle)) - 1e-9))
        self._delta = delta
        self._k = 0

    @property
    def done(self) -> bool:
        return self._k >= self.cycles

    def setpoint(self, k: int) -> np.ndarray:
        if self.cycles == 0:
            return self.goal.copy()
        return self.start + self._delta * min(max(k, 0) / self.cycles, 1.0)

    def step(self) -> np.ndarray:
        """The next cycle's set-point (the goal, repeated, once done)."""
        self._k = min(self._k + 1, self.cycles)
        return self.setpoint(self._k)

    def arrived(self, q_measured: np.ndarray, tolerance: float) -> bool:
        """Done, and every measured joint within `tolerance` (rad) of the goal."""
        error = np.abs(np.asarray(q_measured, dtype=np.float64) - self.goal)
        return self.done and bool(np.all(error <= tolerance))


class CartesianApproach:
    """A straight line in the start pose's tool frame: position and rotation vector.

    N = ceil(max(|Δp| / (v·T), |Δw| / (ω·T))) cycles; pose k is start · offset(u·k/N),
    u = pose_offset(start, goal). Each pose still goes through `CartesianToJoint`, which
    refuses (safe stop) what the joints cannot follow.
    """

    def __init__(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        speed: float,
        angular_speed: float,
        period: float,
    ) -> None:
        if not (speed > 0 and angular_speed > 0 and period > 0):
            raise ValueError("speed, angular_speed and period must be > 0")
        self.start = np.asarray(start, dtype=np.float64).copy()
        self.goal = np.asarray(goal, dtype=np.float64).copy()
        self._offset = pose_offset(self.start, self.goal)
        linear = float(np.linalg.norm(self._offset[:3])) / (speed * period)
        angular = float(np.linalg.norm(self._offset[3:])) / (angular_speed * period)
        self.cycles = max(0, math.ceil(max(linear, angular) - 1e-9))
        self._k = 0

    @property
    def done(self) -> bool:
        return self._k >= self.cycles

    def pose(self, k: int) -> np.ndarray:
        if self.cycles == 0:
            return self.goal.copy()
        fraction = min(max(k, 0) / self.cycles, 1.0)
        if fraction >= 1.0:
            return self.goal.copy()
        return offset_pose(self.start, self._offset * fraction)

    def step(self) -> np.ndarray:
        self._k = min(self._k + 1, self.cycles)
        return self.pose(self._k)
