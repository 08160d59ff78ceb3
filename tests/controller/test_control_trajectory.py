"""Cartesian → joint set-points: continuity of the branch, safe stops instead of jumps."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controller.config import load_config
from controller.control.frames import offset_pose, pose_offset
from controller.control.trajectory import CartesianApproach, CartesianToJoint, JointApproach
from controller.kinematics.fk import forward_kinematics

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
