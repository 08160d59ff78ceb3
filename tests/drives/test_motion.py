"""CiA 402 motion modes of the emulated Elmo axis over the servo model (no bus)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st

from drives.motion import MotionConfig, MotionController
from drives.motion_config import (
    FOLLOWING_ERROR,
    HOMING_ERROR,
    IP_OVERFLOW,
    IP_UNDERFLOW,
    MODE_APPLIED,
    POSITION_LIMIT,
    STOP_COMPLETE,
)
from drives.motion_profile import plan_phases, trapezoid_time
from drives.servo import ServoAxis, ServoParameters

DT = ServoParameters().dt_us
ENABLE, NEW_SETPOINT, IMMEDIATE, RELATIVE, HALT = 0x0F, 0x10, 0x20, 0x40, 0x100


def drive(mode: int, params: ServoParameters | None = None, **kw: object) -> MotionController:
    """An axis in operation enabled, mode applied."""
    m = MotionController(ServoAxis(params), mode=mode, **kw)  # type: ignore[arg-type]
    m.set_drive_state(True, True)
    m.write(0x6040, 0, ENABLE)
    return m


def run(m: MotionController, until_us: int,
        each: Callable[[MotionController], object] | None = None) -> None:
    while m.t_us < until_us:
        m.step(m.t_us + m.dt_us)
        if each is not None and each(m):
            return


def new_setpoint(m: MotionController, target: int, bits: int = 0) -> None:
    m.cfg.target_position = target
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT | bits)
    m.write(0x6040, 0, ENABLE | bits)


def names(m: MotionController) -> list[str]:
    return [e.name for e in m.events]


# ---- profile position -------------------------------------------------------------------


def reached_time(m: MotionController, limit_us: int) -> int | None:
    found: list[int] = []
    run(m, limit_us, lambda ax: ax.status_flags()[0] and not found.append(ax.t_us))
    return found[0] if found else None


@pytest.mark.parametrize(("distance", "shape"), [(1_000_000, "trapezoid"), (-60_000, "triangle")])
def test_pp_move_reaches_target_in_the_trapezoid_time(distance: int, shape: str) -> None:
    """Bit 10 comes at T + 0x6068 after the set-point, T = |D|/v + v/2a + v/2d (trapezoid)
    or 2·√(|D|·(a+d)/(2ad))-type triangle time; tolerance +2 sub-steps: one for the grid
    the profile end falls into, one for the servo to settle into 0x6067."""
    m = drive(1)
    cfg = m.cfg
    v, a, d = cfg.profile_velocity, cfg.profile_acceleration, cfg.profile_deceleration
    is_trapezoid = abs(distance) >= v * v / (2 * a) + v * v / (2 * d)
    assert is_trapezoid == (shape == "trapezoid")
    m.cfg.target_position = distance
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    assert m.status_flags()[2]  # bit 12: set-point acknowledged
    m.write(0x6040, 0, ENABLE)
    assert not m.status_flags()[2]  # cleared with bit 4
    expected = trapezoid_time(distance, v, a, d) * 1e6 + cfg.position_window_time * 1000
    t = reached_time(m, 10_000_000)
    assert t is not None and expected <= t <= expected + 2 * DT
    assert abs(m.servo.position_actual - distance) <= cfg.position_window
    run(m, t + 200_000)
    assert m.servo.position_actual == distance


@given(
    distance=st.integers(2_000, 300_000).map(float) | st.integers(-300_000, -2_000).map(float),
    v=st.integers(100_000, 800_000),
    a=st.integers(500_000, 4_000_000),
    d=st.integers(500_000, 4_000_000),
)
def test_pp_profiles_respect_their_limits_and_time(distance: float, v: int, a: int,
                                                   d: int) -> None:
    params = ServoParameters(dt_us=10_000)
    m = drive(1, params)
    m.cfg.profile_velocity, m.cfg.profile_acceleration, m.cfg.profile_deceleration = v, a, d
    new_setpoint(m, round(distance))
    expected = trapezoid_time(round(distance), v, a, d) * 1e6 + m.cfg.position_window_time * 1e3
    peak = [0.0, 0.0]

    def watch(ax: MotionController) -> bool:
        peak[0] = max(peak[0], abs(ax.v_demand))
        peak[1] = max(peak[1], abs(ax.servo.velocity))
        return ax.status_flags()[0]

    run(m, round(expected) + 200_000, watch)
    assert m.status_flags()[0]
    assert expected - 1e-3 <= m.t_us <= expected + 2 * params.dt_us  # 1e-3: float ulps
    assert peak[0] <= v * (1 + 1e-9)
    assert peak[1] <= v * 1.02 + 0.5 * a * params.dt_us * 1e-6  # + one sub-step of ramp


def test_plan_phases_from_any_state_ends_at_rest_on_target() -> None:
    for dist, v0 in [(1e6, 0.0), (1e6, 9e5), (1e3, 4e5), (-5e5, 3e5), (0.0, 2e5), (1e5, -2e5)]:
        phases = plan_phases(dist, v0, 4e5, 8e5, 8e5)
        p, v = 0.0, v0
        for t, acc in phases:
            p += v * t + 0.5 * acc * t * t
            v += acc * t
            assert abs(v) <= max(4e5, abs(v0)) * (1 + 1e-9)
        assert p == pytest.approx(dist, abs=1e-6) and v == pytest.approx(0.0, abs=1e-6)


def test_pp_buffered_immediate_and_relative_setpoints() -> None:
    m = drive(1)
    new_setpoint(m, 400_000)
    run(m, 200_000)
    # bit 5 = 0 during a move: buffered, acknowledge stays until it starts
    m.cfg.target_position = 100_000
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT | RELATIVE)
    m.write(0x6040, 0, ENABLE | RELATIVE)
    assert m.status_flags()[2]  # buffer full: bit 12 stays set
    m.cfg.target_position = 7
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)  # ignored: buffer full
    m.write(0x6040, 0, ENABLE)
    run(m, 6_000_000, lambda ax: ax.status_flags()[0])
    assert m.servo.position_actual == pytest.approx(500_000, abs=m.cfg.position_window)
    assert not m.status_flags()[2]
    # bit 5 = 1: the new target replaces the old one at once, braking past it if needed
    new_setpoint(m, 1_500_000)
    run(m, m.t_us + 500_000)
    new_setpoint(m, 600_000, IMMEDIATE)
    run(m, m.t_us + 6_000_000, lambda ax: ax.status_flags()[0])
    assert m.servo.position_actual == pytest.approx(600_000, abs=m.cfg.position_window)


def test_pp_halt_brakes_with_the_profile_deceleration_and_resumes() -> None:
    m = drive(1)
    new_setpoint(m, 2_000_000)
    run(m, 1_500_000)  # cruising at 0x6081
    v, d = m.v_demand, m.cfg.profile_deceleration
    assert v == pytest.approx(m.cfg.profile_velocity)
    p0 = m.p_demand
    m.write(0x6040, 0, ENABLE | HALT)
    run(m, m.t_us + 1_000_000)
    assert m.status_flags()[0]  # halted at standstill: target reached = 1
    assert m.p_demand == pytest.approx(p0 + v * v / (2 * d), abs=1e-6)
    m.write(0x6040, 0, ENABLE)
    run(m, m.t_us + 6_000_000, lambda ax: ax.status_flags()[0])
    assert m.servo.position_actual == pytest.approx(2_000_000, abs=m.cfg.position_window)


# ---- following error and software limits --------------------------------------------------


def test_blocked_joint_gives_a_following_error_after_the_time_out() -> None:
    """The joint stays put, so the error is the demand: ½·a·t² crosses 0x6065 at
    t_c = √(2W/a); the fault fires between t_c + 0x6066 and one sub-step later."""
    m = drive(1)
    m.servo.blocked = True
    new_setpoint(m, 1_000_000)
    run(m, 1_000_000, lambda ax: bool(ax.events))
    window, timeout = m.cfg.following_error_window, m.cfg.following_error_timeout
    t_cross = math.sqrt(2 * window / m.cfg.profile_acceleration) * 1e6
    (event,) = m.pop_events()
    assert event.name == FOLLOWING_ERROR and event.value > window
    assert t_cross + timeout * 1000 <= event.t_us <= t_cross + timeout * 1000 + DT
    assert m.status_flags()[3]  # PP bit 13 following error
    assert m.status_flags()[1]  # bit 11: at the current limit
    assert m.read(0x60F4) > window


def test_following_error_window_off() -> None:
    m = drive(1)
    m.write(0x6065, 0, 0xFFFFFFFF)
    m.servo.blocked = True
    new_setpoint(m, 1_000_000)
    run(m, 1_000_000)
    assert FOLLOWING_ERROR not in names(m)


def test_software_limits_clamp_targets_and_demands() -> None:
    m = drive(1)
    m.write(0x607D, 2, 300_000)
    new_setpoint(m, 1_000_000)
    assert m.status_flags()[1]  # bit 11: target clamped
    run(m, 5_000_000, lambda ax: ax.status_flags()[0])
    assert m.servo.position_actual == pytest.approx(300_000, abs=m.cfg.position_window)
    # IP records beyond the limit: the demand stops at it, no fault
    m.write(0x6060, 0, 7)
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    for k in range(20):
        m.push_ip(300_000 + 2000 * k)
        m.on_sync(m.t_us + 50_000)
    assert m.p_demand == 300_000 and m.status_flags()[1]
    assert POSITION_LIMIT not in names(m) and FOLLOWING_ERROR not in names(m)


def test_leaving_the_limits_in_velocity_mode_is_a_position_limit_fault() -> None:
    m = drive(3)
    m.write(0x607D, 2, 100_000)
    m.write(0x60FF, 0, 200_000)
    run(m, 2_000_000)
    limit_events = [e for e in m.events if e.name == POSITION_LIMIT]
    assert len(limit_events) == 1
    assert limit_events[0].value > 100_000 + m.cfg.following_error_window


# ---- profile velocity, mode changes, stops ------------------------------------------------


def test_pv_ramps_reach_target_and_zero_speed() -> None:
    m = drive(3)
    run(m, 50_000)
    assert m.status_flags()[2]  # bit 12: speed = 0
    m.write(0x60FF, 0, 400_000)  # at 50 ms
    ramp = 400_000 / m.cfg.profile_acceleration * 1e6
    t = reached_time(m, 2_000_000)
    assert t is not None
    # inside 0x606D a little before the ramp ends, then 0x606E: within ±2 sub-steps of it
    assert abs(t - 50_000 - ramp - m.cfg.velocity_window_time * 1000) <= 2 * DT
    assert m.servo.velocity == pytest.approx(400_000, abs=m.cfg.velocity_window)
    assert not m.status_flags()[2]
    m.write(0x60FF, 0, 0)
    run(m, m.t_us + 700_000)
    assert m.status_flags()[2] and m.status_flags()[0]


def test_mode_change_while_moving_brakes_first() -> None:
    m = drive(3)
    m.write(0x60FF, 0, 400_000)
    run(m, 1_000_000)
    m.pop_events()
    m.write(0x6060, 0, 1)
    assert m.mode_display == 3  # 0x6061 follows only at rest
    speeds: list[float] = []
    run(m, 2_000_000, lambda ax: speeds.append(ax.v_demand) and False)
    applied = [e for e in m.events if e.name == MODE_APPLIED]
    assert m.mode_display == 1 and applied and applied[0].value == 1
    brake = 400_000 / m.cfg.profile_deceleration * 1e6
    assert applied[0].t_us - 1_000_000 == pytest.approx(brake, abs=DT)
    steps = np.diff([400_000.0, *speeds])
    assert np.all(steps <= 1e-9) and np.all(steps >= -m.cfg.profile_deceleration * DT * 1e-6 - 1)
    assert m.read(0x6061) == 1


@pytest.mark.parametrize(("stop", "decel_field"), [(1, "profile_deceleration"),
                                                   (2, "quick_stop_deceleration")])
def test_stop_ramps_end_in_stop_complete(stop: int, decel_field: str) -> None:
    m = drive(1)
    new_setpoint(m, 3_000_000)
    run(m, 1_500_000)
    v, p0 = m.v_demand, m.p_demand
    decel = getattr(m.cfg, decel_field)
    m.set_drive_state(True, False, stop)
    run(m, 4_000_000, lambda ax: STOP_COMPLETE in names(ax))
    (done,) = [e for e in m.events if e.name == STOP_COMPLETE]
    assert done.value == stop
    # not before the ramp ends; at most 3 sub-steps later for the servo to get inside
    # 0x606F (grid, lag), + 0x6070 for it to stay there
    ramp_end = 1_500_000 + v / decel * 1e6
    window_us = m.cfg.velocity_threshold_time * 1000
    assert ramp_end <= done.t_us <= ramp_end + 3 * DT + window_us
    assert m.p_demand == pytest.approx(p0 + v * v / (2 * decel), abs=1e-6)
    assert m.standstill
    m.set_drive_state(True, False, None)  # quick stop active (5-8): hold
    run(m, m.t_us + 200_000)
    assert m.p_demand == pytest.approx(p0 + v * v / (2 * decel), abs=1e-6)


def test_stop_completes_only_after_the_velocity_stayed_inside_0x606F_for_0x6070() -> None:
    """A joint still swinging when its quick-stop ramp ends (pushed by the other joints: here
    a 25 Hz, 3 kN·m load torque, which swings it about ±7,600 counts/s, past 0x606F = 4,096
    both ways) crosses the threshold at some samples: the stop completes only once |v| has
    stayed ≤ 0x606F for 0x6070 ms, so not before the push ends, and every sample of the
    last 0x6070 ms before completion is inside."""
    m = drive(1)
    new_setpoint(m, 3_000_000)
    run(m, 1_500_000)
    m.set_drive_state(True, False, 2)
    push_end_us, t0 = 3_000_000, m.t_us
    samples: list[tuple[int, float]] = []

    def push(ax: MotionController) -> bool:
        samples.append((ax.t_us, ax.servo.velocity))
        on = ax.t_us < push_end_us
        ax.servo.set_load_torque(3000.0 * math.sin(math.tau * (ax.t_us - t0) / 40_000)
                                 if on else 0.0)
        return STOP_COMPLETE in names(ax)

    run(m, 4_000_000, push)
    (done,) = [e for e in m.events if e.name == STOP_COMPLETE]
    threshold, window_us = m.cfg.velocity_threshold, m.cfg.velocity_threshold_time * 1000
    swinging = [v for t, v in samples if 1_700_000 <= t < push_end_us]
    assert done.t_us >= push_end_us
    assert max(swinging) > threshold and min(swinging) < -threshold  # the case is there
    assert all(abs(v) <= threshold for t, v in samples if t >= done.t_us - window_us)


def test_current_limit_stop_brakes_hardest() -> None:
    m = drive(3)
    m.write(0x60FF, 0, 600_000)
    run(m, 1_500_000)
    m.set_drive_state(True, False, 3)
    run(m, 3_000_000, lambda ax: STOP_COMPLETE in names(ax))
    p = m.servo.params
    hardest = p.torque_constant * m.servo.current_limit / p.inertia / (math.tau / 4096)
    done = next(e for e in m.events if e.name == STOP_COMPLETE)
    assert done.t_us - 1_500_000 <= 600_000 / hardest * 1e6 * 1.5 + 2 * DT


def test_with_the_cia402_state_machine() -> None:
    """The wiring loop: sm decides, motion brakes, STOP_COMPLETE closes the transition."""
    cia402 = pytest.importorskip("drives.cia402")
    sm = cia402.PowerStateMachine()
    sm.self_test_complete()
    m = MotionController(mode=1)

    def apply(cw: int) -> None:
        sm.apply_controlword(cw)
        m.set_drive_state(sm.power_stage_on, sm.operation_enabled, sm.required_stop)
        m.write(0x6040, 0, cw)

    for cw in (0x06, 0x07, 0x0F):
        apply(cw)
    assert sm.state is cia402.State.OPERATION_ENABLED and m.running
    new_setpoint(m, 3_000_000)
    run(m, 1_000_000)
    apply(0x02)  # quick stop, 0x605A = 2: quick-stop ramp then switch on disabled
    assert sm.state is cia402.State.QUICK_STOP_ACTIVE

    def serve(ax: MotionController) -> bool:
        for event in ax.pop_events():
            if event.name == STOP_COMPLETE:
                sm.stop_complete()
                ax.set_drive_state(sm.power_stage_on, sm.operation_enabled, sm.required_stop)
                return True
        return False

    run(m, 3_000_000, serve)
    assert sm.state is cia402.State.SWITCH_ON_DISABLED
    assert not m.servo.powered and m.standstill


# ---- homing -------------------------------------------------------------------------------


@pytest.mark.parametrize("method", [35, 37])
def test_homing_here_sets_the_home_offset(method: int) -> None:
    m = MotionController(ServoAxis(joint_angle=0.01), mode=6)
    m.set_drive_state(True, True)
    m.write(0x6098, 0, method)
    m.write(0x607C, 0, 1234)
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    run(m, 20_000)
    assert m.servo.position_actual == 1234
    b10, _, b12, b13 = m.status_flags()
    assert (b13, b12, b10) == (False, True, True)
    assert m.p_demand == pytest.approx(m.servo.position, abs=1.0)  # nothing moved


@pytest.mark.parametrize("method", [19, 20, 21, 22])
@pytest.mark.parametrize("start_side", [-1, 1])
def test_homing_on_the_switch_edge(method: int, start_side: int) -> None:
    switch = 50_000.0
    start = switch + start_side * 120_000
    m = MotionController(ServoAxis(joint_angle=start * math.tau / (4096 * 16000)), mode=6,
                         home_switch=switch)
    m.set_drive_state(True, True)
    m.write(0x6098, 0, method)
    m.write(0x607C, 0, -500)
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    run(m, 20_000_000, lambda ax: ax.status_flags()[0] and ax.status_flags()[2])
    b10, _, b12, b13 = m.status_flags()
    assert (b13, b12, b10) == (False, True, True)
    # the edge reads the home offset exactly (captured, not sampled)
    assert math.floor(switch + 0.5) + m.servo.offset == -500
    # it stopped just past the edge in the method's final direction
    final_dir = {19: -1, 20: 1, 21: 1, 22: -1}[method]
    zero, acc = m.cfg.homing_speed_zero, m.cfg.homing_acceleration
    overshoot = (m.servo.raw_position - switch) * final_dir
    assert 0 < overshoot <= zero * zero / (2 * acc) + 2 * zero * DT * 1e-6 + 100


@pytest.mark.parametrize(("method", "switch"), [(19, None), (1, 0.0)])
def test_homing_errors(method: int, switch: float | None) -> None:
    m = drive(6, home_switch=switch)
    m.write(0x6098, 0, method)
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    run(m, 20_000)
    b10, _, b12, b13 = m.status_flags()
    assert (b13, b12, b10) == (True, False, True)
    assert HOMING_ERROR in names(m)


# ---- interpolated position ----------------------------------------------------------------


def kink_response_sum(params: ServoParameters, spacing_s: float, horizon_s: float = 1.0,
                      grid_s: float = 5e-5) -> float:
    """max over phase of Σₖ |g(τ + k·spacing)|, g = impulse response of e / p''.

    With velocity feed-forward the error e = p_dem − θ obeys E = (s + β)/D(s) · s²P,
    D = s³ + (ω_v + β)s² + ω_v(Ki + Kp)s + ω_v·Ki·Kp (β = b/J). A demand that is linear
    between kinks of velocity jump ≤ Δv, ``spacing`` apart, has |e| ≤ Δv · this sum.
    Computed here with scipy, apart from the drive's own discretisation; sampled at 50 µs
    (+5 % margin in the callers for the peaks between samples).
    """
    beta = params.viscous_friction / params.inertia
    wv, ki, kp = params.velocity_bandwidth, params.velocity_ki, params.position_kp
    a2, a1, a0 = wv + beta, wv * (ki + kp), wv * ki * kp
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-a0, -a1, -a2]])
    B = np.array([0.0, 0.0, 1.0])
    C = np.array([beta, 1.0, 0.0])
    phi = scipy.linalg.expm(A * grid_s)
    n = round(horizon_s / grid_s)
    g = np.empty(n)
    x = B.copy()
    for j in range(n):
        g[j] = C @ x
        x = phi @ x
    per = round(spacing_s / grid_s)
    usable = n - n % per
    return float(np.abs(g[:usable]).reshape(-1, per).sum(axis=0).max())


def follow_sine(cubic: bool, csp: bool = False) -> tuple[float, float]:
    """Joint on a stream of (1 − cos) set-points 50 ms apart: (max |error| counts, bound)."""
    T_us = 50_000
    T = T_us * 1e-6
    amp, w = 5.0e5, 0.6  # A·ω² = 1.8e5 counts/s²: linear kinks stay inside the current limit
    s = lambda t: amp * (1 - math.cos(w * t))  # noqa: E731
    ds = lambda t: amp * w * math.sin(w * t)  # noqa: E731
    m = drive(8 if csp else 7)
    m.cfg.ip_sub_mode = -1 if cubic else 0
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    worst = 0.0
    fg = m.servo.params.factor_group()
    for k in range(200):  # 10 s
        t_sync = k * T_us
        m.step(t_sync)
        # compare at every sub-step of the last period, in joint radians
        worst = max(worst, abs(fg.joint_rad_to_user(m.servo.joint_angle) - s(t_sync * 1e-6)))
        if csp:
            m.cfg.target_position = round(s((k + 1) * T))
        else:
            assert m.push_ip(s((k + 1) * T), ds((k + 1) * T))
        m.on_sync(t_sync)
        for j in range(1, T_us // DT):
            m.step(t_sync + j * DT)
            t = (t_sync + j * DT) * 1e-6
            worst = max(worst, abs(fg.joint_rad_to_user(m.servo.joint_angle) - s(t)))
    assert IP_UNDERFLOW not in names(m) and FOLLOWING_ERROR not in names(m)
    p = m.servo.params
    a_max = amp * w * w
    if cubic:  # Hermite error + the servo's answer to the sub-step chords (kinks ≤ p''·dt)
        a_h = a_max + amp * w**4 * T * T / 12
        bound = amp * w**4 * T**4 / 384 + 1.05 * a_h * DT * 1e-6 * kink_response_sum(p, DT * 1e-6)
    else:  # linear interpolation error + the servo's answer to kinks ≤ s''·T at each SYNC
        bound = a_max * T * T / 8 + 1.05 * a_max * T * kink_response_sum(p, T)
    if csp:
        bound += 0.5  # targets are integers
    return worst, bound


@pytest.mark.parametrize("cubic", [False, True], ids=["linear", "cubic"])
def test_ip_follows_a_sine_within_the_derived_bound(cubic: bool) -> None:
    worst, bound = follow_sine(cubic)
    assert worst <= bound
    assert worst > 0.2 * bound  # the bound is not vacuous: it is the right size


def test_csp_follows_a_sine_within_the_derived_bound() -> None:
    worst, bound = follow_sine(cubic=False, csp=True)
    assert worst <= bound


def test_ip_underflow_and_overflow_at_the_exact_record() -> None:
    m = drive(7)
    for k in range(16):
        assert m.push_ip(100 * k)
    assert m.ip.fill == 16 and not m.events
    assert not m.push_ip(1600)  # the 17th
    (over,) = m.pop_events()
    assert over.name == IP_OVERFLOW and over.value == 1600 and m.ip.fill == 16
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    assert m.status_flags()[2]  # bit 12: IP active
    for k in range(16):
        m.on_sync((k + 1) * 50_000)
    assert not m.events and m.ip.fill == 0
    m.on_sync(17 * 50_000)  # the first SYNC without a record
    m.on_sync(18 * 50_000)  # still empty: the same spell, no new event
    assert names(m) == [IP_UNDERFLOW] and m.pop_events()[0].t_us == 17 * 50_000
    m.push_ip(2000)
    m.on_sync(19 * 50_000)
    m.on_sync(20 * 50_000)
    assert names(m) == [IP_UNDERFLOW]  # a new spell after a consumed record
    # a smaller buffer (0x60C4:2) overflows earlier; 0x60C4:6 = 0 clears and locks it
    m.write(0x60C4, 2, 4)
    m.pop_events()
    assert all(m.push_ip(k) for k in range(4)) and not m.push_ip(4)
    assert names(m) == [IP_OVERFLOW]
    m.write(0x60C4, 6, 0)
    assert m.ip.fill == 0 and not m.push_ip(1) and m.read(0x60C4, 6) == 0
    m.write(0x60C4, 6, 1)
    assert m.push_ip(1) and m.read(0x60C4, 1) == 16 and m.read(0x60C4, 2) == 4
    with pytest.raises(ValueError):
        m.write(0x60C4, 2, 17)


def test_ip_records_wait_until_bit_4_and_period_from_0x60c2() -> None:
    m = drive(7)
    m.write(0x60C2, 1, 20)  # 20 ms
    m.push_ip(20_000)
    m.on_sync(50_000)
    assert m.ip.fill == 1 and not m.status_flags()[2]  # bit 4 clear: nothing consumed
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    m.on_sync(100_000)
    m.step(110_000)
    assert m.p_demand == pytest.approx(10_000)  # half of the 20 ms period
    m.step(125_000)
    assert m.p_demand == pytest.approx(20_000)  # held after the period


# ---- cyclic synchronous velocity / torque ---------------------------------------------------


def test_csv_tracks_target_velocity() -> None:
    m = drive(9)
    for k in range(1, 21):
        m.write(0x60FF, 0, 300_000 if k < 12 else -150_000)
        m.on_sync(k * 50_000)
        if k in (11, 20):
            m.step((k + 1) * 50_000 - 1)
            target = 300_000 if k < 12 else -150_000
            assert m.servo.velocity == pytest.approx(target, rel=0.01)
    assert m.status_flags()[2]  # following target


def test_cst_applies_target_torque() -> None:
    m = drive(10)
    m.write(0x6071, 0, 300)  # 300 ‰ of the rated torque
    m.on_sync(0)
    m.step(100_000)
    p = m.servo.params
    accel = p.torque_constant * 0.3 * p.rated_current / p.inertia
    beta = p.viscous_friction / p.inertia
    w = accel / beta * (1 - math.exp(-beta * 0.1))
    assert m.servo.velocity * math.tau / 4096 == pytest.approx(w, rel=1e-9)
    assert m.read(0x6077) == 300 and m.status_flags()[2]
    m.write(0x6071, 0, 99_999)  # capped by 0x6072
    m.on_sync(100_000)
    m.step(110_000)
    assert m.read(0x6077) == m.cfg.max_torque


def test_pt_ramps_torque_with_the_slope() -> None:
    m = drive(4)
    m.write(0x6071, 0, 500)
    m.write(0x6087, 0, 1000)  # ‰/s
    m.step(250_000)
    assert m.read(0x6077) == 250
    m.step(600_000)
    assert m.read(0x6077) == 500 and m.status_flags()[0]


# ---- objects, power, determinism ----------------------------------------------------------


def test_objects_read_and_write() -> None:
    m = drive(1)
    assert m.write(0x6081, 0, 1234) and m.cfg.profile_velocity == 1234
    assert not m.write(0x1017, 0, 100)
    assert m.read(0x6081) == 1234
    assert m.read(0x6091, 1) == 16000 and m.read(0x608F, 1) == 4096
    assert m.read(0x6092, 1) == 4096 * 16000  # feed = increments per joint rev: factor 1
    assert m.read(0x6061) == 1 and m.read(0x6075) == 4000
    m.write(0x6073, 0, 1000)
    assert m.read(0x6073) == 1000
    assert set(MotionConfig.OD.values()) <= set(MotionConfig.__dataclass_fields__)
    with pytest.raises(ValueError):
        m.write(0x6060, 0, 2)  # velocity mode (vl) is not supported
    with pytest.raises(KeyError):
        m.read(0x1000)


def test_power_off_coasts_and_reports_no_bits() -> None:
    m = drive(3)
    m.write(0x60FF, 0, 400_000)
    run(m, 1_000_000)
    m.set_drive_state(False, False)
    v0 = m.servo.velocity
    run(m, 1_100_000)
    assert 0 < m.servo.velocity < v0 and m.status_flags() == (False, False, False, False)
    assert m.v_demand == m.servo.velocity  # demand follows the coasting axis


def scenario() -> list[tuple[float, ...]]:
    m = drive(7)
    m.cfg.ip_sub_mode = -1
    m.write(0x6040, 0, ENABLE | NEW_SETPOINT)
    trace: list[tuple[float, ...]] = []
    for k in range(60):
        t = k * 50_000
        m.servo.set_load_torque(200.0 * math.sin(k / 7))
        if k % 9:
            m.push_ip(3e4 * math.sin(k / 5), 3e4 / 5 / 0.05 * math.cos(k / 5))
        if k == 40:
            m.write(0x6040, 0, ENABLE | NEW_SETPOINT | HALT)
        m.on_sync(t)
        trace.append((m.servo.position, m.servo.velocity, m.servo.current, m.p_demand,
                      m.servo.temperature, m.status_bits(), len(m.events)))
    m.set_drive_state(True, False, 2)
    run(m, 4_000_000)
    trace.append(tuple(float(hash(e)) for e in m.events))
    return trace


def test_same_inputs_give_identical_outputs() -> None:
    assert scenario() == scenario()


# ---- manufacturer objects: motor stuck, thermal; the EDS defaults -------------------------


def test_motor_stuck_after_0x2f08() -> None:
    m = drive(3)
    m.write(0x6065, 0, 0xFFFFFFFF)  # no following error in PV anyway; keep it quiet
    m.servo.blocked = True
    m.write(0x60FF, 0, 200_000)
    run(m, 2_000_000, lambda ax: bool(ax.events))
    (event,) = m.pop_events()
    assert event.name == "motor_stuck" and event.value >= m.cfg.motor_stuck_current
    # the current passes 0x2F06 during the ramp's first sub-steps; + 0x2F08 = 500 ms
    assert 500_000 <= event.t_us <= 500_000 + 10 * DT
    m.write(0x2F08, 0, 0)  # 0 = detection off
    m.servo.blocked = False
    run(m, 2_500_000)
    assert not m.events


def test_thermal_objects_act_at_run_time() -> None:
    m = drive(4)
    m.write(0x2F04, 0, 2)  # time constant 2 s
    m.write(0x2F05, 0, 40)  # +40 K at the rated current
    m.write(0x2F01, 0, 50)  # fault threshold
    m.write(0x2F02, 0, 45)  # warning threshold
    m.servo.blocked = True
    m.write(0x6071, 0, 1000)  # the rated current: 25 + 40 = 65 °C in the end
    m.write(0x6087, 0, 1_000_000)
    run(m, 10_000_000, lambda ax: "over_temperature" in names(ax))
    crossing = -2.0 * math.log((65 - 50) / 40)  # s, from 25 °C toward 65 °C
    event = next(e for e in m.events if e.name == "over_temperature")
    assert abs(event.t_us * 1e-6 - crossing) <= 0.02
    assert m.warning and m.read(0x2F00) == 50


def test_defaults_of_the_elmo_eds_load() -> None:
    from pathlib import Path

    import canopen

    import drives

    eds = Path(drives.__file__).parent / "data" / "elmo_gold.eds"
    if not eds.exists():
        pytest.skip("drives/data/elmo_gold.eds not written yet")
    od = canopen.import_od(str(eds))
    values: dict[tuple[int, int], int] = {}
    for key in (*MotionController.CONFIG_OBJECTS, (0x608F, 1), (0x608F, 2), (0x6091, 1),
                (0x6091, 2), (0x6075, 0)):
        try:
            entry = od[key[0]] if key[1] == 0 and not hasattr(od[key[0]], "subindices") \
                else od[key[0]][key[1]]
        except KeyError:
            continue
        if entry.default is not None:
            values[key] = int(entry.default)
    params = ServoParameters.from_objects(values)
    assert params.encoder_increments == values.get((0x608F, 1), params.encoder_increments)
    assert params.gear_motor_revs == values.get((0x6091, 1), params.gear_motor_revs)
    m = MotionController(ServoAxis(params))
    m.load_objects(values)
    for key, value in values.items():
        if key in MotionConfig.OD:
            assert m.read(*key) == value
