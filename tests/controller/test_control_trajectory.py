"""Cartesian → joint set-points: continuity of the branch, safe stops instead of jumps."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import load_config
from controller.control.frames import offset_pose, pose_offset
from controller.control.trajectory import (
    STEP_SLACK,
    CartesianApproach,
    CartesianToJoint,
    JointApproach,
    JointCommand,
)
from controller.kinematics.fk import forward_kinematics
from controller.kinematics.ik import select_branch, solve_ik

CONFIG = load_config()
ARM = CONFIG.arm
T = CONFIG.period
Q0 = np.array(CONFIG.docking.pre_dock_joints)


@pytest.fixture(scope="module")
def converter() -> CartesianToJoint:
    return CartesianToJoint.from_config(CONFIG)


def _follow(converter: CartesianToJoint, poses, q_start):
    """Feed poses one per cycle; stop at the first safe stop. Returns (qs, commands)."""
    q = np.array(q_start)
    qs, commands = [q.copy()], []
    for pose in poses:
        command = converter.solve(pose, q)
        commands.append(command)
        if command.safe_stop:
            break
        q = command.q
        qs.append(q.copy())
    return np.array(qs), commands


def test_limits_come_from_the_arm_model_and_period(converter: CartesianToJoint) -> None:
    np.testing.assert_allclose(converter.max_step, ARM.max_rate * T)
    assert converter.max_step[0] == pytest.approx(math.radians(4.0) * 0.05)


def test_branch_is_continuous_along_a_cartesian_line(converter: CartesianToJoint) -> None:
    """0.3 m along the docking axis and 0.1 m sideways, plus a 3° roll, in 200 cycles."""
    start = forward_kinematics(ARM, Q0)
    line = np.array([0.1, 0.0, 0.3, 0.0, 0.0, math.radians(3.0)])
    poses = [offset_pose(start, line * k / 200) for k in range(1, 201)]
    qs, commands = _follow(converter, poses, Q0)
    assert all(c.reason == "ok" for c in commands), commands[-1].reason
    assert len({c.branch for c in commands}) == 1
    steps = np.abs(np.diff(qs, axis=0))
    assert np.all(steps <= converter.max_step * (1 + 1e-12))
    np.testing.assert_allclose(qs[:, 1], Q0[1])  # θ2 locked at its current value
    reached = forward_kinematics(ARM, qs[1:])
    for pose, got in zip(poses, reached, strict=True):
        np.testing.assert_allclose(pose_offset(pose, got), 0.0, atol=1e-9)


def test_safe_stop_instead_of_a_wrap_forced_by_a_joint_limit(converter) -> None:
    """θ7 at 269.95° and a command rolling the tool on to 270.1°: inside ±270° the pose is
    reachable only as θ7 = −89.9° (a 360° wrap) or on the flipped wrist (θ7 = 90.1°, θ5
    and θ6 flipped too): the nearest is still half a turn away, so it is refused."""
    q = Q0.copy()
    q[6] = math.radians(269.95)
    beyond = q.copy()
    beyond[6] = math.radians(270.10)
    command = converter.solve(forward_kinematics(ARM, beyond), q)
    assert command.safe_stop
    assert "step limit" in command.reason
    assert np.max(np.abs(command.step)) > math.pi / 2


def test_safe_stop_when_the_elbow_straightens(converter: CartesianToJoint) -> None:
    """Pull the tool radially away from the shoulder: joint steps grow as sin θ4 → 0 and
    the branch ends at full reach; the converter stops, never jumps, never overshoots."""
    q = Q0.copy()
    start = forward_kinematics(ARM, q)
    shoulder = np.array([0.0, 0.0, ARM.lengths["d1"]])
    outward = start[:3, 3] - shoulder
    outward /= np.linalg.norm(outward)
    poses = []
    for k in range(1, 4000):
        pose = start.copy()
        pose[:3, 3] += outward * 0.001 * k  # 1 mm per cycle
        poses.append(pose)
    qs, commands = _follow(converter, poses, q)
    assert commands[-1].safe_stop, "the line leaves the workspace: it must stop"
    assert len(commands) < len(poses)
    assert abs(qs[-1][3]) < math.radians(15.0)  # it got close to straight first
    steps = np.abs(np.diff(qs, axis=0))
    assert np.all(steps <= converter.max_step * (1 + 1e-12))
    assert len({c.branch for c in commands if not c.safe_stop}) == 1


def test_a_command_too_far_for_one_cycle_is_refused(converter: CartesianToJoint) -> None:
    far = offset_pose(forward_kinematics(ARM, Q0), np.array([0.0, 0.0, 0.1, 0, 0, 0]))
    command = converter.solve(far, Q0)
    assert command.safe_stop and "step limit" in command.reason and command.step is not None


def test_out_of_reach_and_bad_input_are_safe_stops(converter: CartesianToJoint) -> None:
    pose = forward_kinematics(ARM, Q0)
    pose[:3, 3] = [50.0, 0.0, 0.0]
    command = converter.solve(pose, Q0)
    assert command.safe_stop and command.reason.startswith("IK:")
    assert converter.solve(forward_kinematics(ARM, Q0), np.full(7, np.nan)).safe_stop


def _composed(converter: CartesianToJoint, pose: np.ndarray, q_now: np.ndarray) -> JointCommand:
    """What `solve` does, spelled out with the public IK functions (select_branch of
    solve_ik at θ2 = q[1], then the step limit): the reference for its one-call path."""
    selection = select_branch(ARM, solve_ik(ARM, pose, q_now[1]), q_now,
                              singularity_margin=converter.singularity_margin)  # fmt: skip
    if not selection.ok or selection.q is None:
        return JointCommand(None, f"IK: {selection.reason.value}", selection=selection.reason)
    q = np.array(selection.q)
    step = q - q_now
    limit = converter.max_step
    if np.any(np.abs(step) > limit * (1.0 + STEP_SLACK)):
        j = int(np.argmax(np.abs(step) / limit))
        return JointCommand(
            None,
            f"step limit: joint {j + 1} would move {step[j]:+.6f} rad "
            f"(limit {limit[j]:.6f} rad per cycle; branch {selection.index})",
            step=step, branch=selection.index, selection=selection.reason,
        )  # fmt: skip
    return JointCommand(q, "ok", step=step, branch=selection.index, selection=selection.reason)


def _assert_same_command(got: JointCommand, expected: JointCommand) -> None:
    assert (got.reason, got.branch, got.selection) == (
        expected.reason, expected.branch, expected.selection)  # fmt: skip
    for mine, theirs in ((got.q, expected.q), (got.step, expected.step)):
        assert (mine is None) == (theirs is None)
        if theirs is not None:  # bit for bit
            assert mine is not None and mine.tobytes() == theirs.tobytes()
    if got.q is not None:
        assert got.q.flags.writeable and got.q.flags.owndata  # the caller's to keep


motions = st.tuples(*[st.floats(-0.02, 0.02)] * 3, *[st.floats(-0.05, 0.05)] * 3).map(np.array)
joint_offsets = st.tuples(*[st.floats(-0.3, 0.3)] * 7).map(np.array)


@settings()
@given(joint_offsets, motions, st.sampled_from([1.0, 1e-3, 30.0]), st.sampled_from([0.0, 0.3]))
def test_solve_equals_select_branch_of_solve_ik_and_the_step_limit(
    offset: np.ndarray, motion: np.ndarray, scale: float, margin: float
) -> None:
    """Small, large and far commands from joints around the pre-dock pose: the same
    set-point, step, branch and reason (refusals included) as the composed public path."""
    converter = CartesianToJoint(ARM, T, singularity_margin=margin)
    q_now = Q0 + offset
    pose = offset_pose(forward_kinematics(ARM, q_now), motion * scale)
    for _ in range(2):  # the first call builds the kernel's arrays, the second reuses them
        _assert_same_command(converter.solve(pose, q_now), _composed(converter, pose, q_now))


def test_invalid_current_joints_are_refused_before_the_pose_is_looked_at() -> None:
    converter = CartesianToJoint.from_config(CONFIG)
    pose = forward_kinematics(ARM, Q0)
    bad = Q0.copy()
    bad[3] = math.inf
    for _ in range(2):  # before and after the first successful solve
        for current in (bad, np.full(7, np.nan), Q0[:6], [0.0] * 8):
            command = converter.solve(np.eye(3), current)  # a bad pose too: never reached
            assert command.safe_stop and command.reason == f"invalid current joints {current!r}"
            assert converter.solve(pose, current).reason == command.reason
        assert converter.solve(pose, Q0).reason == "ok"
    with pytest.raises(ValueError, match="pose: expected shape"):
        converter.solve(np.eye(3), Q0)


def test_an_arm_outside_the_closed_form_raises_at_solve_not_at_construction() -> None:
    alpha = ARM.alpha.copy()
    alpha[2] = math.radians(30.0)
    converter = CartesianToJoint(dataclasses.replace(ARM, alpha=alpha), T)
    assert converter.solve(np.eye(4), np.full(7, np.nan)).safe_stop  # joints checked first
    for _ in range(2):
        with pytest.raises(ValueError, match="locked-θ2 IK"):
            converter.solve(np.eye(4), Q0)


def test_any_layout_of_pose_and_joints_gives_the_same_command(converter) -> None:
    pose = offset_pose(forward_kinematics(ARM, Q0), np.array([1e-3, 0, 2e-3, 0, 1e-3, 0]))
    expected = converter.solve(pose, Q0)
    assert expected.reason == "ok"
    frozen = Q0.copy()
    frozen.setflags(write=False)
    frozen_pose = pose.copy()
    frozen_pose.setflags(write=False)
    for pose_in, q_in in (
        (pose.tolist(), list(Q0)),
        (np.asfortranarray(pose), frozen),
        (frozen_pose, np.repeat(Q0, 2)[::2]),
    ):
        _assert_same_command(converter.solve(pose_in, q_in), expected)


def test_joint_approach_is_rate_limited_and_arrives() -> None:
    start = np.zeros(7)
    rate = np.asarray(CONFIG.limits.joint_rate) * CONFIG.docking.approach_rate_scale
    approach = JointApproach(start, Q0, rate, T)
    per_cycle = np.abs(Q0 - start) / (rate * T)
    assert approach.cycles == math.ceil(np.max(per_cycle))
    qs = [start]
    while not approach.done:
        qs.append(approach.step())
    steps = np.abs(np.diff(np.array(qs), axis=0))
    assert np.all(steps <= rate * T * (1 + 1e-12))
    np.testing.assert_array_equal(qs[-1], Q0)
    np.testing.assert_array_equal(approach.step(), Q0)  # holds the goal once done
    assert approach.arrived(Q0 + 0.0005, CONFIG.docking.approach_tolerance)
    assert not approach.arrived(Q0 + 0.002, CONFIG.docking.approach_tolerance)


def test_cartesian_approach_ends_on_the_goal_under_its_speeds(converter) -> None:
    start = forward_kinematics(ARM, Q0)
    goal = offset_pose(start, np.array([0.2, -0.1, 0.3, 0.05, 0.0, -0.1]))
    approach = CartesianApproach(start, goal, speed=0.01, angular_speed=0.01, period=T)
    poses = [start]
    while not approach.done:
        poses.append(approach.step())
    np.testing.assert_array_equal(poses[-1], goal)
    moves = [np.linalg.norm(pose_offset(a, b)[:3]) for a, b in itertools.pairwise(poses)]
    assert max(moves) <= 0.01 * T * (1 + 1e-9)
    _qs, commands = _follow(converter, poses[1:], Q0)
    assert all(not c.safe_stop for c in commands)
