"""Motion layer of one emulated Elmo axis: CiA 402 modes over the servo model, bus-free.

`MotionController` owns a `ServoAxis`, the position supervision (following error,
software limits), the mode generators (drives/motion_modes.py) and the stop ramps. How
the CANopen wiring drives it (``sm`` = drives.cia402.PowerStateMachine)::

    motion.step(now_us)                      # 1. physics up to now, before anything else
    sm.apply_controlword(cw)                 # 2. a controlword: the state machine first,
    motion.set_drive_state(sm.power_stage_on, sm.operation_enabled, sm.required_stop)
    motion.write(0x6040, 0, cw)              #    then the mode bits (4-6, 8) — so an edge
                                             #    of bit 4 in the enabling word counts
    motion.write(index, sub, value)          # any other motion object (SDO or RPDO field)
    motion.on_sync(t_us)                     # SYNC: steps to t_us, then IP/CSx sample
    for ev in motion.pop_events(): …         # EMCY via motion_config.EMCY, sm.fault(code),
                                             # STOP_COMPLETE → sm.stop_complete() and
                                             # set_drive_state(...) again
    (sm.target_reached, sm.internal_limit, sm.mode_bit_12, sm.mode_bit_13) = \
        motion.status_flags()                # before the TPDOs are sampled
    motion.read(0x6064) …                    # actual values for TPDOs / SDO uploads

Time: bench µs. The servo advances on a fixed grid of ``dt_us`` sub-steps (the drive's
sampling, default 5 ms); `step` goes to the last grid point ≤ the time asked, so values
read between grid points are those of the last sample, as on a sampled drive. Pick a
``dt_us`` that divides the SYNC period. Controlword edges, mode changes and drive state
changes act at the present grid time; SYNC-driven generators use the SYNC's own time.

Stops (numbers = CiA 402 option codes = ``drives.cia402.StopKind`` values; an enum member
or its int is accepted):

* ``set_drive_state(power_on, enabled=False, stop=k)`` with k = 1 slow-down ramp (0x6084),
  2 quick-stop ramp (0x6085), 3 current limit, 4 voltage limit (braked like 3: no DC link
  model): the axis brakes from its present demand; once the demand is at rest and
  |velocity| has stayed ≤ 0x606F for 0x6070 ms, the event "stop_complete" (value k) is
  emitted once per stop request. k = 0 (coast), or
  ``power_on=False``: power stage off — after the brake has closed (`brake`, 0x2F10: the
  loop holds the position until then) unless ``immediate``; the joint then sticks or
  slips on the brake (coasts while it is still closing, or with no brake fitted).
  Powered again, the brake opens (0x2F11) before the mode runs (position held meanwhile).
  ``enabled=False, stop=None`` with power on holds the position (quick stop active,
  option codes 5–8, at rest).
* Halt is controlword bit 8 while enabled: the mode is braked with the kind passed as
  ``stop`` (the state machine's ``required_stop`` is its 0x605D kind then) or 0x605D from
  `MotionConfig`; released, the mode resumes (PP re-plans to its target, PV ramps again,
  HM stays interrupted, IP/CSP continue from the held position at the next SYNC).
* Mode change (0x6060) while the demand moves: the old mode is braked with the slow-down
  ramp 0x6084 and the new mode takes over at rest; 0x6061 (`mode_display`) changes only
  then ("mode_applied" event). At rest, or with operation disabled, it applies at once.

Events (`MotionEvent` name, µs, value) — see drives/motion_config.py: following_error,
position_limit, ip_underflow, ip_overflow, over_temperature(_cleared), motor_stuck,
stop_complete, mode_applied, homing_error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from .brake import BrakeParameters, HoldingBrake
from .following_error import FollowingErrorMonitor, SoftwareLimits
from .motion_config import (
    EMCY,
    FOLLOWING_ERROR,
    MODE_APPLIED,
    MOTOR_STUCK,
    OVER_TEMPERATURE,
    OVER_TEMPERATURE_CLEARED,
    POSITION_LIMIT,
    STOP_COMPLETE,
    MotionConfig,
    MotionEvent,
)
from .motion_modes import (
    COAST,
    CURRENT_LIMIT,
    CyclicPosition,
    CyclicTorque,
    CyclicVelocity,
    Hold,
    Homing,
    InterpolatedPosition,
    Mode,
    ProfilePosition,
    ProfileTorque,
    ProfileVelocity,
    StopRamp,
)
from .servo import POSITION, TORQUE, VELOCITY, ServoAxis

__all__ = ["EMCY", "SUPPORTED_MODES", "MotionConfig", "MotionController", "MotionEvent"]

SUPPORTED_MODES = (0, 1, 3, 4, 6, 7, 8, 9, 10)
"""0x6060 values accepted: 0 = no mode (hold), and 0x6502 = 0x3ED's PP PV PT HM IP CSP CSV CST."""

_NONE, _HALT, _STOP, _MODE, _HOLD, _RELEASE = range(6)  # why the override generator runs
#: `MotionController._step_constants`: lim_on, lo, hi, lo_m, hi_m, fe_margin, fe_window,
#: stuck_us, stuck_i, stuck_v.
_StepConstants = tuple[bool, float, float, float, float, float, float, int, float, float]
_CW_HALT = 1 << 8
#: The motion layer alone has no brake (instant, holds nothing); the Elmo drive sets its
#: own from the EDS (0x2F10–0x2F12).
NO_BRAKE = BrakeParameters(engage_us=0, release_us=0, holding_torque=0.0)
#: Brake objects of the Elmo EDS (manufacturer area) → `BrakeParameters` field.
BRAKE_OBJECTS = {0x2F10: "engage_us", 0x2F11: "release_us", 0x2F12: "holding_torque"}


def _stop_number(stop: Any) -> int | None:
    """A StopKind enum member or its int value → int (None stays None)."""
    if stop is None:
        return None
    return int(getattr(stop, "value", stop))


class MotionController:
    """CiA 402 motion of one axis: modes, stop ramps, supervision, over a `ServoAxis`."""

    def __init__(
        self, servo: ServoAxis | None = None, config: MotionConfig | None = None, *,
        mode: int = 0, home_switch: float | None = None, brake: BrakeParameters | None = None,
    ) -> None:
        self.servo = servo or ServoAxis()
        self.cfg = config or MotionConfig()
        self.brake = HoldingBrake(brake or NO_BRAKE)
        """The joint's holding brake (drives/brake.py); it holds while the power stage is off."""
        self.servo.braked = self.brake.holding
        self.servo.set_brake_torque(self.brake.params.holding_torque)
        self._engaging = False  # power stage kept on until the brake holds (Elmo BP[1])
        self._edges_rising = self._edges_falling = 0  # controlword edges while it opens
        self.dt_us = self.servo.params.dt_us
        self.dt_s = self.dt_us * 1e-6
        self._inv_dt = 1.0 / self.dt_s
        self.t_us = self.servo.t_us
        """Grid time the state belongs to, µs."""
        self.events: list[MotionEvent] = []
        self.fe = FollowingErrorMonitor()
        self.limits = SoftwareLimits()
        self.home_switch = home_switch
        """Home switch position in raw encoder counts (physical), None = no switch fitted."""
        self.home_switch_active_above = True
        """Switch polarity: set by the homing method (19/20 positive, 21/22 negative)."""
        self.ip = InterpolatedPosition(self)
        self._modes: dict[int, Mode] = {
            0: Hold(self), 1: ProfilePosition(self), 3: ProfileVelocity(self),
            4: ProfileTorque(self), 6: Homing(self), 7: self.ip, 8: CyclicPosition(self),
            9: CyclicVelocity(self), 10: CyclicTorque(self),
        }
        if mode not in self._modes:
            raise ValueError(f"mode {mode} not supported")
        self.mode = mode
        """0x6060 as last written."""
        self.mode_display = mode
        """0x6061: the mode that runs."""
        self._gen: Mode = self._modes[mode]
        self._override: Mode | None = None
        self._role = _NONE
        self._stop: int | None = None
        self._halt_stop: int | None = None
        self._stop_reported = False
        self._still_since: int | None = None
        """Since when |velocity| has stayed ≤ 0x606F, powered (µs; None: outside now)."""
        self._powered = False
        self._enabled = False
        self.controlword = 0
        """0x6040 as last written (bits 4–6 and 8 matter here)."""
        self.p_demand = self.servo.position
        """0x6062 position demand, counts (float)."""
        self.v_demand = 0.0
        """0x606B velocity demand, counts/s."""
        self.demand = 0.0
        self.demand_kind = POSITION
        self._kind_prev = -1
        self._clamped = False
        self._over_temp = False
        self._sync_prev: int | None = None
        self._sync_period = 0
        self._stuck_since: int | None = None
        self._stuck = False
        self._step_key: tuple[int, ...] | None = None
        self._step_consts: _StepConstants
        self._sync_params()

    # ---- inputs ----------------------------------------------------------------------------

    def emit(self, name: str, t_us: int, value: int = 0) -> None:
        self.events.append(MotionEvent(name, t_us, value))

    def pop_events(self) -> list[MotionEvent]:
        """The events since the last call, in order."""
        events, self.events = self.events, []
        return events

    @property
    def running(self) -> bool:
        """Operation enabled: the mode generator may run (unless an override brakes it)."""
        return self._powered and self._enabled

    def set_controlword(self, cw: int) -> None:
        """0x6040: bits 4–6 go to the mode, bit 8 halts; bits 0–3, 7 are the state machine's."""
        old, self.controlword = self.controlword, cw
        rising, falling = cw & ~old, old & ~cw
        if self._role == _RELEASE:
            self._edges_rising |= rising  # the mode sees them when the brake has let go
            self._edges_falling |= falling
            return
        if not self.running:
            return
        if (rising | falling) & 0x70 and self._role not in (_STOP, _HOLD):
            self._gen.on_controlword(self.t_us, cw, rising, falling)
        if rising & _CW_HALT:
            self._begin_override(self._halt_kind(), _HALT)
        elif falling & _CW_HALT and self._role == _HALT:
            self._resume()

    def _halt_kind(self) -> int:
        return self._halt_stop if self._halt_stop is not None else self.cfg.halt_option

    def set_mode(self, mode: int) -> None:
        """0x6060 write; raises ValueError for modes outside `SUPPORTED_MODES`."""
        if mode not in self._modes:
            raise ValueError(f"mode of operation {mode} not supported")
        self.mode = mode
        if mode == self.mode_display:
            if self._role == _MODE:
                self._resume()
            return
        if not self.running or self._role in (_STOP, _HOLD, _RELEASE):
            self._apply_mode(mode)
        elif self._role == _NONE:
            if self.v_demand == 0.0:
                self._apply_mode(mode)
                self._gen.enter(self.t_us, self.p_demand, 0.0, False)
            else:
                self._begin_override(1, _MODE)
        # _HALT / _MODE: applied when the ramp ends (or the halt is released)

    def set_drive_state(
        self, power_on: bool, enabled: bool, stop: Any = None, *, immediate: bool = False
    ) -> None:
        """What the CiA 402 state machine allows (see the module doc); idempotent.

        Power stage off: the brake is told to engage; unless ``immediate`` (a hardware
        fault, power loss) the loop holds the position under power until it holds.
        Power stage on: the brake is told to release; the position is held until it has.
        """
        stop_n = _stop_number(stop)
        self._halt_stop = stop_n if enabled else None
        t = self.t_us
        if not power_on or (not enabled and stop_n == COAST):
            self.brake.engage(t)
            if self._powered and not immediate and self.brake.due_us is not None:
                self._hold_while_engaging()
                return
            self._power_off()
            return
        if self._engaging:  # powered again before the brake closed: it stays open
            self._engaging = False
            self.brake.release(t)
        fresh = not self._powered
        if fresh:
            self.brake.release(t)
            self.servo.braked = self.brake.holding
            self.servo.set_power(True)
            self._powered = True
            self.p_demand = self.servo.position
            self.v_demand = 0.0
            self._kind_prev = -1
            self.fe.reset()
            self.limits.reset()
        if enabled:
            if not self._enabled or fresh:
                self._enabled = True
                self._override = None
                self._role = _NONE
                self._stop = None
                if self.mode != self.mode_display:
                    self._apply_mode(self.mode)
                if self.brake.holding:  # the mode runs once the brake has let go
                    self._edges_rising = self._edges_falling = 0
                    self._override = Hold(self)
                    self._override.enter(t, self.p_demand, 0.0, False)
                    self._role = _RELEASE
                    return
                self._gen.enter(t, self.p_demand, 0.0 if fresh else self.v_demand, False)
                if self.controlword & _CW_HALT:
                    self._begin_override(self._halt_kind(), _HALT)
            return
        was_enabled = self._enabled
        self._enabled = False
        if was_enabled:
            self._gen.leave()
        if stop_n is None:
            if self._role != _HOLD and not (self._role == _STOP and self._stop_reported):
                self._override = Hold(self)
                self._override.enter(t, self.p_demand, 0.0, False)
            self._role = _HOLD
            self._stop = None
        elif self._role != _STOP or self._stop != stop_n:
            self._begin_override(stop_n, _STOP)
            self._stop = stop_n
            self._stop_reported = False
        if self.mode != self.mode_display:
            self._apply_mode(self.mode)

    def _power_off(self) -> None:
        """Power stage off now (the brake was told to engage): the joint coasts or is held."""
        self._engaging = False
        self.servo.braked = self.brake.holding
        if self._powered:
            self.servo.set_power(False)
            self._gen.leave()
            self._override = None
            self._role = _NONE
        self._powered = self._enabled = False
        self._stop = None
        self.fe.reset()

    def _hold_while_engaging(self) -> None:
        """Elmo's brake engage delay: the loop holds the position until the brake holds."""
        if self._enabled:
            self._gen.leave()
        self._enabled = False
        self._stop = None
        if not self._engaging:
            self._engaging = True
            if self._role != _HOLD:
                self._override = Hold(self)
                self._override.enter(self.t_us, self.p_demand, 0.0, False)
                self._role = _HOLD

    def _brake_changed(self, t: int) -> None:
        """The brake has just closed or opened mechanically."""
        brake = self.brake
        self.servo.braked = brake.holding
        if brake.holding:
            if self._engaging:
                self._power_off()
        elif self._role == _RELEASE:
            self._override = None
            self._role = _NONE
            if self._enabled:
                self._gen.enter(t, self.p_demand, 0.0, False)
                cw = self.controlword
                rising, falling = self._edges_rising, self._edges_falling
                if rising & 0x70:  # edges seen while the brake opened act now, in order
                    self._gen.on_controlword(t, cw | (rising & 0x70), rising & 0x70, 0)
                if falling & ~cw & 0x70:
                    self._gen.on_controlword(t, cw, 0, falling & ~cw & 0x70)
                if cw & _CW_HALT:
                    self._begin_override(self._halt_kind(), _HALT)

    def on_sync(self, t_us: int) -> None:
        """A SYNC at ``t_us``: the physics is brought there first, then the modes sample."""
        self.step(t_us)
        if self._sync_prev is not None and t_us > self._sync_prev:
            self._sync_period = t_us - self._sync_prev
        self._sync_prev = t_us
        if self.running and self._role == _NONE:
            self._gen.on_sync(t_us)  # halted or changing mode: SYNC-driven modes pause

    def push_ip(self, position: float, velocity: float | None = None) -> bool:
        """Add an IP data record (0x60C1:1 counts, :2 counts/s); False if dropped."""
        return self.ip.push(position, velocity, self.t_us)

    def shift_demand(self, delta: float) -> None:
        """Homing moved the user zero by ``delta`` counts: move every held demand with it."""
        self.p_demand += delta
        if self.demand_kind == POSITION:
            self.demand += delta

    @property
    def interpolation_period_us(self) -> int:
        """0x60C2 in µs, or the measured SYNC interval when 0x60C2 is 0."""
        return self.cfg.ip_period_us or self._sync_period or self.dt_us

    @property
    def home_switch_active(self) -> bool:
        """State of the simulated home switch (0x60FD bit 2)."""
        if self.home_switch is None:
            return False
        raw = self.servo.raw_position
        return raw >= self.home_switch if self.home_switch_active_above else raw <= self.home_switch

    # ---- time ------------------------------------------------------------------------------

    def _sync_params(self) -> None:
        cfg = self.cfg
        fe, lim = self.fe, self.limits
        fe.window, fe.timeout_ms = cfg.following_error_window, cfg.following_error_timeout
        lim.minimum, lim.maximum = cfg.min_position_limit, cfg.max_position_limit
        self._step_key = None  # the supervision changed: `_step_constants` works them out

    def _step_constants(self) -> _StepConstants:
        """What `step` takes from the configuration: the supervision synced from it, the
        limits and windows as floats, the motor-stuck thresholds. Worked out again only
        when one of those objects changed (a step runs at every servo tick)."""
        cfg = self.cfg
        key = (cfg.following_error_window, cfg.following_error_timeout,
               cfg.min_position_limit, cfg.max_position_limit, cfg.motor_stuck_time,
               cfg.motor_stuck_current, cfg.motor_stuck_velocity)
        if key == self._step_key:
            return self._step_consts
        self._sync_params()
        fe = self.fe
        limits = self.limits
        lim_on = limits.minimum < limits.maximum
        lo, hi = float(limits.minimum), float(limits.maximum)
        fe_margin = float(fe.window) if fe.window < 0xFFFFFFFF else 0.0
        fe_window = fe_margin if fe.window < 0xFFFFFFFF else math.inf
        stuck_us = cfg.motor_stuck_time * 1000
        stuck_i = (cfg.motor_stuck_current * 1e-3 * self.servo.params.rated_current
                   if stuck_us else 0.0)
        self._step_consts = (lim_on, lo, hi, lo - fe_margin, hi + fe_margin, fe_margin,
                             fe_window, stuck_us, stuck_i, float(cfg.motor_stuck_velocity))
        self._step_key = key
        return self._step_consts

    def step(self, until_us: int) -> None:
        """Advance the axis over every whole sub-step up to ``until_us``."""
        dt = self.dt_us
        t = self.t_us
        if until_us - t < dt:
            return
        (lim_on, lo, hi, lo_m, hi_m, fe_margin, fe_window, stuck_us, stuck_i,
         stuck_v) = self._step_constants()
        servo = self.servo
        fe = self.fe
        limits = self.limits
        inv_dt = self._inv_dt
        homing = self._modes[6]
        substep = servo.substep
        brake = self.brake
        still_v = float(self.cfg.velocity_threshold)
        while until_us - t >= dt:
            due = brake.due_us
            if due is not None and t >= due and brake.update(t):
                self._brake_changed(t)  # acts from this sub-step on
            t += dt
            self.t_us = t
            if not self._powered:
                substep(0.0, TORQUE)  # power stage off: the servo coasts
                self.p_demand = servo.position
                self.v_demand = servo.velocity
                self._kind_prev = -1
                self._still_since = None
                if servo.over_temperature != self._over_temp:
                    self._check_temperature(t)
                continue
            override = self._override
            gen = override if override is not None else self._gen
            d = gen.sample(t)
            kind = gen.kind
            supervise = lim_on and self._gen is not homing
            if kind == POSITION:
                clamped = False
                if supervise:
                    if d > hi:
                        d, clamped = hi, True
                    elif d < lo:
                        d, clamped = lo, True
                self._clamped = clamped
                self.v_demand = (d - self.p_demand) * inv_dt if self._kind_prev == POSITION else 0.0
                self.p_demand = d
                substep(d, POSITION)
                pos = servo.position
                err = d - pos
                if fe.since is None and -fe_window <= err <= fe_window:
                    fe.error = err  # the common case, without the call
                elif fe.update(t, d, pos):
                    self.emit(FOLLOWING_ERROR, t, round(fe.error))
            else:
                self._clamped = False
                substep(d, kind)
                pos = servo.position
                self.p_demand = pos
                self.v_demand = d if kind == VELOCITY else servo.velocity
                fe.error = 0.0
                fe.since = None
                fe.fault = False
            self.demand = d
            self.demand_kind = kind
            self._kind_prev = kind
            if -still_v <= servo.velocity <= still_v:
                if self._still_since is None:
                    self._still_since = t
            else:
                self._still_since = None
            if supervise and (pos > hi_m or pos < lo_m) != limits.outside and (
                    limits.check_actual(pos, fe_margin)):
                self.emit(POSITION_LIMIT, t, servo.position_actual)
            if override is None:
                if gen.has_after and self._enabled:
                    gen.after(t)
            else:
                self._after_override(t, override)
            if servo.over_temperature != self._over_temp:
                self._check_temperature(t)
            current = servo.current if stuck_i else 0.0
            if stuck_i and (current >= stuck_i or current <= -stuck_i) and (
                -stuck_v < servo.velocity < stuck_v
            ):
                if self._stuck_since is None:
                    self._stuck_since = t
                if not self._stuck and t - self._stuck_since >= stuck_us:
                    self._stuck = True
                    self.emit(MOTOR_STUCK, t, servo.current_actual)
            elif self._stuck_since is not None:
                self._stuck_since = None
                self._stuck = False

    def _check_temperature(self, t: int) -> None:
        hot = self.servo.over_temperature
        if hot != self._over_temp:
            self._over_temp = hot
            if hot:
                self.emit(OVER_TEMPERATURE, t, round(self.servo.temperature * 10))
            else:
                self.emit(OVER_TEMPERATURE_CLEARED, t, round(self.servo.temperature * 10))

    def _after_override(self, t: int, ov: Mode) -> None:
        assert isinstance(ov, StopRamp | Hold)
        if isinstance(ov, Hold):
            return
        if not ov.finished(t):
            return
        role = self._role
        still = abs(self.servo.velocity) <= self.cfg.velocity_threshold
        if ov.kind == VELOCITY and still:
            ov.hold_here(self.servo.position)
        if role == _MODE:
            self._override = None
            self._role = _NONE
            self._apply_mode(self.mode)
            self._gen.enter(t, self.p_demand, 0.0, False)
        elif role == _STOP and not self._stop_reported:
            # complete only once |v| ≤ 0x606F has held for 0x6070 ms (and the demand is
            # at rest): a joint still swinging (pushed by the others) may cross the
            # threshold at one sample and be back above it at the next
            since = self._still_since
            if since is not None and t - since >= self.cfg.velocity_threshold_time * 1000:
                self._stop_reported = True
                self.emit(STOP_COMPLETE, t, self._stop or 0)

    # ---- overrides and modes ---------------------------------------------------------------

    def _begin_override(self, stop: int, role: int) -> None:
        t = self.t_us
        current = self._override if self._override is not None else self._gen
        kind = current.kind
        if stop == COAST:
            stop = CURRENT_LIMIT  # a halt cannot coast (0x605D has no 0)
        self._override = StopRamp(self, t, stop, kind, self.p_demand, self.v_demand,
                                  self.servo.velocity)
        if role == _HALT and isinstance(self._gen, Homing):
            self._gen.leave()
        self._role = role

    def _resume(self) -> None:
        """End a halt (or a cancelled mode change): the mode runs on from the demand."""
        self._override = None
        self._role = _NONE
        if self.mode != self.mode_display:
            self._apply_mode(self.mode)
            self._gen.enter(self.t_us, self.p_demand, self.v_demand, False)
        else:
            self._gen.enter(self.t_us, self.p_demand, self.v_demand, True)

    def _apply_mode(self, mode: int) -> None:
        if mode == self.mode_display:
            return
        self._gen.leave()
        self._gen = self._modes[mode]
        self.mode_display = mode
        self.fe.reset()
        self.emit(MODE_APPLIED, self.t_us, mode)

    # ---- outputs ---------------------------------------------------------------------------

    @property
    def standstill(self) -> bool:
        """|velocity actual| ≤ 0x606F, and the demand at rest (a brake ramp finished)."""
        if abs(self.servo.velocity) > self.cfg.velocity_threshold:
            return False
        if not self._powered:
            return True
        ov = self._override
        if isinstance(ov, StopRamp):
            return ov.finished(self.t_us)
        return self.v_demand == 0.0 or self.demand_kind == TORQUE

    @property
    def internal_limit(self) -> bool:
        """Statusword bit 11: current limit, clamped demand or clamped PP target."""
        return self.servo.current_limited or self._clamped or (
            self.running and self._gen.target_clamped)

    @property
    def warning(self) -> bool:
        """Statusword bit 7 (the state machine's ``warning``): temperature ≥ 0x2F02."""
        return self.servo.temperature >= self.cfg.temperature_warning

    def status_flags(self) -> tuple[bool, bool, bool, bool]:
        """Statusword bits (10 target reached, 11 internal limit, 12, 13 mode specific)."""
        limit = self.internal_limit
        if not self._powered:
            return False, limit, False, False
        still = self.standstill
        if not self._enabled:
            return still, limit, False, self.fe.fault
        if self._role == _RELEASE:  # the mode has not started: nothing reached or active
            return False, limit, False, False
        b10, b12, b13 = self._gen.bits(self._role == _HALT, still)
        return b10, limit, b12, b13

    def status_bits(self) -> int:
        """Bits 10–13 of the statusword as a mask (OR it with the state machine's)."""
        b10, b11, b12, b13 = self.status_flags()
        return (b10 << 10) | (b11 << 11) | (b12 << 12) | (b13 << 13)

    # ---- object access ---------------------------------------------------------------------

    CONFIG_OBJECTS: tuple[tuple[int, int], ...] = (
        *MotionConfig.OD, (0x6073, 0), (0x6080, 0), (0x60C4, 2),
        (0x2F01, 0), (0x2F03, 0), (0x2F04, 0), (0x2F05, 0),
        (0x2F10, 0), (0x2F11, 0), (0x2F12, 0),
    )
    """Settings (no actions) the wiring copies from the OD at boot with `load_objects`."""

    def load_objects(self, values: Mapping[tuple[int, int], int]) -> None:
        """Take every setting of `CONFIG_OBJECTS` present in ``values`` (OD after a reset)."""
        for key in self.CONFIG_OBJECTS:
            if key in values:
                self.write(key[0], key[1], values[key])

    def write(self, index: int, sub: int, value: int) -> bool:
        """Apply a write of a motion object; False if the object is not the motion layer's.

        Raises ValueError for values the drive refuses (mode, IP buffer size, limits ≤ 0):
        the wiring answers the SDO with an abort (0x06090030) or skips the RPDO field.
        0x60C1:2 only stores the record velocity; 0x60C1:1 pushes the record (position +
        stored velocity), so map :2 before :1 in an RPDO, or call `push_ip`.
        """
        if index == 0x6040:
            self.set_controlword(value)
        elif index == 0x6060:
            self.set_mode(value)
        elif index == 0x60C1 and sub == 1:
            self.push_ip(value)
        elif index == 0x60C1 and sub == 2:
            self.ip.record_velocity = float(value)
        elif index == 0x60C4 and sub == 2:
            self.ip.set_capacity(value)
        elif index == 0x60C4 and sub == 6:
            self.ip.set_access(value)
        elif index == 0x6073:
            self.servo.set_current_limit(value)
        elif index == 0x6080:
            self.servo.set_max_speed(value)
        elif index == 0x2F01:
            self.servo.set_thermal(over_temperature=value)
        elif index == 0x2F03:
            self.servo.set_thermal(ambient=value)
        elif index == 0x2F04:
            self.servo.set_thermal(time_constant_s=value)
        elif index == 0x2F05:
            self.servo.set_thermal(rise_at_rated=value)
        elif index in BRAKE_OBJECTS:
            self.set_brake_parameter(index, value)
        else:
            name = MotionConfig.OD.get((index, sub))
            if name is None:
                return False
            setattr(self.cfg, name, int(value))
            if index in (0x6065, 0x6066, 0x607D):
                self._sync_params()  # a PP target taken next must see the new limits
        return True

    def set_brake_parameter(self, index: int, value: int) -> None:
        """0x2F10 engage delay (ms), 0x2F11 release delay (ms), 0x2F12 holding torque (N·m
        at the joint); a change in progress keeps the delay it started with."""
        field = BRAKE_OBJECTS[index]
        number: float = float(value) if index == 0x2F12 else int(value) * 1000
        self.brake.params = replace(self.brake.params, **{field: number})
        self.servo.set_brake_torque(self.brake.params.holding_torque)

    def read(self, index: int, sub: int = 0) -> int:
        """Present value of a motion object (actual values, demands, configuration).

        The per-SYNC objects come first and cost a few attribute reads.
        """
        servo = self.servo
        if sub == 0:
            if index == 0x6064 or index == 0x6063:  # factor 1: internal = user units
                return servo.position_actual
            if index == 0x606C:
                return servo.velocity_actual
            if index == 0x6077 or index == 0x6074:  # ideal current loop: demand = actual
                return servo.torque_actual
            if index == 0x6078:
                return servo.current_actual
            if index == 0x6061:
                return self.mode_display
            if index == 0x6062 or index == 0x60FC:
                return math.floor(self.p_demand + 0.5)
            if index == 0x60F4:
                return math.floor(self.fe.error + 0.5)
            if index == 0x606B:
                return math.floor(self.v_demand + 0.5)
            if index == 0x60FD:
                return int(self.home_switch_active) << 2
            if index == 0x2F00:
                return round(servo.temperature)
            if index == 0x6060:
                return self.mode
            if index == 0x6040:
                return self.controlword
        p = servo.params
        fg = p.factor_group()
        table = {
            (0x6073, 0): round(servo.current_limit / p.rated_current * 1000),
            (0x6075, 0): p.rated_current_ma,
            (0x6076, 0): round(p.rated_torque * 1000),
            (0x6080, 0): round(servo.max_speed * 60 / p.encoder_increments),
            (0x60C4, 1): InterpolatedPosition.MAX_BUFFER,
            (0x60C4, 2): self.ip.capacity,
            (0x60C4, 3): 0,  # FIFO
            (0x60C4, 5): 8,  # bytes per record: position + velocity
            (0x60C4, 6): int(self.ip.access),
            (0x60C1, 2): int(self.ip.record_velocity),
            (0x608F, 1): fg.encoder_increments,
            (0x608F, 2): fg.encoder_motor_revs,
            (0x6091, 1): fg.gear_motor_revs,
            (0x6091, 2): fg.gear_shaft_revs,
            (0x6092, 1): round(fg.feed_per_shaft_rev),
            (0x6092, 2): 1,
        }
        brake = self.brake.params
        table[(0x2F10, 0)] = brake.engage_us // 1000
        table[(0x2F11, 0)] = brake.release_us // 1000
        table[(0x2F12, 0)] = round(brake.holding_torque)
        if (index, sub) in table:
            return table[(index, sub)]
        name = MotionConfig.OD.get((index, sub))
        if name is None:
            raise KeyError(f"0x{index:04X}:{sub} is not a motion object")
        return int(getattr(self.cfg, name))
