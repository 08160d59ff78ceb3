"""The one Cartesian offset representation of the control code: tool-frame (p, rotation vector).

A commanded pose is the reference pose moved by a 6-vector offset u = (px, py, pz, wx, wy,
wz) expressed in the reference's own tool frame: X_d = X_r · [Rot(w), p; 0, 1], with Rot
the exact exponential map (Rodrigues) of the rotation vector w (rad). The tool frame is
frame 7 of the arm model: z is the roll axis, pointing out of the end effector toward the
adapter, so the docking axis is +z and the pull-in is a positive pz.

For the millimetre and milliradian offsets of the admittance, the split into translation
first, rotation about the new origin, equals any other ordering to second order; what
matters is that laws, sequence and logs all use this one definition.
"""

from __future__ import annotations

import math

import numpy as np

_SMALL_ANGLE = 1e-8  # rad: below this the series expansions are exact to rounding
_EYE3 = np.eye(3)
_EYE4 = np.eye(4)
_EYE3.setflags(write=False)
_EYE4.setflags(write=False)


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b. For a 2-D and b 1-D or 2-D, both C-contiguous float64, by ndarray.dot: the same
    BLAS call (gemm, gemv) with the same arguments, so the same bits, at half the overhead.
    Anything else (other layouts, shapes that do not fit) goes to @ itself."""
    if (
        a.ndim == 2
        and 1 <= b.ndim <= 2
        and a.shape[1] == b.shape[0]
        and a.dtype == np.float64
        and b.dtype == np.float64
        and a.flags.c_contiguous
        and b.flags.c_contiguous
    ):
        return a.dot(b)
    return a @ b


def vector_norm(v: np.ndarray) -> float:
    """np.linalg.norm(v) of a float64 vector, as a float: the same √(v·v) that norm computes
    (ravel, BLAS dot, square root), without its argument handling."""
    flat = v.ravel(order="K")
    return math.sqrt(flat.dot(flat))


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rot(w) = exp([w]×) (3×3), by Rodrigues' formula."""
    w = np.asarray(w, dtype=np.float64)
    angle = vector_norm(w)
    k = _skew(w)
    k2 = k.dot(k)
    if angle < _SMALL_ANGLE:
        return _EYE3 + k + 0.5 * k2
    return _EYE3 + (np.sin(angle) / angle) * k + ((1.0 - np.cos(angle)) / (angle * angle)) * k2


def vector_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector w (rad, |w| ≤ π) with Rot(w) = rotation."""
    r = np.asarray(rotation, dtype=np.float64)
    skew = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin_angle = vector_norm(skew)
    cos_angle = 0.5 * (float(np.trace(r)) - 1.0)
    angle = float(np.arctan2(sin_angle, cos_angle))
    if angle < _SMALL_ANGLE:
        return skew
    if np.pi - angle > 1e-6:
        return skew * (angle / sin_angle)
    # Near π the skew part vanishes: take the axis from the symmetric part.
    sym = 0.5 * (r + r.T) - cos_angle * np.eye(3)
    axis = sym[np.argmax(np.diag(sym))]
    axis = axis / np.linalg.norm(axis)
    if np.dot(axis, skew) < 0.0:
        axis = -axis
    return axis * angle


def offset_pose(reference: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """X_r moved by the tool-frame offset u (6,): X_r · [Rot(w), p; 0, 1] (4×4)."""
    u = np.asarray(offset, dtype=np.float64)
    if u.shape != (6,):
        raise ValueError(f"offset: expected shape (6,), got {u.shape}")
    local = _EYE4.copy()
    local[:3, :3] = rotation_from_vector(u[3:])
    local[:3, 3] = u[:3]
    return matmul(np.asarray(reference, dtype=np.float64), local)


def pose_offset(reference: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The inverse of offset_pose: u (6,) with offset_pose(reference, u) = pose."""
    ref = np.asarray(reference, dtype=np.float64)
    rel_rotation = ref[:3, :3].T @ np.asarray(pose, dtype=np.float64)[:3, :3]
    return np.concatenate([pose_offset_position(ref, pose), vector_from_rotation(rel_rotation)])


def pose_offset_position(reference: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """pose_offset(reference, pose)[:3], without the rotation part: the origin of `pose` in
    the tool frame of `reference` (m)."""
    ref = np.asarray(reference, dtype=np.float64)
    return ref[:3, :3].T @ (np.asarray(pose, dtype=np.float64)[:3, 3] - ref[:3, 3])
