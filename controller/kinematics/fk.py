"""Forward kinematics and the geometric Jacobian, batched over any leading shape.

Everything broadcasts: q of shape (..., 7) gives poses (..., 4, 4). Standard DH per SPEC §2:
A_i = Rz(θ_i + offset)·Tz(d)·Tx(a)·Rx(α), and T_T0 = T_10·A_1·…·A_7 with T_10 the base
translation ΔP.

One joint vector (shape (7,)), the controller's per-cycle case, takes a shorter path with
the same operations on the same numbers (so the same bits): the arm's constant DH entries
are kept per arm object, and the chain is one 4×4 product after the other.
"""

from __future__ import annotations

import weakref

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
    q = np.asarray(q, dtype=float)
    if q.shape == arm.theta_offset.shape:
        return _tool_pose(arm, q)
    return joint_frames(arm, q)[..., 7, :, :]


# Per arm object (the model is immutable): the link transforms with the joint-independent
# entries filled in (rows 2 and 3), cos α, sin α and T_10.
_CONSTANTS: dict[int, tuple[weakref.ref[ArmModel], tuple[np.ndarray, ...]]] = {}


def _arm_constants(arm: ArmModel) -> tuple[np.ndarray, ...]:
    key = id(arm)
    entry = _CONSTANTS.get(key)
    if entry is not None and entry[0]() is arm:
        return entry[1]
    ca, sa = np.cos(arm.alpha), np.sin(arm.alpha)
    template = np.zeros((len(arm.alpha), 4, 4))
    template[:, 2, 1] = sa
    template[:, 2, 2] = ca
    template[:, 2, 3] = arm.d
    template[:, 3, 3] = 1.0
    constants = (template, ca, sa, base_transform(arm))
    for array in constants:
        array.setflags(write=False)

    def forget(ref: weakref.ref[ArmModel], key: int = key) -> None:
        if _CONSTANTS.get(key, (None,))[0] is ref:
            del _CONSTANTS[key]

    _CONSTANTS[key] = (weakref.ref(arm, forget), constants)
    return constants


def _tool_pose(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """`forward_kinematics` of one joint vector (7,): `joint_transforms` and the chain of
    `joint_frames`, without the batch bookkeeping (ndarray.dot is the same BLAS product as
    @ on 2-D operands, with less call overhead)."""
    template, ca, sa, frame = _arm_constants(arm)
    theta = q + arm.theta_offset
    ct, st = np.cos(theta), np.sin(theta)
    links = template.copy()
    links[:, 0, 0] = ct
    links[:, 1, 0] = st
    np.multiply(-st, ca, out=links[:, 0, 1])
    np.multiply(st, sa, out=links[:, 0, 2])
    np.multiply(arm.a, ct, out=links[:, 0, 3])
    np.multiply(ct, ca, out=links[:, 1, 1])
    np.multiply(-ct, sa, out=links[:, 1, 2])
    np.multiply(arm.a, st, out=links[:, 1, 3])
    for link in links:
        frame = frame.dot(link)
    return frame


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
