"""Forward kinematics and Jacobian (controller/kinematics/fk.py): the ground truth the IK is
checked against, so it is checked itself: finite differences, batching, frame geometry."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm_model import load_arm_model
from controller.kinematics.fk import (
    base_transform,
    forward_kinematics,
    jacobian,
    joint_frames,
    joint_transforms,
)

ARM = load_arm_model()
LENGTHS = ARM.lengths

joint_vectors = st.tuples(
    *(
        st.floats(float(lo), float(hi), allow_nan=False, allow_infinity=False)
        for lo, hi in zip(ARM.lower_limit, ARM.upper_limit, strict=True)
    )
).map(np.array)


def _vee(skew: np.ndarray) -> np.ndarray:
    return 0.5 * np.array(
        [skew[2, 1] - skew[1, 2], skew[0, 2] - skew[2, 0], skew[1, 0] - skew[0, 1]]
    )


@settings()
@given(joint_vectors)
def test_jacobian_matches_central_differences(q: np.ndarray) -> None:
    # Central differences: truncation ~h²·|p'''| ≈ 1e-11, rounding ~ε·8 m / h ≈ 1e-9.
    h = 1e-6
    analytic = jacobian(ARM, q)
    plus = forward_kinematics(ARM, q + h * np.eye(7))  # row i: joint i moved by +h
    minus = forward_kinematics(ARM, q - h * np.eye(7))
    for i in range(7):
        linear = (plus[i, :3, 3] - minus[i, :3, 3]) / (2 * h)
        # R₊·R₋ᵀ ≈ I + [ω]·2h for small h.
        angular = _vee(plus[i, :3, :3] @ minus[i, :3, :3].T) / (2 * h)
        np.testing.assert_allclose(analytic[:3, i], linear, rtol=0, atol=1e-7)
        np.testing.assert_allclose(analytic[3:, i], angular, rtol=0, atol=1e-7)


@settings()
@given(st.lists(joint_vectors, min_size=1, max_size=5))
def test_batched_fk_equals_per_item(qs: list[np.ndarray]) -> None:
    stacked = np.stack(qs).reshape(len(qs), 1, 7)  # an extra axis: any leading shape
    batched = forward_kinematics(ARM, stacked)
    batched_jacobian = jacobian(ARM, stacked)
    assert batched.shape == (len(qs), 1, 4, 4)
    for i, q in enumerate(qs):
        np.testing.assert_allclose(batched[i, 0], forward_kinematics(ARM, q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(batched_jacobian[i, 0], jacobian(ARM, q), rtol=0, atol=1e-13)


@settings()
@given(joint_vectors)
def test_frames_are_consistent(q: np.ndarray) -> None:
    frames = joint_frames(ARM, q)
    links = joint_transforms(ARM, q)
    np.testing.assert_array_equal(frames[0], base_transform(ARM))
    for i in range(7):
        np.testing.assert_allclose(frames[i + 1], frames[i] @ links[i], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(frames[7], forward_kinematics(ARM, q))
    for frame in frames:
        rotation = frame[:3, :3]
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), rtol=0, atol=1e-13)
        assert math.isclose(np.linalg.det(rotation), 1.0, abs_tol=1e-13)
        np.testing.assert_array_equal(frame[3], [0.0, 0.0, 0.0, 1.0])

    # The geometry SPEC §2 and the IK rely on.
    c1, s1, c2, s2 = math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1])
    normal = np.array([-c1 * c2, -s1 * c2, s2])
    np.testing.assert_allclose(frames[1, :3, 2], [-s1, c1, 0.0], atol=1e-15)  # joint-2 axis z2
    for i in (2, 3, 4):  # joints 3, 4, 5 are parallel, about the boom-plane normal n
        np.testing.assert_allclose(frames[i, :3, 2], normal, atol=1e-14)
    tool = frames[7]
    wrist = tool[:3, 3] - LENGTHS["dT"] * tool[:3, 2]  # W = p − dT·a: the tool z is the roll axis
    np.testing.assert_allclose(frames[6, :3, 3], wrist, atol=1e-13)
    np.testing.assert_allclose(frames[6, :3, 2], tool[:3, 2], atol=1e-14)
    np.testing.assert_allclose(frames[1, :3, 3], [0.0, 0.0, LENGTHS["d1"]], atol=1e-15)


@settings()
@given(joint_vectors)
def test_six_joint_jacobian_determinant_matches_spec(q: np.ndarray) -> None:
    """|det J| without the θ2 column = L1·L2·|cos θ2·cos θ6·sin θ4·z2·(W − O_shoulder)|.

    These are the singularities the locked-θ2 IK reports (SPEC §2); z2 is the joint-2 axis,
    W the wrist point (origin of frame 6 here), O_shoulder the joint-2 origin (frame 1).
    """
    frames = joint_frames(ARM, q)
    reduced = np.delete(jacobian(ARM, q), 1, axis=1)
    lever = frames[1, :3, 2] @ (frames[6, :3, 3] - frames[1, :3, 3])
    measures = math.cos(q[1]) * math.cos(q[5]) * math.sin(q[3])
    expected = LENGTHS["L1"] * LENGTHS["L2"] * abs(measures * lever)
    assert math.isclose(abs(np.linalg.det(reduced)), expected, rel_tol=1e-9, abs_tol=1e-12)

