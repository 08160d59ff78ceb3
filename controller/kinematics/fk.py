"""Forward kinematics and the geometric Jacobian, batched over any leading shape.

Everything broadcasts: q of shape (..., 7) gives poses (..., 4, 4). Standard DH per SPEC §2:
A_i = Rz(θ_i + offset)·Tz(d)·Tx(a)·Rx(α), and T_T0 = T_10·A_1·…·A_7 with T_10 the base
translation ΔP.
"""

from __future__ import annotations

import numpy as np

from controller.arm_model import ArmModel


def joint_transforms(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """The seven DH link transforms A_i(θ_i): (..., 7) → (..., 7, 4, 4)."""
    q = np.asarray(q, dtype=float)
    theta = q + arm.theta_offset
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(arm.alpha), np.sin(arm.alpha)
    out = np.zeros((*q.shape, 4, 4))
    out[..., 0, 0] = ct
    out[..., 0, 1] = -st * ca
    out[..., 0, 2] = st * sa
    out[..., 0, 3] = arm.a * ct
    out[..., 1, 0] = st
    out[..., 1, 1] = ct * ca
    out[..., 1, 2] = -ct * sa
    out[..., 1, 3] = arm.a * st
    out[..., 2, 1] = sa
    out[..., 2, 2] = ca
    out[..., 2, 3] = arm.d
    out[..., 3, 3] = 1.0
    return out


def base_transform(arm: ArmModel) -> np.ndarray:
    """T_10: the pure base translation ΔP."""
    base = np.eye(4)
    base[:3, 3] = arm.base_offset
    return base


def joint_frames(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """Frames 0…7 in the base: (..., 7) → (..., 8, 4, 4); frame 0 is T_10, frame 7 the tool."""
    links = joint_transforms(arm, q)
    frames = np.empty((*links.shape[:-3], 8, 4, 4))
    frames[..., 0, :, :] = base_transform(arm)
    for i in range(7):
        frames[..., i + 1, :, :] = frames[..., i, :, :] @ links[..., i, :, :]
    return frames


def forward_kinematics(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """The tool pose T_T0: (..., 7) → (..., 4, 4)."""
    return joint_frames(arm, q)[..., 7, :, :]


def jacobian(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """The 6×7 geometric Jacobian at the tool point, rows (v; ω): (..., 7) → (..., 6, 7).

    Joint i turns about the z axis of frame i−1 (standard DH), so its column is
    (z_{i−1} × (p − o_{i−1}); z_{i−1}).
    """
    frames = joint_frames(arm, q)
    axes = frames[..., :7, :3, 2]  # (..., 7, 3)
    origins = frames[..., :7, :3, 3]
    tool = frames[..., 7:8, :3, 3]
    linear = np.cross(axes, tool - origins)
    return np.concatenate([linear, axes], axis=-1).swapaxes(-1, -2)
