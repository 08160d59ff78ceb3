"""The joint's holding brake (drives/brake.py): timing, stick/slip, and what the drive does
around it (docs/devices.md "Holding brake")."""

from __future__ import annotations

import math

import pytest
from drive_rig import ManualDriveRig, emcys
from hypothesis import given
from hypothesis import strategies as st

from drives.brake import BrakeParameters, HoldingBrake, coulomb_coast
from drives.cia402 import State
from drives.servo import ServoAxis, ServoParameters

ENGAGE_MS, RELEASE_MS, HOLD_NM = 40, 80, 4000.0  # the EDS defaults (docs/devices.md)


@pytest.fixture
def rig() -> ManualDriveRig:
    r = ManualDriveRig()
    yield r
    r.close()


# ---------------------------------------------------------------------- the brake alone


def test_a_brake_changes_after_its_delays_and_a_newer_command_cancels() -> None:
    b = HoldingBrake(BrakeParameters(engage_us=40_000, release_us=80_000))
    assert b.holding  # a new drive: power stage off, brake closed
    b.release(1_000)
    assert b.holding and not b.update(80_999) and b.holding
    assert b.update(81_000) and not b.holding
    b.engage(100_000)
    assert not b.update(139_999) and not b.holding
    b.release(120_000)  # powered again before it closed: it never held
    assert not b.update(200_000) and not b.holding and not b.changing
    b.engage(300_000)
    assert b.update(340_000) and b.holding


@given(
    w=st.floats(-50.0, 50.0), tau=st.floats(-10.0, 10.0), friction=st.floats(0.0, 10.0),
    h=st.floats(1e-4, 0.05),
)
def test_coulomb_slip_never_adds_energy_and_a_held_joint_stays_held(
    w: float, tau: float, friction: float, h: float
) -> None:
    """Kinetic energy after a step ≤ before + the work of the external torque (β = 0, J = 1):
    the brake only takes energy out. A joint at rest under |τ| ≤ friction does not move."""
    dth, w1 = coulomb_coast(w, tau, friction, 1.0, h, 0.5 * h * h, 1.0)
    assert 0.5 * w1 * w1 <= 0.5 * w * w + tau * dth + 1e-9 * (1.0 + w * w)
    if abs(tau) <= friction:
        assert w1 == 0.0 or (w1 > 0) == (w > 0)  # never reversed by the friction
        if w == 0.0:
            assert (dth, w1) == (0.0, 0.0)


def test_an_unpowered_braked_servo_sticks_below_and_slips_above_the_holding_torque() -> None:
    p = ServoParameters()
    axis = ServoAxis(p)
    axis.braked = True
    axis.set_brake_torque(HOLD_NM)
    axis.set_load_torque(0.9 * HOLD_NM)
    axis.step(1_000_000)
    assert axis.joint_angle == 0.0 and axis.joint_velocity == 0.0
    axis.set_load_torque(HOLD_NM + 1000.0)  # 1 kN·m net against the viscous friction b
    axis.step(2_000_000)
    j_joint, b_joint = p.inertia * p.gear_ratio**2, p.viscous_friction * p.gear_ratio**2
    expected = 1000.0 / b_joint * -math.expm1(-b_joint / j_joint * 1.0)
    assert axis.joint_velocity == pytest.approx(expected, rel=1e-6)
    axis.set_load_torque(0.5 * HOLD_NM)  # decelerates at 500 N·m / J and stays stopped
    axis.step(4_000_000)
    stopped = axis.joint_angle
    assert axis.joint_velocity == 0.0
    axis.step(6_000_000)
    assert axis.joint_angle == stopped


# ---------------------------------------------------------------------- the drive


def test_brake_objects_have_their_documented_defaults(rig: ManualDriveRig) -> None:
    assert (rig.read(0x2F10), rig.read(0x2F11), rig.read(0x2F12)) == (
        ENGAGE_MS, RELEASE_MS, HOLD_NM)
    rig.write(0x2F12, 0, 1500)
    assert rig.node.servo.brake_torque == pytest.approx(1500.0)


def test_switched_off_the_loop_holds_until_the_brake_holds_then_the_joint_is_held(
    rig: ManualDriveRig,
) -> None:
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.syncs(2)
    rig.node.set_load_torque(2500.0)  # under the holding torque, within the drive's peak
    rig.syncs(5)
    before = len(rig.sent)
    rig.write(0x6040, 0, 0x00)  # disable voltage: transition 9 at once
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    assert rig.read(0x6041) & 0x4F == 0x40  # the statusword shows the new state at once
    rig.syncs(ENGAGE_MS // 10 - 1)
    assert rig.node.servo.powered and not rig.node.servo.braked  # still holding under power
    rig.syncs(2)
    assert not rig.node.servo.powered and rig.node.servo.braked
    held = rig.node.joint_angle
    rig.syncs(100)
    assert rig.node.joint_angle == held
    assert emcys(rig.sent[before:]) == []  # a disable is no error


def test_a_fault_that_cuts_the_power_stage_lets_the_joint_coast_until_the_brake_holds(
    rig: ManualDriveRig,
) -> None:
    rig.enable()
    rig.syncs(2)
    rig.node.set_load_torque(3000.0)
    rig.node.inject_fault("over_current")
    start = rig.node.joint_angle
    rig.syncs(ENGAGE_MS // 10)
    coasted = rig.node.joint_angle - start
    j_joint = rig.node.servo.params.inertia * rig.node.servo.params.gear_ratio**2
    t = ENGAGE_MS * 1e-3
    assert coasted == pytest.approx(0.5 * 3000.0 / j_joint * t * t, rel=0.15)
    rig.syncs(50)
    assert rig.node.servo.braked and rig.node.joint_velocity == 0.0


def test_enabled_the_mode_starts_once_the_brake_has_opened(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 1)  # profile position
    rig.write(0x607A, 0, 40_960)
    for cw in (0x06, 0x0F, 0x1F, 0x0F):  # enable and start a move at once
        rig.write(0x6040, 0, cw)
    assert rig.node.cia402_state is State.OPERATION_ENABLED
    start = rig.read(0x6064)
    rig.syncs(RELEASE_MS // 10 - 1)
    assert rig.read(0x6064) == start and rig.node.servo.braked  # held while it opens
    assert not rig.read(0x6041) & (1 << 12)  # no set-point taken yet
    rig.syncs(60)
    assert not rig.node.servo.braked
    assert rig.read(0x6064) == pytest.approx(40_960, abs=400)  # the move ran afterwards


def test_power_loss_cuts_the_power_stage_and_the_brake_engages_after_its_delay(
    rig: ManualDriveRig,
) -> None:
    rig.enable()
    rig.syncs(2)
    rig.node.set_load_torque(HOLD_NM + 2000.0)  # the loop holds it; the brake could not
    rig.syncs(2)
    rig.node.power_off()
    angle = rig.node.joint_angle
    rig.advance(500_000)
    rig.node.set_load_torque(HOLD_NM + 2000.0)  # the plant's next update moves the physics
    assert rig.node.joint_angle > angle  # slipping: 2 kN·m over the holding torque
    assert rig.node.servo.braked
    assert math.isfinite(rig.node.joint_velocity)
