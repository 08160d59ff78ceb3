"""The controller's FK against the plant's independent DH chain: two implementations, one arm."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from controller.arm_model import load_arm_model
from controller.kinematics.fk import forward_kinematics, joint_frames
from hil.plant.dh_chain import DHChain

ARM = load_arm_model()
CHAIN = DHChain.from_table(ARM.dh_table, ARM.base_offset)
LIMIT = math.radians(270.0)

joint_vectors = st.lists(
    st.floats(-LIMIT, LIMIT, allow_nan=False, allow_infinity=False), min_size=7, max_size=7
)
# Both chains multiply seven 4×4 matrices of unit-scale rotations and ≤ 3.4 m offsets, so
# each result carries a few ulps × the 8 m reach: 1e-12 m and 1e-12 rad leave 100× margin.
TOLERANCE = 1e-12


@given(joint_vectors)
def test_controller_fk_equals_independent_chain(q: list[float]) -> None:
    ours = joint_frames(ARM, np.array(q))
    oracle = CHAIN.frames(q)
    assert len(oracle) == ours.shape[0] == 8
    for frame, expected in zip(ours, oracle, strict=True):
        np.testing.assert_allclose(frame, expected, atol=TOLERANCE, rtol=0)


def test_known_pose_at_zero() -> None:
    """At q = 0 the tool sits at a point worked out by hand from the DH table of SPEC §2."""
    pose = forward_kinematics(ARM, np.zeros(7))
    lengths = ARM.lengths
    # Worked by hand from the DH table: with every θ = 0 the booms lie along +y of the base,
    # the parallel-axis offsets d3, d4, d5 add along −x, and d1 and dT cancel along z.
    expected = np.array(
        [
            -(lengths["d3"] + lengths["d4"] + lengths["d5"]),
            lengths["d2"] + lengths["L1"] + lengths["L2"] + lengths["d6"],
            lengths["d1"] - lengths["dT"],
        ]
    )
    np.testing.assert_allclose(pose[:3, 3], expected, atol=1e-12)
    np.testing.assert_allclose(CHAIN.tool_pose(np.zeros(7))[:3, 3], expected, atol=1e-12)
