"""The arm as the plant sees it: joint angles in, tool pose out, contact wrench back as load.

The drives are position controlled and report joint radians (gear ratio already applied),
so the arm needs no dynamics here: its pose is the independent DH chain evaluated at the
drives' angles. The ground rig off-loads gravity ideally (SPEC §1, the paper models the arm
"in ideal zero gravity"), so the only joint loads are the contact wrench mapped through the
arm's geometric Jacobian, τ = Jᵀ·w: each joint feels the moment of the wrench about its own
axis. The Jacobian is built here from the chain's frames, apart from the controller's, so
a test comparing the two means something.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .dh_chain import DHChain

__all__ = [
    "ArmPlant",
    "ArmState",
    "JointDevice",
    "LoadedJoint",
    "geometric_jacobian",
    "joint_torques",
]


@runtime_checkable
class JointDevice(Protocol):
    """Anything that reports a joint angle in rad (an ``ElmoDrive``, a test double)."""

    @property
    def joint_angle(self) -> float: ...


@runtime_checkable
class LoadedJoint(Protocol):
    """A joint that accepts an external load torque (N·m, positive = positive direction)."""

    def set_load_torque(self, joint_Nm: float) -> None: ...


@dataclass(frozen=True)
class ArmState:
    """The arm at one instant: angles, every frame (base + 7), the tool pose."""

    q: np.ndarray  # (7,) rad
    frames: np.ndarray  # (8, 4, 4): base, then each link frame, in the base frame
    tool_pose: np.ndarray  # (4, 4) = frames[-1]


def geometric_jacobian(frames: np.ndarray, point: np.ndarray | None = None) -> np.ndarray:
    """6×n Jacobian (rows v, ω in the base frame) of a point fixed to the last link.

    Standard DH: joint i turns about z of frame i−1 through its origin o_{i−1}, so its
    column is (z × (p − o), z). ``point`` defaults to the tool frame origin.
    """
    f = np.asarray(frames)
    axes = f[:-1, :3, 2]
    origins = f[:-1, :3, 3]
    p = f[-1, :3, 3] if point is None else np.asarray(point, dtype=float)
    r = p - origins
    linear = np.cross(axes, r)
    return np.vstack((linear.T, axes.T))


def joint_torques(
    frames: np.ndarray, force: Sequence[float], moment: Sequence[float], point: Sequence[float]
) -> np.ndarray:
    """Jᵀ·w for a wrench (force at ``point``, moment) applied to the last link, base frame.

    Evaluated as the moment of the wrench about each joint axis,
    τ_i = z_{i−1}·(M + (p − o_{i−1}) × F), which is Jᵀ·w written out: no J is built, and
    the seven 3-vector products run on plain floats (a fifth of the cost of numpy calls).
    """
    fx, fy, fz = (float(v) for v in force)
    mx, my, mz = (float(v) for v in moment)
    px, py, pz = (float(v) for v in point)
    out = []
    for (zx, ox), (zy, oy), (zz, oz) in np.asarray(frames)[:-1, :3, 2:4].tolist():
        ax, ay, az = px - ox, py - oy, pz - oz
        out.append(
            zx * (ay * fz - az * fy + mx)
            + zy * (az * fx - ax * fz + my)
            + zz * (ax * fy - ay * fx + mz)
        )
    return np.array(out)


class ArmPlant:
    """Joint angles from the drives → tool pose; contact wrench → load torque on the drives.

    ``joints`` is either a sequence of objects with ``joint_angle`` (rad; those that also
    have ``set_load_torque`` receive the load) or a callable returning the angles (then
    :meth:`apply_wrench` only returns the torques). The DH table comes from the bench's
    topology data (the same numbers as controller/data/arm_sra7.yaml), never from the
    controller package.
    """

    def __init__(
        self,
        chain: DHChain,
        joints: Sequence[JointDevice] | Callable[[], Sequence[float]],
    ) -> None:
        self.chain = chain
        self.devices: tuple[JointDevice, ...] = ()
        """The joint devices (empty when the angles come from a callable)."""
        if callable(joints) and not isinstance(joints, Sequence):
            self._read = joints
            self._loaded: tuple[LoadedJoint | None, ...] = (None,) * chain.joint_count
        else:
            devices = tuple(joints)
            if len(devices) != chain.joint_count:
                raise ValueError(
                    f"arm: {len(devices)} joints for a {chain.joint_count}-joint chain"
                )
            self.devices = devices
            self._read = lambda: [d.joint_angle for d in devices]
            self._loaded = tuple(d if isinstance(d, LoadedJoint) else None for d in devices)
        self._sent: list[float | None] = [None] * chain.joint_count
        self._state: ArmState | None = None
        self._torques = np.zeros(chain.joint_count)

    @classmethod
    def from_table(
        cls,
        table: np.ndarray,
        joints: Sequence[JointDevice] | Callable[[], Sequence[float]],
        base_offset: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> ArmPlant:
        """Build from an (n, 4) DH table (offset, d, a, alpha; rad, m) and a base offset."""
        return cls(DHChain.from_table(table, base_offset), joints)

    @property
    def state(self) -> ArmState:
        """The state of the latest :meth:`update` (reads the joints if never updated)."""
        return self._state if self._state is not None else self.update()

    @property
    def torques(self) -> np.ndarray:
        """The joint load torques of the latest :meth:`apply_wrench`, N·m."""
        return self._torques.copy()

    def update(self) -> ArmState:
        """Read the joint angles now and evaluate the chain."""
        q = np.array(self._read(), dtype=float)
        frames = self.chain.frames_array(q)
        self._state = ArmState(q=q, frames=frames, tool_pose=frames[-1])
        return self._state

    def jacobian(self, point: np.ndarray | None = None) -> np.ndarray:
        """Geometric Jacobian of the latest state (rows v, ω) for a point on the tool link."""
        return geometric_jacobian(self.state.frames, point)

    def apply_wrench(
        self, force: Sequence[float], moment: Sequence[float], point: Sequence[float]
    ) -> np.ndarray:
        """Map the environment's wrench on the effector to joint torques and load the drives.

        The wrench (base frame, force at ``point``) acts on the tool link; τ = Jᵀ·w is the
        external torque each joint feels (positive = positive joint direction). A drive is
        only told when its torque changes, so a free arm costs nothing per SYNC.
        """
        if not (any(force) or any(moment)):
            tau = np.zeros(self.chain.joint_count)
        else:
            tau = joint_torques(self.state.frames, force, moment, point)
        for i, (device, value) in enumerate(zip(self._loaded, tau.tolist(), strict=True)):
            if device is None:
                continue
            if self._sent[i] != value:
                device.set_load_torque(value)
                self._sent[i] = value
        self._torques = tau
        return tau
