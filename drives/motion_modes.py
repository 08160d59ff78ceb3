"""Mode generators of CiA 402: each turns its objects into the servo demand, sub-step by sub-step.

A generator is driven by the `MotionController` (drives/motion.py), which owns the servo,
the supervision and the power/stop logic; a generator only knows its mode:

* ``kind`` — what `sample` returns: POSITION (counts), VELOCITY (counts/s), TORQUE (‰).
* ``enter(t, p, v, resume)`` — the mode starts running from the demand state (p counts,
  v counts/s); ``resume`` is True after a halt (PP re-plans to its target).
* ``leave()`` — the mode stops running (disabled, mode changed).
* ``sample(t)`` — the demand at sub-step end ``t`` (µs); called in time order.
* ``after(t)`` — supervision after the servo reached ``t`` (window timers).
* ``on_controlword(t, cw, rising, falling)`` — controlword changed (bits 4–6, 9).
* ``on_sync(t)`` — a SYNC at ``t``.
* ``bits(halted, standstill)`` — statusword bits 10, 12, 13 as a tuple of bools.

Times are bench µs (ints, fractional only where a PP move follows another), positions in
counts, velocities counts/s, accelerations counts/s², torques ‰ of rated torque.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

from .motion_config import HOMING_ERROR, IP_OVERFLOW, IP_UNDERFLOW
from .motion_profile import Profile, plan_phases, ramp_velocity
from .servo import POSITION, TORQUE, VELOCITY

if TYPE_CHECKING:
    from .motion import MotionController

__all__ = [
    "COAST",
    "CURRENT_LIMIT",
    "QUICK_STOP_RAMP",
    "SLOW_DOWN_RAMP",
    "VOLTAGE_LIMIT",
    "CyclicPosition",
    "CyclicTorque",
    "CyclicVelocity",
    "Hold",
    "Homing",
    "InterpolatedPosition",
    "Mode",
    "ProfilePosition",
    "ProfileTorque",
    "ProfileVelocity",
    "StopRamp",
]

CW_NEW_SETPOINT = 1 << 4  # PP new set-point, HM start, IP enable
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_RELATIVE = 1 << 6

# stop kinds: the numbers of the CiA 402 option codes (and of drives.cia402.StopKind)
COAST, SLOW_DOWN_RAMP, QUICK_STOP_RAMP, CURRENT_LIMIT, VOLTAGE_LIMIT = 0, 1, 2, 3, 4


def _window_timer(since: int | None, inside: bool, t: int, time_ms: int) -> tuple[int | None, bool]:
    """(new start time, condition held for ``time_ms``) of a "within window for t" check."""
    if not inside:
        return None, False
    if since is None:
        since = t
    return since, t - since >= time_ms * 1000


class Mode:
    """Base: holds the entry position; subclasses override what their mode needs."""

    number = 0
    kind = POSITION
    has_after = False  # `after` does something: the controller skips it otherwise

    def __init__(self, ax: MotionController) -> None:
        self.ax = ax
        self.p = 0.0

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.p = p

    def leave(self) -> None:
        pass

    def sample(self, t: int) -> float:
        return self.p

    def after(self, t: int) -> None:
        pass

    def on_controlword(self, t: int, cw: int, rising: int, falling: int) -> None:
        pass

    def on_sync(self, t: int) -> None:
        pass

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return halted and standstill, False, False

    @property
    def target_clamped(self) -> bool:
        """A target was limited by 0x607D (adds to statusword bit 11)."""
        return False


class Hold(Mode):
    """Hold a position (mode 0 "no mode", quick stop active after standstill)."""


class StopRamp(Mode):
    """Brake from the present demand to rest, then hold: quick stop, halt, mode changes.

    Position modes brake their position demand with a deceleration phase (so the axis
    stops on a well-defined position); velocity and torque modes ramp a velocity demand
    to zero from the demand (PV/CSV) or the actual velocity (PT/CST). CURRENT_LIMIT and
    VOLTAGE_LIMIT demand zero velocity at once: the velocity loop brakes at the current
    limit (there is no DC-link model, so "voltage limit" brakes like "current limit").
    Once the velocity demand is at rest and the axis below 0x606F, a velocity ramp turns
    into a position hold at the actual position.
    """

    def __init__(
        self, ax: MotionController, t: int, stop: int, mode_kind: int, p: float,
        v_demand: float, v_actual: float,
    ) -> None:
        super().__init__(ax)
        cfg = ax.cfg
        self.stop = stop
        self.p = p
        self._prof: Profile | None = None
        self._brake_rate = 0.0
        self.v = 0.0
        if stop in (CURRENT_LIMIT, VOLTAGE_LIMIT):
            self.kind = VELOCITY
            self.v = 0.0
            self._brake_rate = math.inf
            return
        dec = float(max(1, cfg.quick_stop_deceleration if stop == QUICK_STOP_RAMP
                        else cfg.profile_deceleration))
        if mode_kind == POSITION:
            self.kind = POSITION
            if v_demand != 0.0:
                duration = abs(v_demand) / dec
                self._prof = Profile(t, p, v_demand, [(duration, -math.copysign(dec, v_demand))])
                self.p = self._prof.p_end
        else:
            self.kind = VELOCITY
            self.v = v_demand if mode_kind == VELOCITY else v_actual
            self._brake_rate = dec

    def finished(self, t: int) -> bool:
        """The demand is at rest."""
        if self.kind == POSITION:
            return self._prof is None or self._prof.done(t)
        return self.v == 0.0

    def hold_here(self, p: float) -> None:
        """Turn a finished velocity ramp into a position hold at ``p``."""
        self.kind = POSITION
        self._prof = None
        self.p = p

    def sample(self, t: int) -> float:
        if self.kind == POSITION:
            prof = self._prof
            return self.p if prof is None else prof.position(t)
        v = self.v
        if v != 0.0:
            step = self._brake_rate * self.ax.dt_s
            v = 0.0 if abs(v) <= step else v - math.copysign(step, v)
            self.v = v
        return v


# ---- profile position (1) -------------------------------------------------------------------


class ProfilePosition(Mode):
    """Profile position mode: trapezoid moves on the controlword bit 4 handshake.

    * Rising edge of bit 4 takes 0x607A (relative to the last target when bit 6 is set —
      0x60F2 default) clamped to 0x607D. With no move in progress, or bit 5 "change
      immediately", the move starts at once from the present demand position and velocity.
      Otherwise the set-point is buffered (one) and starts when the move ends (the axis
      stops at each target: bit 9 "change on set-point" is not supported).
    * Bit 12 set-point acknowledge: set when a set-point is taken; cleared when bit 4 is 0
      and the buffer is empty. An edge while the buffer is full is ignored (bit 12 is 1).
    * Bit 10 target reached: the move is over and |target − actual| ≤ 0x6067 for 0x6068
      ms; with halt: standstill. Bit 13: following error.
    * Profile values (0x6081 capped by 0x607F and 0x6080, 0x6083, 0x6084) are read when
      a move starts; halt brakes with 0x6084 and, released, the move resumes to the target.
    """

    number = 1
    kind = POSITION
    has_after = True

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.target = 0.0
        self.prof: Profile | None = None
        self.moving = False
        self.queue: tuple[float, bool] | None = None
        self.ack = False
        self.clamped = False
        self.reached = False
        self._since: int | None = None

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        if resume and self.moving:
            self._plan(t, p, v)
            return
        self.queue = None
        if v != 0.0:  # taken over while moving: brake onto the natural stopping point
            dec = float(max(1, self.ax.cfg.profile_deceleration))
            self.target = p + v * abs(v) / (2.0 * dec)
            self._plan(t, p, v)
            return
        self.p = self.target = p
        self.prof = None
        self.moving = False
        self.ack = bool(self.ax.controlword & CW_NEW_SETPOINT) and self.ack
        self.reached = False
        self._since = None

    def leave(self) -> None:
        self.prof = None
        self.moving = False
        self.queue = None
        self.ack = False
        self.reached = False

    def _plan(self, t: float, p: float, v: float) -> None:
        cfg = self.ax.cfg
        vmax = float(max(1, min(cfg.profile_velocity, cfg.max_profile_velocity)))
        vmax = min(vmax, self.ax.servo.max_speed)
        phases = plan_phases(self.target - p, v, vmax, float(max(1, cfg.profile_acceleration)),
                             float(max(1, cfg.profile_deceleration)))
        self.prof = Profile(t, p, v, phases, p_end=self.target)
        self.moving = True
        self.reached = False
        self._since = None

    def on_controlword(self, t: int, cw: int, rising: int, falling: int) -> None:
        if rising & CW_NEW_SETPOINT:
            busy = self.moving
            if busy and not cw & CW_CHANGE_IMMEDIATELY and self.queue is not None:
                return  # buffer full: ignored, bit 12 stays set
            base = self.queue[0] if (busy and self.queue is not None) else self.target
            raw = float(self.ax.cfg.target_position)
            target, clamped = self.ax.limits.clamp(base + raw if cw & CW_RELATIVE else raw)
            self.ack = True
            if busy and not cw & CW_CHANGE_IMMEDIATELY:
                self.queue = (target, clamped)
            else:
                self.queue = None
                self.target, self.clamped = target, clamped
                self._plan(t, self.ax.p_demand, self.ax.v_demand)
        elif falling & CW_NEW_SETPOINT and self.queue is None:
            self.ack = False

    def sample(self, t: int) -> float:
        prof = self.prof
        if prof is None:
            return self.target
        if t >= prof.t_end_us:
            if self.queue is not None:
                (self.target, self.clamped), self.queue = self.queue, None
                if not self.ax.controlword & CW_NEW_SETPOINT:
                    self.ack = False
                self._plan(prof.t_end_us, prof.p_end, 0.0)
                return self.prof.position(t)  # type: ignore[union-attr]
            self.moving = False
            return self.target
        return prof.position(t)

    def after(self, t: int) -> None:
        if self.moving:
            return
        cfg = self.ax.cfg
        inside = abs(self.target - self.ax.servo.position_actual) <= cfg.position_window
        self._since, self.reached = _window_timer(self._since, inside, t, cfg.position_window_time)

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        reached = standstill if halted else self.reached
        return reached, self.ack, self.ax.fe.fault

    @property
    def target_clamped(self) -> bool:
        return self.clamped


# ---- profile velocity (3) / profile torque (4) ----------------------------------------------


class ProfileVelocity(Mode):
    """Profile velocity mode: ramp to 0x60FF (capped by 0x607F/0x6080) with 0x6083/0x6084.

    Bit 10: |0x60FF − actual| ≤ 0x606D for 0x606E ms (with halt: standstill).
    Bit 12 "speed = 0": |actual| ≤ 0x606F for 0x6070 ms. Bit 13 (max slippage): never.
    """

    number = 3
    kind = VELOCITY
    has_after = True

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.v = 0.0
        self.reached = False
        self.zero = False
        self._since_reached: int | None = None
        self._since_zero: int | None = None

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.v = v
        self._since_reached = self._since_zero = None
        self.reached = self.zero = False

    def _target(self) -> float:
        cfg = self.ax.cfg
        vmax = min(float(cfg.max_profile_velocity), self.ax.servo.max_speed)
        return max(-vmax, min(vmax, float(cfg.target_velocity)))

    def sample(self, t: int) -> float:
        cfg = self.ax.cfg
        self.v = ramp_velocity(self.v, self._target(), float(max(1, cfg.profile_acceleration)),
                               float(max(1, cfg.profile_deceleration)), self.ax.dt_s)
        return self.v

    def after(self, t: int) -> None:
        cfg = self.ax.cfg
        actual = self.ax.servo.velocity
        self._since_reached, self.reached = _window_timer(
            self._since_reached, abs(self._target() - actual) <= cfg.velocity_window, t,
            cfg.velocity_window_time)
        self._since_zero, self.zero = _window_timer(
            self._since_zero, abs(actual) <= cfg.velocity_threshold, t,
            cfg.velocity_threshold_time)

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return (standstill if halted else self.reached), self.zero, False


class ProfileTorque(Mode):
    """Profile torque mode: 0x6071 (capped by 0x6072) reached along the slope 0x6087 ‰/s.

    Bit 10: the torque demand equals the target. No speed limit in torque modes.
    """

    number = 4
    kind = TORQUE

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.torque = 0.0

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.torque = 0.0

    def _target(self) -> float:
        cfg = self.ax.cfg
        return float(max(-cfg.max_torque, min(cfg.max_torque, cfg.target_torque)))

    def sample(self, t: int) -> float:
        target = self._target()
        step = max(1, self.ax.cfg.torque_slope) * self.ax.dt_s
        tq = self.torque
        if abs(target - tq) <= step:
            tq = target
        else:
            tq += math.copysign(step, target - tq)
        self.torque = tq
        return tq

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return (standstill if halted else self.torque == self._target()), False, False


# ---- homing (6) -----------------------------------------------------------------------------

_IDLE, _SEARCH, _FINAL, _STOPPING, _DONE, _ERROR, _INTERRUPTED = range(7)

# method → (switch active above its position, final approach direction, final enters active)
_SWITCH_METHODS: dict[int, tuple[bool, float, bool]] = {
    19: (True, -1.0, False),  # positive switch: leave it moving negative
    20: (True, 1.0, True),  # positive switch: reach it moving positive
    21: (False, 1.0, False),  # negative switch: leave it moving positive
    22: (False, -1.0, True),  # negative switch: reach it moving negative
}


class Homing(Mode):
    """Homing mode: methods 35/37 (here is home) and 19–22 (home switch edge).

    Start on the rising edge of bit 4; bit 4 falling or halt interrupts. When homed,
    0x6064 reads 0x607C at the home position (the difference between the machine home
    and the application zero is the home offset).

    * 35 and 37 (CiA 402 numbering; 35 is the old number of 37): the present actual
      position becomes home at once.
    * 19–22: a simulated home switch at raw position ``MotionController.home_switch``
      (counts of the physical encoder, independent of homing), active above it for 19/20
      (positive switch) and below it for 21/22 (negative switch). The final approach runs
      at 0x6099:2 in the method's direction (19: negative, leaving the switch; 20:
      positive, reaching it; 21/22 mirrored); if the axis starts on the wrong side it
      first searches at 0x6099:1 the other way. The switch edge is captured exactly (as
      an input capture would), then the axis brakes with 0x609A and stays where it stops.
    * Ramps use 0x609A. Homing error (bit 13) on an unsupported method, a switch method
      without a switch, or a following error.

    Bits (13, 12, 10): in progress 0 0 0, interrupted / not started 0 0 1, homed but
    still braking 0 1 0, done 0 1 1, error 1 0 (standstill).
    """

    number = 6
    kind = POSITION
    has_after = True

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.state = _IDLE
        self.v = 0.0
        self.v_target = 0.0
        self.attained = False
        self._method: tuple[bool, float, bool] | None = None
        self._start_state = False

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.p = p
        self.v = 0.0
        self.v_target = 0.0
        if self.state not in (_DONE, _ERROR):
            self.state = _INTERRUPTED if resume and self.state != _IDLE else _IDLE
        if self.state != _DONE:
            self.attained = False

    def leave(self) -> None:
        if self.state in (_SEARCH, _FINAL, _STOPPING):
            self.state = _INTERRUPTED
            self.attained = False

    def _switch(self) -> bool:
        return self.ax.home_switch_active

    def on_controlword(self, t: int, cw: int, rising: int, falling: int) -> None:
        if rising & CW_NEW_SETPOINT:
            self._start(t)
        elif falling & CW_NEW_SETPOINT and self.state in (_SEARCH, _FINAL):
            self.state = _INTERRUPTED
            self.v_target = 0.0

    def _start(self, t: int) -> None:
        ax = self.ax
        method = ax.cfg.homing_method
        self.attained = False
        self.p = ax.p_demand
        self.v = 0.0
        if method in (35, 37):
            self._set_home_here(ax.servo.position)
            self.state = _DONE
            self.attained = True
            return
        spec = _SWITCH_METHODS.get(method)
        if spec is None or ax.home_switch is None:
            self._fail(t)
            return
        self._method = spec
        ax.home_switch_active_above = spec[0]
        final_dir, enters = spec[1], spec[2]
        self._start_state = not enters  # switch state the final approach starts from
        if self._switch() == self._start_state:
            self.state = _FINAL
            self.v_target = final_dir * ax.cfg.homing_speed_zero
        else:
            self.state = _SEARCH
            self.v_target = -final_dir * ax.cfg.homing_speed_switch

    def _fail(self, t: int) -> None:
        self.state = _ERROR
        self.v_target = 0.0
        self.attained = False
        self.ax.emit(HOMING_ERROR, t, self.ax.cfg.homing_method)

    def _set_home_here(self, raw_or_user: float) -> None:
        """Make the given user position read 0x607C; shift every held demand with it."""
        ax = self.ax
        delta = ax.servo.set_position_actual(
            ax.cfg.home_offset + (ax.servo.position_actual - math.floor(raw_or_user + 0.5))
        )
        self.p += delta
        ax.shift_demand(delta)

    def sample(self, t: int) -> float:
        if self.v != self.v_target:
            acc = float(max(1, self.ax.cfg.homing_acceleration))
            v0 = self.v
            self.v = ramp_velocity(v0, self.v_target, acc, acc, self.ax.dt_s)
            self.p += 0.5 * (v0 + self.v) * self.ax.dt_s
        else:
            self.p += self.v * self.ax.dt_s
        return self.p

    def after(self, t: int) -> None:
        state = self.state
        if state in (_SEARCH, _FINAL, _STOPPING) and self.ax.fe.fault:
            self._fail(t)
            return
        if state == _SEARCH:
            if self._switch() == self._start_state:
                assert self._method is not None
                self.state = _FINAL
                self.v_target = self._method[1] * self.ax.cfg.homing_speed_zero
        elif state == _FINAL:
            if self._switch() != self._start_state:
                # capture: the user position of the switch edge becomes the home offset
                ax = self.ax
                edge_user = float(ax.home_switch) + ax.servo.offset  # type: ignore[arg-type]
                self._set_home_here(edge_user)
                self.attained = True
                self.state = _STOPPING
                self.v_target = 0.0
        elif state == _STOPPING and self.v == 0.0:
            self.state = _DONE
        elif state == _INTERRUPTED and self.v_target != 0.0:
            self.v_target = 0.0

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        state = self.state
        if state == _ERROR:
            return standstill, False, True
        if state == _DONE:
            return standstill, True, False
        if state == _STOPPING:
            return False, True, False
        if state in (_IDLE, _INTERRUPTED) or halted:
            return standstill, False, False
        return False, False, False


# ---- interpolated position (7) --------------------------------------------------------------


class InterpolatedPosition(Mode):
    """Interpolated position mode with the CiA 402 FIFO of data records (0x60C1, 0x60C4).

    * `push` adds a record (0x60C1:1 position counts, :2 velocity counts/s) to the FIFO of
      at most 0x60C4:2 records (default 16 = 0x60C4:1); a push into a full buffer drops
      the record and emits "ip_overflow", one event per dropped record. A push while the
      buffer access is disabled (0x60C4:6 = 0) is refused without an event.
    * IP motion is active in operation enabled with controlword bit 4 set (statusword bit
      12). Each SYNC then consumes one record: it becomes the end point, reached one period
      0x60C2 later, of a segment starting at the present demand (one period of delay, as
      the Maestro's queue expects). 0x60C0 = 0: linear; −1: cubic Hermite through
      (position, velocity) at both ends (PVT), the start velocity being the previous
      record's. After the period the demand holds at the end point.
    * A SYNC with an empty buffer while active emits "ip_underflow" once per empty spell
      and holds the demand where it is; records later resume from there.
    * Records pushed while inactive wait in the buffer; bit 4 falling holds the demand.
    * Bit 10 target reached: halted and at standstill, or buffer empty, segment over and
      |demand − actual| ≤ 0x6067. Bit 13 is reserved in IP (a following error is still
      reported as an event).
    """

    number = 7
    kind = POSITION
    MAX_BUFFER = 16  # 0x60C4:1

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.buffer: deque[tuple[float, float]] = deque()
        self.capacity = self.MAX_BUFFER
        """0x60C4:2 actual buffer size (records), 1..16."""
        self.access = True
        """0x60C4:6: True = buffer enabled (1), False = cleared and disabled (0)."""
        self.record_velocity = 0.0
        """0x60C1:2 as last written, used by the next position write."""
        self.active = False
        self._running = False
        self._seg: tuple[float, float, float, float, float, float, bool] | None = None
        self._end_t = 0.0
        self._v_end = 0.0
        self._empty = False

    @property
    def fill(self) -> int:
        """Records waiting in the buffer."""
        return len(self.buffer)

    def push(self, position: float, velocity: float | None = None, t_us: int | None = None) -> bool:
        """Queue one record; False when dropped (full: "ip_overflow") or access disabled."""
        if not self.access:
            return False
        if len(self.buffer) >= self.capacity:
            self.ax.emit(IP_OVERFLOW, self.ax.t_us if t_us is None else t_us, int(position))
            return False
        v = self.record_velocity if velocity is None else velocity
        self.buffer.append((float(position), float(v)))
        return True

    def set_capacity(self, records: int) -> None:
        if not 1 <= records <= self.MAX_BUFFER:
            raise ValueError(f"IP buffer size {records} not in 1..{self.MAX_BUFFER}")
        self.capacity = records
        while len(self.buffer) > records:
            self.buffer.pop()

    def set_access(self, value: int) -> None:
        """0x60C4:6 write: 0 clears the buffer and disables it, 1 enables it."""
        if value == 0:
            self.buffer.clear()
            self.access = False
        elif value == 1:
            self.access = True
        else:
            raise ValueError("0x60C4:6 takes 0 (clear) or 1 (enable)")

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.p = p
        self._seg = None
        self._v_end = 0.0
        self._empty = False
        self._running = True
        self.active = bool(self.ax.controlword & CW_NEW_SETPOINT)

    def leave(self) -> None:
        self._running = False
        self.active = False
        self._seg = None

    def on_controlword(self, t: int, cw: int, rising: int, falling: int) -> None:
        if rising & CW_NEW_SETPOINT:
            self.active = True
            self._empty = False
        elif falling & CW_NEW_SETPOINT:
            self.active = False
            self.p = self.ax.p_demand
            self._seg = None
            self._v_end = 0.0

    def on_sync(self, t: int) -> None:
        if not (self.active and self._running):
            return
        ax = self.ax
        p0 = ax.p_demand
        if self.buffer:
            p1, v1 = self.buffer.popleft()
            period = float(ax.interpolation_period_us)
            cubic = ax.cfg.ip_sub_mode == -1
            self._seg = (float(t), p0, self._v_end, p1, v1, period, cubic)
            self._end_t = t + period
            self._v_end = v1 if cubic else 0.0
            self._empty = False
        else:
            if not self._empty:
                ax.emit(IP_UNDERFLOW, t, 0)
                self._empty = True
            self._seg = None
            self.p = p0
            self._v_end = 0.0

    def sample(self, t: int) -> float:
        seg = self._seg
        if seg is None:
            return self.p
        t0, p0, v0, p1, v1, period, cubic = seg
        if t >= self._end_t:
            return p1
        s = (t - t0) / period
        if not cubic:
            return p0 + (p1 - p0) * s
        T = period * 1e-6
        s2 = s * s
        s3 = s2 * s
        return ((2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * T * v0
                + (3 * s2 - 2 * s3) * p1 + (s3 - s2) * T * v1)

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        if halted:
            return standstill, False, False
        ax = self.ax
        done = (self._seg is None or ax.t_us >= self._end_t) and not self.buffer
        reached = done and abs(ax.p_demand - ax.servo.position_actual) <= ax.cfg.position_window
        return reached, self.active, False


# ---- cyclic synchronous modes (8, 9, 10) ----------------------------------------------------


class CyclicPosition(Mode):
    """CSP: 0x607A is sampled at each SYNC and reached linearly one period later.

    The period is 0x60C2 (the CiA 402 interpolation time period; the measured SYNC
    interval when 0x60C2 is 0). The master's targets are thus followed with one period
    of delay and no steps. Bit 12 "following target" while running and not halted, bit
    13 following error. The drive does not reset 0x607A on entry: the master must write
    the actual position there before switching to CSP, as CiA 402 requires.
    """

    number = 8
    kind = POSITION

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self._seg: tuple[float, float, float, float] | None = None

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.p = p
        self._seg = None

    def on_sync(self, t: int) -> None:
        ax = self.ax
        target, _ = ax.limits.clamp(float(ax.cfg.target_position))
        period = float(ax.interpolation_period_us)
        self._seg = (float(t), ax.p_demand, target, t + period)
        self.p = target

    def sample(self, t: int) -> float:
        seg = self._seg
        if seg is None or t >= seg[3]:
            return self.p
        t0, p0, p1, t1 = seg
        return p0 + (p1 - p0) * (t - t0) / (t1 - t0)

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return halted and standstill, not halted, self.ax.fe.fault


class CyclicVelocity(Mode):
    """CSV: 0x60FF (capped by 0x6080) is applied at each SYNC as a step. Bit 12 following."""

    number = 9
    kind = VELOCITY

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.v = 0.0

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.v = v

    def on_sync(self, t: int) -> None:
        vmax = self.ax.servo.max_speed
        self.v = max(-vmax, min(vmax, float(self.ax.cfg.target_velocity)))

    def sample(self, t: int) -> float:
        return self.v

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return halted and standstill, not halted, False


class CyclicTorque(Mode):
    """CST: 0x6071 (capped by 0x6072) is applied at each SYNC as a step. Bit 12 following."""

    number = 10
    kind = TORQUE

    def __init__(self, ax: MotionController) -> None:
        super().__init__(ax)
        self.torque = 0.0

    def enter(self, t: int, p: float, v: float, resume: bool) -> None:
        self.torque = 0.0

    def on_sync(self, t: int) -> None:
        cfg = self.ax.cfg
        self.torque = float(max(-cfg.max_torque, min(cfg.max_torque, cfg.target_torque)))

    def sample(self, t: int) -> float:
        return self.torque

    def bits(self, halted: bool, standstill: bool) -> tuple[bool, bool, bool]:
        return halted and standstill, not halted, False

