"""The control-side blocks wired as the run loop will wire them, against a tiny plant.

Not the emulator (that is hil/): a 7-joint arm whose joints reach each set-point `delay`
later, the Fig. 8 cable along the tool z axis plus a steady 20 N sideways pull, and a
sensor that adds a zero drift, applies T(L) and counts samples. It checks that the
interfaces compose: one docking from boot to done, the force plateau B·v, the lever-arm
moment removed, the sensor's mounting and reading sign undone, no safety trip, no joint
step over its limit.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import load_config
from controller.control.frames import pose_offset
from controller.control.ft_processing import (
    FtCalibration,
    FtProcessor,
    lever_arm_length,
    lever_arm_matrix,
)
from controller.control.laws import make_law
from controller.control.safety import SafetyInputs, SafetySupervisor
from controller.control.sequence import DockingSequence, SequenceInputs, State
from controller.control.trajectory import CartesianToJoint, JointApproach
from controller.kinematics.fk import forward_kinematics

CONFIG = load_config()
T = CONFIG.period
DELAY = round(CONFIG.delays.communication / T)
DRIFT = np.array([4.0, -3.0, 8.0, 0.4, -0.3, 0.2])
PULL_START = 8.0  # s: the plant starts the cable pull-in then
K_CABLE = 1.0e4
K_SEAT = 1.0e4
LATERAL = 20.0  # N along tool x
SENSOR_AXES = np.diag([1.0, -1.0, -1.0])  # R_TS of the bench's mounting


def test_one_docking_from_boot_to_done() -> None:
    arm, docking = CONFIG.arm, CONFIG.docking
    goal = np.array(docking.pre_dock_joints)
    adapter = forward_kinematics(arm, goal)  # the plant's capture frame
    q_start = goal + np.radians([2.0, 0.0, -1.5, 1.0, 0.0, 0.5, -1.0])

    law = make_law(CONFIG, "paper")
    ft = FtProcessor.from_config(CONFIG.ft, FtCalibration.from_device(2, 3, 10_000, 10_000))
    sequence = DockingSequence(docking)
    safety = SafetySupervisor.from_config(CONFIG)
    converter = CartesianToJoint.from_config(CONFIG)
    rate = np.asarray(CONFIG.limits.joint_rate) * docking.approach_rate_scale
    approach = JointApproach(q_start, goal, rate, T)

    setpoints = [q_start.copy()]
    forces, reference, latched = [], None, False
    sequence.start(0, 0.0)
    for n in range(1, round(120 / T)):
        t = n * T
        # --- plant and sensor
        q_actual = setpoints[max(0, len(setpoints) - 1 - DELAY)]
        tool = forward_kinematics(arm, q_actual)
        travel = pose_offset(adapter, tool)[2]
        # The reel pulls on past the seat until the latch (at the seat face); from then the
        # cable is slack and the latched seat is a two-sided spring (docs/plant.md).
        latched = latched or travel >= docking.seat_travel
        pull = max(0.0, docking.tighten_speed * (t - PULL_START))
        contact = np.zeros(6)
        contact[2] = (-K_SEAT * (travel - docking.seat_travel) if latched
                      else K_CABLE * max(0.0, pull - travel))
        contact[0] = LATERAL if t > PULL_START else 0.0
        length = docking.lever_arm_initial - min(max(travel, 0.0), docking.seat_travel)
        # The bench's sensor: axes Rx(π) from the tool's, reading minus the environment's
        # wrench (docs/plant.md), moved to the sensor origin by T(L).
        in_sensor = -np.concatenate([SENSOR_AXES.T @ contact[:3], SENSOR_AXES.T @ contact[3:]])
        sensed = lever_arm_matrix(length) @ in_sensor + DRIFT
        # --- controller
        estimate = lever_arm_length(
            t,
            sequence.tighten_start,
            docking.lever_arm_initial,
            docking.tighten_speed,
            docking.seat_travel,
        )
        reading = ft.process(np.rint(sensed * 10_000), 0, n, estimate)  # counter = n
        out = sequence.step(
            SequenceInputs(
                cycle=n,
                t=t,
                boot_complete=n >= 3,
                approach_done=approach.arrived(q_actual, docking.approach_tolerance),
                bias_ready=ft.bias.ready,
                contact_force_z=float(reading.wrench[2]),
                measured_pose=tool,
            )
        )
        if out.start_bias_capture:
            ft.start_bias_capture()
        previous = setpoints[-1]
        ik_failure = None
        if out.state is State.APPROACH:
            setpoint = approach.step()
        elif out.impedance_active:
            if reference is None:
                reference = forward_kinematics(arm, previous)
                law.reset()
            command = law.step(t, reading.wrench, reference, out.events)
            joint = converter.solve(command.pose, previous)
            ik_failure = None if not joint.safe_stop else joint.reason
            setpoint = previous if joint.safe_stop else joint.q
        else:
            setpoint = previous
        trips = safety.check(
            SafetyInputs(
                cycle=n,
                contact_wrench=reading.wrench,
                ft_quality=reading.quality,
                ik_failure=ik_failure,
                commanded_step=setpoint - previous,
                sync_age=0.0,
                heartbeat_age={1: 0.0, 2: 0.0, 20: 0.0},
            )
        )
        if trips:
            sequence.abort(n, t, trips[0].detail)
        setpoints.append(np.array(setpoint))
        forces.append((t, float(reading.wrench[2]), float(reading.wrench[4])))
        if sequence.finished:
            break

    assert sequence.state is State.DONE, sequence.abort_reason
    assert not safety.tripped
    targets = [tr.target for tr in sequence.log]
    assert targets == [
        State.BOOT,
        State.READY,
        State.APPROACH,
        State.CAPTURE,
        State.TIGHTEN,
        State.LATCHED,
        State.DONE,
    ]
    history = np.array(forces)
    t, fz, my = history.T
    plateau = fz[(t > PULL_START + 40) & (t < PULL_START + 49)]
    assert plateau == pytest.approx(320.0, abs=2.0)  # B·v, through counts, bias and T(L)
    # The lever arm's moment L·Fx (8–14 N·m here) is removed; what is left is the error of
    # the time-based L estimate (the arm lags the pull-in by F/k ≈ 32 mm: ≤ 0.7 N·m).
    assert np.max(np.abs(my[t > PULL_START + 5])) < 1.0
    steps = np.abs(np.diff(np.array(setpoints), axis=0))
    assert np.all(steps <= np.asarray(CONFIG.limits.joint_step) * (1 + 1e-9))
