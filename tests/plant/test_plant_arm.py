"""The arm plant: pose from the drives, Jᵀ·w loads checked against the virtual work."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from plant_rig import sra7_table

from hil.plant.arm import ArmPlant, geometric_jacobian, joint_torques
from hil.plant.dh_chain import DHChain
from hil.plant.docking import DockingEnvironment, DockingParameters, adapter_below_tool
from hil.plant.world import DockingWorld

LIMIT = math.radians(270.0)
TABLE = sra7_table()
angles = st.lists(st.floats(-LIMIT, LIMIT), min_size=7, max_size=7)
components = st.floats(-1000.0, 1000.0)
vectors = st.tuples(components, components, components)
offsets = st.tuples(*(st.floats(-1.0, 1.0),) * 3)


class FakeDrive:
    """Stands in for ElmoDrive: an angle, and a record of the loads it was given."""

    def __init__(self, angle: float) -> None:
        self.joint_angle = angle
        self.loads: list[float] = []

    def set_load_torque(self, joint_Nm: float) -> None:
        self.loads.append(joint_Nm)


class WrenchRecorder:
    def __init__(self) -> None:
        self.wrenches: list[tuple[float, ...]] = []

    def set_true_wrench(
        self, fx: float, fy: float, fz: float, tx: float, ty: float, tz: float
    ) -> None:
        self.wrenches.append((fx, fy, fz, tx, ty, tz))


def _rotation_increment(r_plus: np.ndarray, r_minus: np.ndarray) -> np.ndarray:
    """Small rotation taking r_minus to r_plus, as a base-frame vector (exact log)."""
    d = r_plus @ r_minus.T
    vee = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
    s = np.linalg.norm(vee) / 2
    angle = math.atan2(s, (np.trace(d) - 1) / 2)
    return vee / 2 if s < 1e-15 else vee * angle / (2 * s)


@given(angles, vectors, vectors, offsets)
def test_jacobian_torques_equal_the_virtual_work(
    q: list[float], force: tuple, moment: tuple, local: tuple
) -> None:
    """τ_i = ∂W/∂q_i with W the work of a wrench on a point fixed to the tool link.

    Central differences with ε = 1e-5 rad: truncation ε²/6·|∂³p| ≈ 1e-10·8 m per N and
    round-off ~1e-15 m / 2ε ≈ 1e-10 per N; with |F| ≤ 1.7 kN both stay under 1e-6 N·m,
    so 1e-5 N·m (plus 1e-9 relative) is a 10× margin. The geometry of the check is only
    the chain's FK; the Jacobian is not used.
    """
    chain = DHChain.from_table(TABLE)
    frames = np.array(chain.frames(q))
    point_local = np.array([*local, 1.0])
    point = (frames[-1] @ point_local)[:3]
    eps = 1e-5
    expected = np.empty(7)
    for i in range(7):
        qp, qm = np.array(q), np.array(q)
        qp[i] += eps
        qm[i] -= eps
        tp, tm = chain.tool_pose(qp), chain.tool_pose(qm)
        dp = (tp @ point_local)[:3] - (tm @ point_local)[:3]
        dphi = _rotation_increment(tp[:3, :3], tm[:3, :3])
        expected[i] = (np.dot(force, dp) + np.dot(moment, dphi)) / (2 * eps)
    tau = joint_torques(frames, force, moment, point)
    np.testing.assert_allclose(tau, expected, atol=1e-5, rtol=1e-9)
    jac = geometric_jacobian(frames, point)
    np.testing.assert_allclose(jac.T @ np.concatenate((force, moment)), tau, atol=1e-9)


def test_arm_pose_is_the_chain_at_the_drives_angles(table: np.ndarray) -> None:
    q = [0.1, -0.2, 0.5, -1.0, 0.4, 0.3, -0.7]
    drives = [FakeDrive(a) for a in q]
    arm = ArmPlant.from_table(table, drives)
    state = arm.update()
    np.testing.assert_array_equal(state.tool_pose, DHChain.from_table(table).tool_pose(q))
    drives[3].joint_angle = -0.9  # the plant reads the drives again at each update
    assert not np.array_equal(arm.update().tool_pose, state.tool_pose)
    callable_arm = ArmPlant.from_table(table, lambda: q)
    np.testing.assert_array_equal(callable_arm.update().tool_pose, state.tool_pose)


def test_arm_refuses_a_wrong_joint_count(table: np.ndarray) -> None:
    with pytest.raises(ValueError, match="6 joints"):
        ArmPlant.from_table(table, [FakeDrive(0.0)] * 6)


def test_world_loads_the_joints_and_feeds_the_sensor(table: np.ndarray) -> None:
    """A cable pull shows up as joint load (Jᵀ·w) and as the sensor's Fz; a drive is only
    told when its torque changes."""
    q0 = [math.radians(a) for a in (0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0)]
    drives = [FakeDrive(a) for a in q0]
    arm = ArmPlant.from_table(table, drives)
    params = adapter_below_tool(DockingParameters(), arm.update().tool_pose, 0.2)
    sensor = WrenchRecorder()
    world = DockingWorld(arm, DockingEnvironment(params), sensor)
    first = world.step(0)
    assert first.captured and first.cable_tension == 0.0
    # Taut but unstretched: only round-off of the aligned compliance springs (1e-13 N·m).
    assert all(len(d.loads) == 1 and abs(d.loads[0]) < 1e-9 for d in drives)
    sample = world.step(5_000_000)
    assert sample.cable_tension == pytest.approx(params.cable_stiffness * 0.004 * 5.0, rel=1e-9)
    assert sensor.wrenches[-1] == sample.wrench_sensor
    assert sensor.wrenches[-1][2] == pytest.approx(sample.cable_tension)
    expected = joint_torques(
        arm.state.frames, sample.force_base, sample.moment_base, sample.contact_point
    )
    np.testing.assert_array_equal(arm.torques, expected)
    assert [d.loads[-1] for d in drives] == pytest.approx(list(expected))
    # The pull is along the vertical through the wrist: the elbow and shoulder pitch feel
    # it (lever ≈ horizontal distance to their axes), the vertical-axis roll joint does not.
    assert abs(expected[3]) > 100.0 and abs(expected[0]) < 1e-6
    count = [len(d.loads) for d in drives]
    world.step(5_000_000)  # same time, same pose: same torques, nothing sent
    assert [len(d.loads) for d in drives] == count
