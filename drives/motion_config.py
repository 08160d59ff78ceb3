"""The CiA 402 objects the motion layer reads, and the events it reports.

Units are the drive's user units, which for the emulated Elmo are encoder counts (factor
group = 1, see `drives.servo.FactorGroup`): positions in counts, velocities in counts/s,
accelerations in counts/s², torques in per mille of the rated torque, times in ms where
the object says ms. The wiring copies OD writes here with `MotionController.write`
(generic: `MotionConfig.OD` maps (index, sub) to a field name); the generators read the
fields when they need them (a PP profile when its set-point starts, CSP at each SYNC).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

__all__ = [
    "EMCY",
    "FOLLOWING_ERROR",
    "HOMING_ERROR",
    "IP_OVERFLOW",
    "IP_UNDERFLOW",
    "MODE_APPLIED",
    "MOTOR_STUCK",
    "OVER_TEMPERATURE",
    "OVER_TEMPERATURE_CLEARED",
    "POSITION_LIMIT",
    "STOP_COMPLETE",
    "MotionConfig",
    "MotionEvent",
]

FOLLOWING_ERROR = "following_error"
"""|0x60F4| > 0x6065 for 0x6066 ms in a position mode; value = error in counts."""
POSITION_LIMIT = "position_limit"
"""Actual position beyond 0x607D by more than 0x6065; value = position actual."""
IP_UNDERFLOW = "ip_underflow"
"""A SYNC found the IP buffer empty while IP was active (once per empty spell)."""
IP_OVERFLOW = "ip_overflow"
"""A record was pushed into a full IP buffer and dropped; value = the record's position."""
OVER_TEMPERATURE = "over_temperature"
"""Drive temperature reached the threshold; value = temperature in 0.1 °C."""
OVER_TEMPERATURE_CLEARED = "over_temperature_cleared"
"""Temperature fell below threshold − hysteresis: the fault condition is gone."""
STOP_COMPLETE = "stop_complete"
"""A stop required by the state machine reached standstill: call ``stop_complete()``."""
MODE_APPLIED = "mode_applied"
"""0x6061 changed; value = the new mode of operation display."""
HOMING_ERROR = "homing_error"
"""Homing failed (unsupported method, no switch, following error); value = method."""
MOTOR_STUCK = "motor_stuck"
"""|current| ≥ 0x2F06 with |velocity| < 0x2F07 for 0x2F08 ms; value = current in ‰."""

EMCY: dict[str, tuple[int, int]] = {
    FOLLOWING_ERROR: (0x8611, 0x00),
    POSITION_LIMIT: (0x8680, 0x00),
    IP_UNDERFLOW: (0xFF02, 0x8A),
    IP_OVERFLOW: (0xFF02, 0xBA),
    OVER_TEMPERATURE: (0x4310, 0x00),
    MOTOR_STUCK: (0x7121, 0x00),
}
"""Event → (EMCY error code, Elmo error code byte 3) per SPEC §5; other events send none."""


class MotionEvent(NamedTuple):
    """Something the wiring must act on (EMCY, state machine fault, stop_complete)."""

    name: str
    t_us: int
    value: int = 0


@dataclass(slots=True)
class MotionConfig:
    """Values of the motion objects, in user units (counts); defaults are the drive's."""

    target_position: int = 0  # 0x607A
    target_velocity: int = 0  # 0x60FF, counts/s
    target_torque: int = 0  # 0x6071, ‰ of rated torque
    max_torque: int = 2000  # 0x6072, ‰
    torque_slope: int = 10_000  # 0x6087, ‰/s
    profile_velocity: int = 409_600  # 0x6081 (100 motor rev/s = 2.25 °/s at the joint)
    max_profile_velocity: int = 819_200  # 0x607F (12000 rpm)
    profile_acceleration: int = 819_200  # 0x6083, counts/s²
    profile_deceleration: int = 819_200  # 0x6084, also the slow-down ramp
    quick_stop_deceleration: int = 4_096_000  # 0x6085
    position_window: int = 400  # 0x6067, counts
    position_window_time: int = 10  # 0x6068, ms
    velocity_window: int = 4096  # 0x606D, counts/s
    velocity_window_time: int = 10  # 0x606E, ms
    velocity_threshold: int = 4096  # 0x606F, counts/s: standstill below it
    velocity_threshold_time: int = 10  # 0x6070, ms
    following_error_window: int = 40_960  # 0x6065, counts (10 motor revs = 0.225° joint)
    following_error_timeout: int = 20  # 0x6066, ms
    min_position_limit: int = -900_000_000  # 0x607D:1
    max_position_limit: int = 900_000_000  # 0x607D:2
    home_offset: int = 0  # 0x607C
    homing_method: int = 35  # 0x6098
    homing_speed_switch: int = 204_800  # 0x6099:1, search for the switch
    homing_speed_zero: int = 20_480  # 0x6099:2, final approach to the edge
    homing_acceleration: int = 819_200  # 0x609A
    ip_sub_mode: int = 0  # 0x60C0: 0 linear, -1 cubic (PVT)
    ip_period_value: int = 50  # 0x60C2:1
    ip_period_index: int = -3  # 0x60C2:2, 10^index s (-3 = ms)
    halt_option: int = 1  # 0x605D: 1 slow-down ramp, 2 quick stop, 3 current, 4 voltage
    temperature_warning: int = 75  # 0x2F02, °C: `MotionController.warning` (bit 7) at/above
    motor_stuck_current: int = 900  # 0x2F06, ‰ of the rated current
    motor_stuck_velocity: int = 6554  # 0x2F07, counts/s
    motor_stuck_time: int = 500  # 0x2F08, ms (0 = detection off)

    OD: ClassVar[dict[tuple[int, int], str]] = {
        (0x607A, 0): "target_position",
        (0x60FF, 0): "target_velocity",
        (0x6071, 0): "target_torque",
        (0x6072, 0): "max_torque",
        (0x6087, 0): "torque_slope",
        (0x6081, 0): "profile_velocity",
        (0x607F, 0): "max_profile_velocity",
        (0x6083, 0): "profile_acceleration",
        (0x6084, 0): "profile_deceleration",
        (0x6085, 0): "quick_stop_deceleration",
        (0x6067, 0): "position_window",
        (0x6068, 0): "position_window_time",
        (0x606D, 0): "velocity_window",
        (0x606E, 0): "velocity_window_time",
        (0x606F, 0): "velocity_threshold",
        (0x6070, 0): "velocity_threshold_time",
        (0x6065, 0): "following_error_window",
        (0x6066, 0): "following_error_timeout",
        (0x607D, 1): "min_position_limit",
        (0x607D, 2): "max_position_limit",
        (0x607C, 0): "home_offset",
        (0x6098, 0): "homing_method",
        (0x6099, 1): "homing_speed_switch",
        (0x6099, 2): "homing_speed_zero",
        (0x609A, 0): "homing_acceleration",
        (0x60C0, 0): "ip_sub_mode",
        (0x60C2, 1): "ip_period_value",
        (0x60C2, 2): "ip_period_index",
        (0x605D, 0): "halt_option",
        (0x2F02, 0): "temperature_warning",
        (0x2F06, 0): "motor_stuck_current",
        (0x2F07, 0): "motor_stuck_velocity",
        (0x2F08, 0): "motor_stuck_time",
    }
    """(index, sub) → field, for the wiring's generic SDO/RPDO forwarding."""

    @property
    def ip_period_us(self) -> int:
        """0x60C2 as µs (value · 10^index s); 0 when unset."""
        exponent = self.ip_period_index + 6
        if exponent >= 0:
            return self.ip_period_value * 10**exponent
        return round(self.ip_period_value / 10 ** (-exponent))
