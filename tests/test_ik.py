"""The locked-θ2 closed-form IK (controller/kinematics/ik.py, ik_kernel.py).

Properties over random joint vectors spanning the ±270° limits, checked with the numpy FK
of fk.py (independent of the kernel's own FK), and hostile inputs: singular θ2, aligned
wrist, straight/folded elbow, unreachable targets, bad rotations, NaN/inf.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
import yaml
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.arm_model import load_arm_model, parse_arm_model
from controller.kinematics import ik_kernel
from controller.kinematics.fk import forward_kinematics, joint_frames
from controller.kinematics.ik import (
    DEFAULT_THETA2_STEP,
    LIMIT_SLACK,
    ORIENTATION_TOL,
    POSITION_TOL,
    SINGULARITY_TOL,
    TWO_PI,
    BranchSelector,
    IKReason,
    IKSolution,
    Selection,
    SelectionReason,
    nearest_equivalents,
    select_branch,
    solve_and_select,
    solve_ik,
    solve_ik_arrays,
    solve_ik_batch,
    solve_with_theta2_search,
)
from controller.kinematics.pose import pose_error, rpy_to_matrix

ARM = load_arm_model()

# Recovering the generating q. The closed form's joint error grows like u·κ/(m_a·m_b) near a
# singularity (u = 1.1e-16, κ ~ 1e2 from ~50 operations on lengths of metres, m the two
# smallest singularity measures: e.g. a θ1 error ∝ 1/(ρ·sin γ) feeds θ5, θ7 through
# 1/|cos θ6|). With every measure ≥ NEAR_SINGULAR that is ≤ ~1e-8 rad, far inside
# Q_MATCH_TOL, and Q_MATCH_TOL is far below the gap between distinct branches there
# (≥ ~2·NEAR_SINGULAR in θ1, θ4 or θ6), so a match within it names one branch.
NEAR_SINGULAR = 1e-3
Q_MATCH_TOL = 1e-6  # rad

joint_vectors = st.tuples(
    *(
        st.floats(float(lo), float(hi), allow_nan=False, allow_infinity=False)
        for lo, hi in zip(ARM.lower_limit, ARM.upper_limit, strict=True)
    )
).map(np.array)


def _wrapped(angles: np.ndarray) -> np.ndarray:
    return (angles + math.pi) % (2.0 * math.pi) - math.pi


def _branch_distance(solution: IKSolution, q: np.ndarray) -> float:
    """L∞ distance (mod 2π) from q to the nearest valid branch."""
    distances = [np.max(np.abs(_wrapped(b.q - q))) for b in solution.branches if b.valid]
    return min(distances, default=math.inf)


def _singularity_measures(q: np.ndarray) -> np.ndarray:
    """|cos θ2|, |cos θ6|, |sin θ4|, θ1 root separation and ρ/(L1+L2) of the generating q."""
    lengths = ARM.lengths
    frames = joint_frames(ARM, q)
    wrist = frames[6, :3, 3] - ARM.base_offset
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    rho = abs(c2) * math.hypot(wrist[0], wrist[1])
    dsum = lengths["d3"] + lengths["d4"] + lengths["d5"]
    ratio = (dsum - s2 * (wrist[2] - lengths["d1"])) / rho if rho > 0 else 1.0
    gamma = math.acos(max(-1.0, min(1.0, ratio)))
    separation = min(2 * gamma, 2 * math.pi - 2 * gamma)
    return np.array(
        [abs(c2), abs(math.cos(q[5])), abs(math.sin(q[3])), separation,
         rho / (lengths["L1"] + lengths["L2"])]
    )  # fmt: skip


def _assert_valid_branches_round_trip(solution: IKSolution, pose: np.ndarray) -> None:
    valid = solution.valid_branches
    if not valid:
        return
    q = np.stack([branch.q for branch in valid])
    assert np.all(np.isfinite(q))
    assert all(branch.reason is IKReason.OK for branch in valid)
    position, rotation = pose_error(forward_kinematics(ARM, q), pose)  # the numpy FK
    assert np.all(position <= POSITION_TOL) and np.all(rotation <= ORIENTATION_TOL)
    kernel_position = np.array([branch.position_residual for branch in valid])
    kernel_rotation = np.array([branch.orientation_residual for branch in valid])
    # The kernel's own FK agrees with the numpy FK on the residuals.
    assert np.all(np.abs(kernel_position - position) <= 1e-12)
    assert np.all(np.abs(kernel_rotation - rotation) <= 1e-12)
    assert np.all(kernel_position <= POSITION_TOL) and np.all(kernel_rotation <= ORIENTATION_TOL)


def _assert_nothing_valid(solution: IKSolution, reason: IKReason | None = None) -> None:
    assert not solution.any_valid
    for branch in solution.branches:
        assert not branch.valid
        if reason is not None:
            assert branch.reason is reason


# --- properties ---------------------------------------------------------------------------


@settings()
@given(joint_vectors)
def test_every_valid_branch_round_trips(q: np.ndarray) -> None:
    pose = forward_kinematics(ARM, q)
    solution = solve_ik(ARM, pose, q[1])
    _assert_valid_branches_round_trip(solution, pose)
    for branch in solution.branches:
        assert branch.q[1] == q[1] or not branch.valid  # θ2 is the locked value
        assert branch.q.shape == (7,) and not branch.q.flags.writeable


@settings()
@given(joint_vectors)
def test_generating_q_is_among_the_branches(q: np.ndarray) -> None:
    assume(np.all(_singularity_measures(q) >= NEAR_SINGULAR))
    solution = solve_ik(ARM, forward_kinematics(ARM, q), q[1])
    assert _branch_distance(solution, q) <= Q_MATCH_TOL


@settings()
@given(joint_vectors)
def test_select_branch_returns_the_generating_q(q: np.ndarray) -> None:
    assume(np.all(_singularity_measures(q) >= NEAR_SINGULAR))
    solution = solve_ik(ARM, forward_kinematics(ARM, q), q[1])
    for tolerance in (None, 1e-6, np.full(7, 1e-6)):
        selection = select_branch(ARM, solution, q, jump_tolerance=tolerance)
        assert selection.ok and selection.q is not None
        assert np.max(np.abs(selection.q - q)) <= Q_MATCH_TOL  # the very angles, not mod 2π
        assert selection.distance <= Q_MATCH_TOL
        assert np.all(selection.q >= ARM.lower_limit - 1e-9)
        assert np.all(selection.q <= ARM.upper_limit + 1e-9)


@settings()
@given(
    st.lists(joint_vectors, min_size=1, max_size=8),
    st.lists(st.sampled_from([0, 0, 0, 1, 2, 3, 4]), min_size=8, max_size=8),
)
def test_batched_equals_scalar_bit_for_bit(qs: list[np.ndarray], spoilers: list[int]) -> None:
    """Same kernel per pose: identical arrays, hostile rows included."""
    q = np.stack(qs)
    poses = forward_kinematics(ARM, q)
    theta2 = q[:, 1].copy()
    for i, spoiler in enumerate(spoilers[: len(qs)]):
        if spoiler == 1:
            poses[i, 0, 3] = math.nan
        elif spoiler == 2:
            theta2[i] = math.pi / 2  # locked-θ2 singular
        elif spoiler == 3:
            poses[i, :3, 3] = [50.0, 0.0, 0.0]  # out of reach
        elif spoiler == 4:
            poses[i, 0, 0] *= 1.01  # not orthonormal
    batch = solve_ik_batch(ARM, poses, theta2)
    for i in range(len(qs)):
        scalar = solve_ik_arrays(ARM, poses[i], theta2[i])
        batched = (batch.q, batch.valid, batch.residual, batch.measures, batch.reason)
        for one, other in zip(scalar, (array[i] for array in batched), strict=True):
            assert one.dtype == other.dtype and one.shape == other.shape
            assert np.array_equal(one, other, equal_nan=True)
            # bit for bit, NaN payloads and signed zeros included
            assert one.tobytes() == np.ascontiguousarray(other).tobytes()


@settings()
@given(
    joint_vectors,
    st.sampled_from([-1.0, 1.0]),
    st.floats(0.05, 0.35).flatmap(lambda d: st.sampled_from([d, -d])),
)
def test_theta2_search_escapes_a_singular_locked_theta2(
    q: np.ndarray, side: float, offset: float
) -> None:
    """Seeded at θ2 = ±90° (singular), the search finds a θ2 no farther than the one used."""
    generating = q.copy()
    generating[1] = side * math.pi / 2 + offset
    assume(np.all(_singularity_measures(generating)[1:] >= 0.1))
    pose = forward_kinematics(ARM, generating)
    seed = generating.copy()
    seed[1] = side * math.pi / 2
    result = solve_with_theta2_search(ARM, pose, seed)
    assert result.locked_reason is SelectionReason.LOCKED_JOINT_SINGULAR
    assert result.searched and result.selection.ok and result.selection.q is not None
    position, rotation = pose_error(forward_kinematics(ARM, result.selection.q), pose)
    assert position <= POSITION_TOL and rotation <= ORIENTATION_TOL
    assert result.theta2 == result.selection.q[1]
    assert abs(math.cos(result.theta2)) >= 1e-2 - 1e-12  # the search margin
    assert abs(result.theta2 - seed[1]) <= abs(offset) + DEFAULT_THETA2_STEP


@pytest.mark.parametrize("theta2", [math.pi / 2, -math.pi / 2, 3 * math.pi / 2, -3 * math.pi / 2])
def test_theta2_search_at_exactly_plus_minus_90_degrees(theta2: float) -> None:
    rng = np.random.default_rng(7)
    generating = rng.uniform(-1.0, 1.0, 7)
    generating[1] = theta2 + 0.2
    pose = forward_kinematics(ARM, generating)
    seed = generating.copy()
    seed[1] = theta2
    locked = solve_ik(ARM, pose, theta2)
    _assert_nothing_valid(locked, IKReason.SINGULAR)
    result = solve_with_theta2_search(ARM, pose, seed)
    assert result.selection.ok and result.selection.q is not None
    assert 0.0 < abs(result.theta2 - theta2) <= 0.2 + DEFAULT_THETA2_STEP
    position, rotation = pose_error(forward_kinematics(ARM, result.selection.q), pose)
    assert position <= POSITION_TOL and rotation <= ORIENTATION_TOL


def test_theta2_search_respects_the_jump_tolerance() -> None:
    rng = np.random.default_rng(11)
    generating = rng.uniform(-1.0, 1.0, 7)
    generating[1] = math.pi / 2 + 0.05
    pose = forward_kinematics(ARM, generating)
    seed = generating.copy()
    seed[1] = math.pi / 2
    tolerance = np.full(7, math.radians(10.0))
    result = solve_with_theta2_search(ARM, pose, seed, jump_tolerance=tolerance)
    assert result.selection.ok and result.selection.q is not None
    assert np.all(np.abs(result.selection.q - seed) <= tolerance)
    # A span too small to leave the singular region finds nothing, and says why.
    stuck = solve_with_theta2_search(ARM, pose, seed, jump_tolerance=1e-4)
    assert not stuck.selection.ok and stuck.selection.q is None
    assert stuck.selection.reason is SelectionReason.LOCKED_JOINT_SINGULAR


def test_locked_theta2_that_works_is_not_searched() -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2])
    result = solve_with_theta2_search(ARM, forward_kinematics(ARM, q), q)
    assert result.selection.ok and not result.searched and result.evaluations == 1
    assert result.theta2 == q[1]
    np.testing.assert_allclose(result.selection.q, q, atol=Q_MATCH_TOL)


def test_most_random_poses_have_all_eight_branches() -> None:
    rng = np.random.default_rng(2024)
    q = rng.uniform(ARM.lower_limit, ARM.upper_limit, (2000, 7))
    batch = solve_ik_batch(ARM, forward_kinematics(ARM, q), q[:, 1])
    assert np.mean(batch.valid.all(axis=1)) > 0.75  # SPEC §2: about 80 %
    assert np.all(batch.valid.any(axis=1))


def test_lengths_come_from_the_arm_model() -> None:
    """A different arm (other lengths, a base offset) round-trips: nothing is hard-coded."""
    text = resources.files("controller.data").joinpath("arm_sra7.yaml").read_text("utf-8")
    document = yaml.safe_load(text)
    document["lengths"].update(
        {"d1": 0.5, "d2": 0.41, "d3": 0.2, "d4": 0.3, "d5": 0.15, "d6": 0.25, "dT": 0.9,
         "L1": 2.5, "L2": 3.9}
    )  # fmt: skip
    document["base_offset"] = [0.4, -1.2, 2.0]
    other = parse_arm_model(document, "<modified sra7>")
    rng = np.random.default_rng(5)
    for q in rng.uniform(other.lower_limit, other.upper_limit, (50, 7)):
        pose = forward_kinematics(other, q)
        solution = solve_ik(other, pose, q[1])
        assert solution.any_valid
        for branch in solution.valid_branches:
            position, rotation = pose_error(forward_kinematics(other, branch.q), pose)
            assert position <= POSITION_TOL and rotation <= ORIENTATION_TOL
        if np.all(_measures_for(q) >= 0.1):
            distances = [np.max(np.abs(_wrapped(b.q - q))) for b in solution.valid_branches]
            assert min(distances) <= Q_MATCH_TOL


def _measures_for(q: np.ndarray) -> np.ndarray:
    """The joint-angle measures only (the shoulder ones need the other arm's frames)."""
    return np.array([abs(math.cos(q[1])), abs(math.cos(q[5])), abs(math.sin(q[3]))])


def test_an_arm_outside_the_closed_form_layout_is_refused() -> None:
    alpha = ARM.alpha.copy()
    alpha[2] = math.radians(30.0)
    with pytest.raises(ValueError, match="locked-θ2 IK"):
        solve_ik(dataclasses.replace(ARM, alpha=alpha), np.eye(4), 0.0)


# --- hostile inputs -----------------------------------------------------------------------


def _everything_survives(pose: np.ndarray, theta2: float) -> IKSolution:
    """Every entry point on one input: no exception, no NaN marked valid."""
    solution = solve_ik(ARM, pose, theta2)
    for branch in solution.branches:
        if branch.valid:
            assert np.all(np.isfinite(branch.q))
            assert np.isfinite(branch.position_residual)
    seed = np.zeros(7)
    seed[1] = theta2 if math.isfinite(theta2) else 0.0
    selection = select_branch(ARM, solution, seed)
    assert selection.ok == (selection.q is not None)
    if math.isfinite(theta2):  # the fused path solves at θ2 = seed[1]
        _assert_same_selection(solve_and_select(ARM, pose, seed), selection)
    result = solve_with_theta2_search(ARM, pose, seed, max_span=math.radians(5.0))
    assert result.selection.ok == (result.selection.q is not None)
    batch = solve_ik_batch(ARM, pose[None], theta2)
    assert not np.any(batch.valid & ~np.all(np.isfinite(batch.q), axis=-1))
    return solution


@pytest.mark.parametrize("theta2", [math.pi / 2, -math.pi / 2, 3 * math.pi / 2])
def test_locked_theta2_at_90_degrees_is_singular(theta2: float) -> None:
    q = np.array([0.3, 0.1, 0.9, 1.1, -0.7, 0.5, 0.2])
    solution = _everything_survives(forward_kinematics(ARM, q), theta2)
    _assert_nothing_valid(solution, IKReason.SINGULAR)
    assert abs(solution.branches[0].singularity.cos_theta2) < SINGULARITY_TOL
    selection = select_branch(ARM, solution, q)
    assert selection.reason is SelectionReason.LOCKED_JOINT_SINGULAR


@pytest.mark.parametrize("q6", [math.pi / 2, -math.pi / 2])
def test_wrist_aligned_branches_are_singular(q6: float) -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, q6, 0.2])
    pose = forward_kinematics(ARM, q)
    solution = _everything_survives(pose, q[1])
    _assert_valid_branches_round_trip(solution, pose)
    aligned = [b for b in solution.branches if abs(b.singularity.cos_theta6) < SINGULARITY_TOL]
    assert len(aligned) >= 4  # both wrist signs of the generating shoulder root
    for branch in aligned:
        assert not branch.valid and branch.reason is IKReason.SINGULAR
    assert _branch_distance(solution, q) > Q_MATCH_TOL


@pytest.mark.parametrize("q4", [0.0, math.pi, -math.pi])
def test_straight_or_folded_elbow_is_singular(q4: float) -> None:
    q = np.array([0.3, -0.4, 0.9, q4, -0.7, 0.5, 0.2])
    pose = forward_kinematics(ARM, q)
    solution = _everything_survives(pose, q[1])
    _assert_valid_branches_round_trip(solution, pose)
    elbow_singular = [
        b for b in solution.branches if abs(b.singularity.sin_theta4) < SINGULARITY_TOL
    ]
    assert len(elbow_singular) >= 2
    for branch in elbow_singular:
        assert not branch.valid and branch.reason is IKReason.SINGULAR


@pytest.mark.parametrize(
    "position", [[50.0, 0.0, 0.0], [0.0, 0.0, -9.0], [1e300, -1e300, 1e300], [8.2, 0.0, 0.635]]
)
def test_out_of_reach(position: list[float]) -> None:
    pose = np.eye(4)
    pose[:3, 3] = position
    solution = _everything_survives(pose, 0.3)
    _assert_nothing_valid(solution, IKReason.OUT_OF_REACH)
    selection = select_branch(ARM, solution, np.zeros(7))
    assert selection.reason is SelectionReason.NO_SOLUTION_OUT_OF_REACH
    result = solve_with_theta2_search(ARM, pose, np.zeros(7))
    assert result.searched and not result.selection.ok
    assert result.selection.reason is SelectionReason.NO_SOLUTION_OUT_OF_REACH


def test_elbow_out_of_reach_with_a_valid_shoulder() -> None:
    """Wrist 1 cm beyond the straight elbow along the boom: the θ1 roots exist, θ4 does not."""
    q = np.array([0.3, -0.4, 0.9, 0.0, -0.7, 0.5, 0.2])
    frames = joint_frames(ARM, q)
    boom = frames[6, :3, 3] - frames[2, :3, 3]
    boom -= (boom @ frames[2, :3, 2]) * frames[2, :3, 2]  # in the boom plane
    pose = frames[7].copy()
    pose[:3, 3] += 0.01 * boom / np.linalg.norm(boom)
    solution = _everything_survives(pose, q[1])
    out = [b for b in solution.branches if b.reason is IKReason.OUT_OF_REACH]
    assert out and all(math.isfinite(b.singularity.theta1_separation) for b in out)
    assert all(math.isnan(b.singularity.sin_theta4) and np.all(np.isnan(b.q)) for b in out)


@settings()
@given(
    st.integers(0, 3),
    st.integers(0, 3),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.booleans(),
)
def test_non_finite_input_is_invalid(row: int, column: int, bad: float, in_theta2: bool) -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2])
    pose = forward_kinematics(ARM, q)
    theta2 = q[1]
    if in_theta2:
        theta2 = bad
    else:
        pose[row, column] = bad
    solution = _everything_survives(pose, theta2)
    _assert_nothing_valid(solution, IKReason.INVALID_INPUT)
    assert np.all(np.isnan([b.q for b in solution.branches]))
    assert select_branch(ARM, solution, q).reason is SelectionReason.INVALID_INPUT
    result = solve_with_theta2_search(ARM, pose, q if not in_theta2 else np.where(
        np.arange(7) == 1, bad, q))  # fmt: skip
    assert result.selection.reason is SelectionReason.INVALID_INPUT and not result.searched


@settings()
@given(
    st.integers(0, 2),
    st.integers(0, 2),
    st.floats(1e-8, 1.0).flatmap(lambda e: st.sampled_from([e, -e])),
)
def test_non_orthonormal_rotation_is_invalid(row: int, column: int, error: float) -> None:
    pose = np.eye(4)
    pose[:3, :3] = rpy_to_matrix(0.3, -0.2, 1.1)
    pose[:3, 3] = [2.0, 1.0, 0.5]
    pose[row, column] += error
    solution = _everything_survives(pose, 0.1)
    _assert_nothing_valid(solution, IKReason.INVALID_INPUT)


@pytest.mark.parametrize("case", ["reflection", "bottom_row", "scaled"])
def test_bad_homogeneous_matrix_is_invalid(case: str) -> None:
    pose = forward_kinematics(ARM, np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2]))
    if case == "reflection":
        pose[:3, 2] *= -1.0  # det = −1, columns still orthonormal
    elif case == "bottom_row":
        pose[3, 0] = 0.5
    else:
        pose[:3, :3] *= 1.0 + 1e-9
    _assert_nothing_valid(_everything_survives(pose, -0.4), IKReason.INVALID_INPUT)


def test_rotation_within_the_tolerance_is_accepted() -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2])
    pose = forward_kinematics(ARM, q)
    pose[0, 0] += 1e-12  # well inside ORTHONORMAL_TOL
    solution = solve_ik(ARM, pose, q[1])
    assert _branch_distance(solution, q) <= Q_MATCH_TOL


def test_huge_theta2_is_invalid_not_imprecise() -> None:
    pose = forward_kinematics(ARM, np.zeros(7) + 0.3)
    _assert_nothing_valid(_everything_survives(pose, 1e300), IKReason.INVALID_INPUT)


def test_seed_and_tolerance_checks() -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2])
    solution = solve_ik(ARM, forward_kinematics(ARM, q), q[1])
    bad_seed = q.copy()
    bad_seed[4] = math.nan
    assert select_branch(ARM, solution, bad_seed).reason is SelectionReason.INVALID_INPUT
    far = q + 1.0
    assert select_branch(ARM, solution, far, 0.01).reason is SelectionReason.JUMP_TOO_LARGE
    with pytest.raises(ValueError):
        select_branch(ARM, solution, q, jump_tolerance=-1.0)
    with pytest.raises(ValueError):
        select_branch(ARM, solution, q[:6])


def test_joint_limits_are_enforced() -> None:
    """With narrow limits the same branches exist but none fits: JOINT_LIMITS."""
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2])
    lower, upper = np.full(7, -0.1), np.full(7, 0.1)
    lower[1], upper[1] = -1.0, 1.0  # θ2 itself fits
    narrow = dataclasses.replace(ARM, lower_limit=lower, upper_limit=upper)
    solution = solve_ik(narrow, forward_kinematics(narrow, q), q[1])
    assert solution.any_valid
    assert select_branch(narrow, solution, q).reason is SelectionReason.JOINT_LIMITS


def test_two_equivalents_inside_the_limits_pick_the_one_nearest_the_seed() -> None:
    q = np.array([0.3, -0.4, 0.9, 1.1, -0.7, 0.5, -2.0])  # −2 and −2 + 2π are both in ±270°
    solution = solve_ik(ARM, forward_kinematics(ARM, q), q[1])
    seed = q.copy()
    seed[6] = 4.0
    selection = select_branch(ARM, solution, seed)
    assert selection.ok and selection.q is not None
    assert math.isclose(selection.q[6], -2.0 + 2 * math.pi, abs_tol=Q_MATCH_TOL)


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError):
        solve_ik(ARM, np.eye(3), 0.0)
    with pytest.raises(ValueError):
        solve_ik_batch(ARM, np.eye(4), 0.0)
    with pytest.raises(ValueError):
        solve_ik_batch(ARM, np.stack([np.eye(4)] * 3), np.zeros(2))
    empty = solve_ik_batch(ARM, np.zeros((0, 4, 4)), 0.0)
    assert empty.q.shape == (0, 8, 7)


# --- the fused solve and selection (BranchSelector, solve_and_select) -----------------------

lower_limit = np.full(7, -1.0)
lower_limit[1] = ARM.lower_limit[1]
NARROW = dataclasses.replace(ARM, lower_limit=lower_limit, upper_limit=-lower_limit)
jump_tolerances = st.one_of(
    st.none(),
    st.sampled_from([0.0, 1e-9, math.inf]),
    st.floats(0.0, 1.0),
    st.tuples(*[st.floats(0.0, 0.5)] * 7).map(np.array),
)
margins = st.sampled_from([0.0, 1e-7, 1e-3, 0.1, 0.5])
seed_noise = st.tuples(*[st.floats(-0.1, 0.1)] * 7).map(np.array)


def _assert_same_selection(got: Selection, expected: Selection) -> None:
    assert (got.reason, got.index) == (expected.reason, expected.index)
    assert got.distance == expected.distance
    if expected.q is None:
        assert got.q is None
    else:  # bit for bit, signed zeros included
        assert got.q is not None and got.q.tobytes() == expected.q.tobytes()
        assert not got.q.flags.writeable


def _seed_for(q: np.ndarray, kind: str, noise: np.ndarray, other: np.ndarray) -> np.ndarray:
    if kind == "near":
        return q + noise
    if kind == "wrapped":  # the same joints 2π away on some axes
        return q + TWO_PI * np.sign(np.round(noise * 10.0)) + noise * 1e-3
    if kind == "far":
        return q + 30.0 * noise
    return other


seed_kinds = st.sampled_from(["near", "wrapped", "far", "other"])


@settings()
@given(joint_vectors, seed_kinds, seed_noise, joint_vectors, jump_tolerances, margins,
       st.sampled_from([ARM, NARROW]))  # fmt: skip
def test_fused_selection_equals_select_branch_of_solve_ik(
    q: np.ndarray, kind: str, noise: np.ndarray, other: np.ndarray,
    jump: float | np.ndarray | None, margin: float, arm,
) -> None:  # fmt: skip
    """The controller's one-call path gives select_branch(solve_ik(pose, seed[1]), seed)'s
    Selection, bit for bit: same branch, same mapped q, same reason."""
    pose = forward_kinematics(ARM, q)
    seed = _seed_for(q, kind, noise, other)
    expected = select_branch(arm, solve_ik(arm, pose, seed[1]), seed, jump,
                             singularity_margin=margin)  # fmt: skip
    _assert_same_selection(
        solve_and_select(arm, pose, seed, jump, singularity_margin=margin), expected
    )
    selector = BranchSelector(arm, jump)
    for _ in range(2):  # the kept arrays are overwritten, never reused as results
        _assert_same_selection(selector.select(pose, seed, singularity_margin=margin), expected)
        chosen = np.empty(7)
        branch, distance, reason = selector.choose(pose, seed, margin, chosen)
        assert (reason, branch if branch >= 0 else None) == (expected.reason, expected.index)
        assert distance == expected.distance
        if expected.q is not None:
            assert chosen.tobytes() == expected.q.tobytes()


def _brute_force(arm, solution: IKSolution, seed: np.ndarray,
                 jump: np.ndarray, margin: float) -> tuple[SelectionReason, int | None, list]:
    """The selection rules of the ik module docstring, the slow way: every 2π-equivalent
    within three turns, tested against the limits one by one (a seed exactly halfway
    between two takes the even multiple of 2π, as np.rint rounds)."""
    best, best_distance, mapped_best = None, math.inf, []
    reached = 0  # 1: a valid branch, 2: … outside the margin, 3: … inside the limits
    for b in solution.branches:
        if not b.valid:
            continue
        reached = max(reached, 1)
        measures = dataclasses.astuple(b.singularity)
        if margin > 0 and not all(abs(m) >= margin for m in measures):
            continue
        reached = max(reached, 2)
        mapped = []
        for j, angle in enumerate(b.q.tolist()):
            options = [(abs(angle + TWO_PI * k - seed[j]), k % 2, angle + TWO_PI * k)
                       for k in range(-3, 4)
                       if arm.lower_limit[j] - LIMIT_SLACK - angle <= TWO_PI * k
                       <= arm.upper_limit[j] + LIMIT_SLACK - angle]  # fmt: skip
            if not options:
                break
            mapped.append(min(options)[2])
        else:
            reached = 3
            steps = [abs(a - s) for a, s in zip(mapped, seed.tolist(), strict=True)]
            within = all(step <= tol for step, tol in zip(steps, jump, strict=True))
            if within and max(steps) < best_distance:
                best, best_distance, mapped_best = b.index, max(steps), mapped
    if best is not None:
        return SelectionReason.OK, best, mapped_best
    codes = [b.reason for b in solution.branches]
    why = SelectionReason
    if reached:
        outcome = (why.LOCKED_JOINT_SINGULAR, why.JOINT_LIMITS, why.JUMP_TOO_LARGE)[reached - 1]
    elif all(c is IKReason.INVALID_INPUT for c in codes):
        outcome = why.INVALID_INPUT
    elif IKReason.SINGULAR in codes:
        outcome = why.LOCKED_JOINT_SINGULAR
    elif IKReason.RESIDUAL_TOO_LARGE in codes:
        outcome = why.RESIDUAL_TOO_LARGE
    else:
        outcome = why.NO_SOLUTION_OUT_OF_REACH
    return outcome, None, []


@settings()
@given(joint_vectors, seed_kinds, seed_noise, joint_vectors, jump_tolerances, margins,
       st.sampled_from([ARM, NARROW]), st.sampled_from([0, 0, 0, 1, 2, 3]))  # fmt: skip
def test_selection_follows_the_documented_rules(
    q: np.ndarray, kind: str, noise: np.ndarray, other: np.ndarray,
    jump: float | np.ndarray | None, margin: float, arm, spoiler: int,
) -> None:  # fmt: skip
    """The selection kernel against a brute-force reading of the rules (module docstring)."""
    pose = forward_kinematics(ARM, q)
    seed = _seed_for(q, kind, noise, other)
    theta2 = float(seed[1])
    if spoiler == 1:
        pose[1, 3] = math.nan
    elif spoiler == 2:
        theta2 = math.pi / 2  # locked-θ2 singular
    elif spoiler == 3:
        pose[:3, 3] = [50.0, 0.0, 0.0]  # out of reach
    solution = solve_ik(arm, pose, theta2)
    selection = select_branch(arm, solution, seed, jump, singularity_margin=margin)
    tolerance = np.broadcast_to(math.inf if jump is None else jump, (7,)).tolist()
    reason, index, mapped = _brute_force(arm, solution, seed, tolerance, margin)
    assert (selection.reason, selection.index) == (reason, index)
    if index is not None:
        assert selection.q is not None and selection.q.tolist() == mapped


def test_nearest_equivalents_broadcasts_like_numpy() -> None:
    """The public helper maps any shape with the kernels' rule (NaN stays NaN, never fits)."""
    q = np.array([[0.5, 4.0, -4.5, math.nan], [7.0, -7.0, 0.0, 1.0]])
    mapped, fits = nearest_equivalents(q, 0.0, -4.7, 4.7)
    assert mapped.shape == q.shape and fits.tolist() == [False, True]
    np.testing.assert_array_equal(mapped[1], [7.0 - TWO_PI, -7.0 + TWO_PI, 0.0, 1.0])
    np.testing.assert_array_equal(mapped[0, :3], [0.5, 4.0 - TWO_PI, -4.5 + TWO_PI])
    assert math.isnan(mapped[0, 3])
    wide, fits_wide = nearest_equivalents(np.array([1.0, 1.0]), np.array([7.0, -5.0]), -10.0, 10.0)
    np.testing.assert_array_equal(wide, [1.0 + TWO_PI, 1.0 - TWO_PI])
    assert fits_wide


# --- the kernel's own numerics ----------------------------------------------------------------


@settings()
@given(st.floats(-1e5, 1e5, allow_nan=False))
def test_kernel_sincos_matches_libm(x: float) -> None:
    sine, cosine = ik_kernel._sincos(x)
    # ~1 ulp of a value in [−1, 1] for ours, ½ ulp for libm.
    assert abs(sine - math.sin(x)) <= 2.3e-16 and abs(cosine - math.cos(x)) <= 2.3e-16


@settings()
@given(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True)
)
def test_kernel_atan2_matches_libm(y: float, x: float) -> None:
    got, expected = ik_kernel._atan2(y, x), math.atan2(y, x)
    if math.isnan(expected):
        assert math.isnan(got)
    else:
        assert abs(got - expected) <= 4.5e-16
        assert math.copysign(1, got) == math.copysign(1, expected)


def test_pure_python_kernel_agrees(tmp_path) -> None:
    """NUMBA_DISABLE_JIT=1 runs the same kernel as plain Python with the same results."""
    q = np.array([[0.3, -0.4, 0.9, 1.1, -0.7, 0.5, 0.2], [2.0, 1.0, -2.5, -0.3, 3.0, -1.2, 4.0]])
    poses = forward_kinematics(ARM, q)
    cases = [(poses[0], q[0, 1]), (poses[1], q[1, 1]), (poses[0], math.pi / 2)]
    cases.append((poses[1], math.nan))
    far = np.eye(4)
    far[:3, 3] = [40.0, 0.0, 0.0]
    cases.append((far, 0.0))
    path = tmp_path / "cases.json"
    path.write_text(json.dumps([[p.tolist(), t] for p, t in cases]))
    script = (
        "import json, sys, numpy as np\n"
        "from controller.arm_model import load_arm_model\n"
        "from controller.kinematics.ik import solve_and_select, solve_ik_arrays\n"
        "arm = load_arm_model()\n"
        "out = []\n"
        "for pose, theta2 in json.load(open(sys.argv[1])):\n"
        "    q, valid, residual, measures, reason = solve_ik_arrays(arm, np.array(pose), theta2)\n"
        "    seed = np.array([0.25, theta2, 0.85, 1.15, -0.75, 0.45, 0.25])\n"
        "    s = solve_and_select(arm, np.array(pose), seed, singularity_margin=1e-3)\n"
        "    out.append([q.tolist(), valid.tolist(), residual.tolist(), measures.tolist(),"
        " reason.tolist(), s.reason.name, s.index, None if s.q is None else s.q.tolist()])\n"
        "print(json.dumps(out))\n"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)], env=env, capture_output=True, text=True,
        check=False, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    pure = json.loads(done.stdout)  # Python's json reads NaN back
    for (pose, theta2), (q_py, valid_py, residual_py, measures_py, reason_py, *chosen) in zip(
        cases, pure, strict=True
    ):
        q_jit, valid_jit, residual_jit, measures_jit, reason_jit = solve_ik_arrays(
            ARM, pose, theta2
        )
        assert valid_jit.tolist() == valid_py and reason_jit.tolist() == reason_py
        for jit, py in ((q_jit, q_py), (residual_jit, residual_py), (measures_jit, measures_py)):
            np.testing.assert_allclose(jit, np.array(py), rtol=0, atol=1e-12, equal_nan=True)
        seed = np.array([0.25, theta2, 0.85, 1.15, -0.75, 0.45, 0.25])
        selection = solve_and_select(ARM, pose, seed, singularity_margin=1e-3)
        reason_name, index, q_chosen = chosen
        assert (selection.reason.name, selection.index) == (reason_name, index)
        if selection.q is not None:
            np.testing.assert_allclose(selection.q, q_chosen, rtol=0, atol=1e-12)
    assert any(index is not None for *_, index, _ in pure)  # a selection was made
