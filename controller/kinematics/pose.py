"""Pose conversions: position + roll/pitch/yaw ↔ 4×4 homogeneous matrix, and pose errors.

Roll, pitch, yaw are fixed-axis X–Y–Z angles: R = Rz(yaw)·Ry(pitch)·Rx(roll).
"""

from __future__ import annotations

import numpy as np


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of rpy_to_matrix; at pitch = ±90° the roll is reported as 0."""
    r = np.asarray(rotation, dtype=float)
    pitch = float(np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0])))
    if np.hypot(r[0, 0], r[1, 0]) < 1e-12:
        return 0.0, pitch, float(np.arctan2(-r[0, 1], r[1, 1]))
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))


def pose_matrix(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """A 4×4 homogeneous transform from a position and a rotation matrix."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position
    return pose


def pose_from_xyz_rpy(
    x: float, y: float, z: float, roll: float, pitch: float, yaw: float
) -> np.ndarray:
    return pose_matrix(np.array([x, y, z]), rpy_to_matrix(roll, pitch, yaw))


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error |p_a − p_b| (m) and rotation angle of R_aᵀR_b (rad), over (..., 4, 4)."""
    position = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    relative = np.swapaxes(a[..., :3, :3], -1, -2) @ b[..., :3, :3]
    trace = np.trace(relative, axis1=-2, axis2=-1)
    # The angle from the skew part is accurate near zero, where arccos of the trace is not.
    skew = np.stack(
        [
            relative[..., 2, 1] - relative[..., 1, 2],
            relative[..., 0, 2] - relative[..., 2, 0],
            relative[..., 1, 0] - relative[..., 0, 1],
        ],
        axis=-1,
    )
    angle = np.arctan2(0.5 * np.linalg.norm(skew, axis=-1), 0.5 * (trace - 1.0))
    return position, angle
