"""The docking environment: envelope, seat, latch, lift-off, T(L), energy, determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from plant_rig import pose_in_adapter_frame

from hil.plant.docking import (
    DockingEnvironment,
    DockingParameters,
    lever_arm_matrix,
)

BASE = DockingParameters()  # Fig. 8 numbers, adapter at the base origin, n = +z
# Reel stopped, compliance dampers off, a 10 N/mm cable (round numbers for the mechanics).
STATIC = replace(
    BASE,
    tighten_speed=0.0,
    lateral_damping=0.0,
    tilt_damping=0.0,
    roll_damping=0.0,
    cable_stiffness=1.0e4,
)


def one_step(params: DockingParameters, pose: np.ndarray):
    env = DockingEnvironment(params)
    return env, env.step(0, pose)


# ----------------------------------------------------------------------------- capture
@given(
    radius=st.floats(0.0, 0.1),
    direction=st.floats(0.0, 2 * math.pi),
    gap=st.floats(-0.1, 0.6),
    tilt=st.floats(0.0, math.radians(10.0)),
    tilt_direction=st.floats(0.0, 2 * math.pi),
    roll=st.floats(-math.pi, math.pi),
)
def test_capture_exactly_inside_the_envelope(
    radius: float, direction: float, gap: float, tilt: float, tilt_direction: float, roll: float
) -> None:
    p = BASE
    # Stay clear of the boundaries by more than the round-off of building the pose (1e-15).
    assume(abs(radius - p.capture_radius) > 1e-9 and abs(gap) > 1e-9)
    assume(abs(gap - p.capture_axial) > 1e-9)
    assume(abs(tilt - math.radians(p.capture_angle_deg)) > 1e-9)
    lateral = (radius * math.cos(direction), radius * math.sin(direction))
    pose = pose_in_adapter_frame(p, lateral, gap, tilt, tilt_direction, roll)
    _, sample = one_step(p, pose)
    inside = (
        radius <= p.capture_radius
        and 0.0 <= gap <= p.capture_axial
        and tilt <= math.radians(p.capture_angle_deg)
    )
    assert sample.captured is inside
    assert sample.lateral_offset == pytest.approx(radius, abs=1e-12)
    assert sample.gap == pytest.approx(gap, abs=1e-12)
    if not inside:
        assert sample.wrench_sensor == (0.0,) * 6


def test_capture_happens_on_entering_and_is_sticky() -> None:
    env = DockingEnvironment(BASE)
    heights = [0.5, 0.4, 0.31, 0.29, 0.5]  # enters below 0.3 m, then backs out
    captured = [
        env.step(i * 50_000, pose_in_adapter_frame(BASE, gap=h)).captured
        for i, h in enumerate(heights)
    ]
    assert captured == [False, False, False, True, True]
    assert env.last is not None and env.last.capture_us == 3 * 50_000
    env.release()
    assert not env.step(5 * 50_000, pose_in_adapter_frame(BASE, gap=0.5)).captured


# ----------------------------------------------------------------------------- cable in the env
def test_cable_taut_at_capture_then_k_times_reeled_in_length() -> None:
    env = DockingEnvironment(BASE)
    pose = pose_in_adapter_frame(BASE, gap=0.2)
    first = env.step(0, pose)
    assert first.captured and first.cable_tension == 0.0
    assert first.cable_length == pytest.approx(BASE.reel_depth + 0.2)
    later = env.step(10_000_000, pose)  # effector held, 10 s of reeling at 4 mm/s
    assert later.cable_tension == pytest.approx(BASE.cable_stiffness * 0.004 * 10.0, rel=1e-9)
    assert later.wrench_sensor[2] == pytest.approx(later.cable_tension, rel=1e-12)


def test_slack_cable_gives_no_force() -> None:
    params = replace(STATIC, cable_initial_length=0.5)  # longer than the 0.3 m path
    _, sample = one_step(params, pose_in_adapter_frame(params, gap=0.2))
    assert sample.captured and sample.cable_tension == 0.0
    assert sample.wrench_sensor == pytest.approx((0.0,) * 6, abs=1e-12)


# ----------------------------------------------------------------------------- seat and latch
def test_seat_force_after_full_pull_in() -> None:
    env = DockingEnvironment(STATIC)
    env.step(0, pose_in_adapter_frame(STATIC, gap=0.01))
    pressed = env.step(50_000, pose_in_adapter_frame(STATIC, gap=-0.003))
    assert pressed.latched and pressed.latch_us is not None
    assert pressed.cable_tension == 0.0  # de-tensioned at the latch (release_cable_on_latch)
    assert pressed.seat_force == pytest.approx(STATIC.seat_stiffness * 0.003)
    assert pressed.wrench_sensor[2] == pytest.approx(-STATIC.seat_stiffness * 0.003)
    # Latched: the seat is two-sided, pulling back 2 mm gives a latch tension.
    pulled = env.step(100_000, pose_in_adapter_frame(STATIC, gap=0.002))
    assert pulled.latched and pulled.seat_force == pytest.approx(-STATIC.seat_stiffness * 0.002)


def test_seat_is_one_sided_and_no_latch_outside_the_latch_tolerance() -> None:
    params = replace(STATIC, cable_initial_length=0.1 + 0.01 - 0.02)  # 20 mm stretched
    off = (0.02, 0.0)  # inside capture (50 mm), outside the latch tolerance (10 mm)
    env = DockingEnvironment(params)
    assert env.step(0, pose_in_adapter_frame(params, off, gap=0.01)).captured
    pressed = env.step(50_000, pose_in_adapter_frame(params, off, gap=-0.003))
    assert not pressed.latched
    assert pressed.seat_force == pytest.approx(params.seat_stiffness * 0.003)
    assert pressed.cable_tension == pytest.approx(params.cable_stiffness * (0.02 - 0.013))
    lifted = env.step(100_000, pose_in_adapter_frame(params, off, gap=0.002))
    assert lifted.seat_force == 0.0


def test_lever_arm_is_the_measured_distance() -> None:
    env = DockingEnvironment(BASE)
    for i, gap in enumerate((0.2, 0.15, 0.1, 0.05)):
        sample = env.step(i * 1_000_000, pose_in_adapter_frame(BASE, gap=gap))
        assert sample.lever_arm == pytest.approx(BASE.effector_length + gap, abs=1e-12)


# ----------------------------------------------------------------------------- lift-off
@given(st.floats(-1.0, 1.0))
def test_lift_off_exactly_above_the_weight(excess: float) -> None:
    assume(abs(excess) > 1e-6)
    p = STATIC
    gap = 0.05
    stretch = (p.adapter_weight + excess) / p.cable_stiffness
    params = replace(p, cable_initial_length=p.reel_depth + gap - stretch)
    env = DockingEnvironment(params)
    pose = pose_in_adapter_frame(params, gap=gap)
    first = env.step(0, pose)
    assert first.cable_tension == pytest.approx(p.adapter_weight + excess, abs=1e-7)
    second = env.step(50_000, pose)
    assert second.adapter_airborne is (excess > 0.0)
    assert (second.lift_off_us is not None) is (excess > 0.0)
    assert (second.adapter_lift > 0.0) is (excess > 0.0)


def test_lifted_adapter_shortens_the_cable_and_lands_again() -> None:
    """1500 N on a 1200 N adapter: it rises to twice the 30 mm static stretch difference
    (a mass released on a spring), never reaching the effector 100 mm above, and falls."""
    p = replace(STATIC, cable_initial_length=STATIC.reel_depth + 0.1 - 0.15)
    env = DockingEnvironment(p)
    pose = pose_in_adapter_frame(p, gap=0.1)
    samples = [env.step(i * 10_000, pose) for i in range(150)]
    assert max(s.adapter_lift for s in samples) == pytest.approx(2 * 0.03, rel=0.01)
    assert not any(s.latched for s in samples)
    # Undamped, it swings back down to the floor (touching it at zero speed) and up again.
    apex = max(range(len(samples)), key=lambda i: samples[i].adapter_lift)
    assert min(s.adapter_lift for s in samples[apex:]) < 1e-3


# ----------------------------------------------------------------------------- T(L)
@pytest.mark.parametrize(
    ("axes", "x_sign", "lever_sign"), [("tool", 1.0, -1.0), ("flipped", -1.0, 1.0)]
)
def test_sensor_wrench_by_hand(axes: str, x_sign: float, lever_sign: float) -> None:
    """Tool straight down at height h over an adapter shifted by dx: worked by hand.

    Tool axes R_t = diag(1, −1, −1). The contact point is the foot of the adapter centre on
    the tool axis, (0, 0, 0), so L = h. Environment force on the effector (base): lateral
    spring +k·dx in x, cable −T in z, i.e. (k·dx, 0, T) in tool axes; about the sensor origin
    r = (0, 0, −h) (base) gives the moment (0, −h·k·dx, 0) (base) = (0, h·k·dx, 0) (tool).

    "tool": reading = that wrench in tool axes, (k·dx, 0, T | 0, h·k·dx, 0) = T(−L)·contact.
    "flipped": axes R_t·Rx(π) = base axes, reading = its negative, (−k·dx, 0, T | 0, h·k·dx,
    0) = T(L)·contact with SPEC's matrix as printed.
    """
    dx, h, stretch = 0.004, 0.6, 0.01
    p = replace(STATIC, adapter_position=(dx, 0.0, 0.0), sensor_axes=axes)
    gap = h - p.effector_length
    p = replace(p, cable_initial_length=p.reel_depth + gap - stretch)
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (0.0, 0.0, h)
    _, s = one_step(p, pose)
    k_dx, tension = p.lateral_stiffness * dx, p.cable_stiffness * stretch
    assert s.lever_arm == pytest.approx(h)
    assert s.wrench_contact == pytest.approx((x_sign * k_dx, 0.0, tension, 0.0, 0.0, 0.0))
    assert s.wrench_sensor == pytest.approx((x_sign * k_dx, 0.0, tension, 0.0, h * k_dx, 0.0))
    np.testing.assert_allclose(
        lever_arm_matrix(lever_sign * h) @ np.array(s.wrench_contact),
        s.wrench_sensor,
        rtol=1e-14,
        atol=1e-12,
    )


@pytest.mark.parametrize("axes", ["tool", "flipped"])
@given(
    x=st.floats(-0.04, 0.04),
    y=st.floats(-0.04, 0.04),
    gap=st.floats(1e-6, 0.25),
    tilt=st.floats(0.0, math.radians(4.5)),
    direction=st.floats(0.0, 2 * math.pi),
    roll=st.floats(-0.3, 0.3),
    sensor_roll=st.floats(-180.0, 180.0),
)
def test_sensor_wrench_is_rigid_body_statics(
    axes: str,
    x: float,
    y: float,
    gap: float,
    tilt: float,
    direction: float,
    roll: float,
    sensor_roll: float,
) -> None:
    """The T(±L) shortcut equals r × F about the sensor for any misalignment and sensor roll:
    the contact point lies on the sensor axis, at −L·z_S ("flipped") or +L·z_S ("tool")."""
    assume(math.hypot(x, y) < 0.049)
    p = replace(
        STATIC,
        sensor_axes=axes,
        sensor_roll_deg=sensor_roll,
        adapter_rpy_deg=(10.0, -20.0, 30.0),
        adapter_position=(1.0, 2.0, -0.5),
        cable_initial_length=0.0,
    )
    pose = pose_in_adapter_frame(p, (x, y), gap, tilt, direction, roll)
    env, s = one_step(p, pose)
    assert s.captured
    r = np.array(s.contact_point) - pose[:3, 3]
    sign = -1.0 if axes == "flipped" else 1.0
    f, m = sign * np.array(s.force_base), sign * np.array(s.moment_base)
    c, sn = math.cos(math.radians(sensor_roll)), math.sin(math.radians(sensor_roll))
    mount = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    if axes == "flipped":
        mount = np.diag([1.0, -1.0, -1.0]) @ mount
    rot_s = pose[:3, :3] @ mount
    expected = np.concatenate((f @ rot_s, (m + np.cross(r, f)) @ rot_s))
    scale = 1.0 + float(np.max(np.abs(expected)))
    np.testing.assert_allclose(s.wrench_sensor, expected, atol=1e-12 * scale, rtol=0)
    np.testing.assert_allclose(r, -env.lever_sign * s.lever_arm * rot_s[:, 2], atol=1e-12)


# ----------------------------------------------------------------------------- energy
@pytest.mark.parametrize("substep_us", [0, 1_000])
def test_spring_energy_is_conserved_with_dampers_off_and_anchor_fixed(substep_us: int) -> None:
    """Adapter mass on the cable spring, effector and reel fixed, no dampers.

    Velocity Verlet keeps Q = v² + ω²(1 − (ωh)²/4)·x² exactly (x from the equilibrium), so
    the true energy swings by at most ½·k·A²·(ωh)²/4 / (1 − (ωh)²/4); tolerance = 2× that
    (5 ms: 0.033 J of 200 J; 1 ms: 25× less). Over 10 s, ~14 periods: each one touches the
    floor at the turning point at zero speed, which must not leak energy either.
    """
    stretch0 = 0.2
    p = replace(
        STATIC, cable_initial_length=STATIC.reel_depth + 0.2 - stretch0, substep_us=substep_us
    )
    env = DockingEnvironment(p)
    pose = pose_in_adapter_frame(p, gap=0.2)  # the apex (0.16 m) stays below the effector
    env.step(0, pose)
    e0 = env.energy().total
    omega = math.sqrt(p.cable_stiffness / p.adapter_mass)
    h = env.substep_us * 1e-6
    amplitude = stretch0 - p.adapter_weight / p.cable_stiffness
    wh2 = (omega * h) ** 2 / 4
    tolerance = 2 * 0.5 * p.cable_stiffness * amplitude**2 * wh2 / (1 - wh2)
    worst = 0.0
    airborne = 0
    for i in range(1, 201):
        env.step(i * 50_000, pose)
        airborne += env.adapter_airborne
        worst = max(worst, abs(env.energy().total - e0))
    assert airborne > 150
    assert worst <= tolerance
    assert worst > 0.0  # it is an integration, not a closed form
    assert tolerance < 2e-4 * e0


# ----------------------------------------------------------------------------- parameters
def test_substep_is_derived_from_the_stiffest_spring_on_the_adapter() -> None:
    m = BASE.adapter_mass
    limit = 2.0 / math.sqrt((BASE.cable_stiffness + BASE.seat_stiffness) / m)
    assert BASE.max_stable_substep_s() == pytest.approx(limit)
    assert DockingEnvironment(BASE).substep_us == 5_000  # ω = 15.7 rad/s: ω·h = 0.078
    stiff = replace(BASE, seat_stiffness=1.0e5)  # 100 N/mm seat + 20 N/mm cable
    assert stiff.max_stable_substep_s() == pytest.approx(0.0638, abs=1e-4)  # 120 N/mm total
    assert DockingEnvironment(stiff).substep_us == 2_500  # ω = 31.3 rad/s: ω·h = 0.078
    with pytest.raises(ValueError, match="stability limit"):
        replace(stiff, substep_us=70_000)


def test_bad_parameters_name_the_key() -> None:
    with pytest.raises(ValueError, match=r"docking\.cable_stiffness"):
        DockingParameters.from_mapping({"cable_stiffness": -1.0})
    with pytest.raises(ValueError, match=r"unknown key.*cable_stifness"):
        DockingParameters.from_mapping({"cable_stifness": 1.0})
    with pytest.raises(ValueError, match="sensor_axes: expected one of tool, flipped"):
        DockingParameters.from_mapping({"sensor_axes": "ati"})
    with pytest.raises(ValueError, match="adapter_position"):
        DockingParameters.from_mapping({"adapter_position": [0, 0]})
    assert DockingParameters.from_mapping(BASE.to_mapping()) == BASE


def test_time_must_not_go_back() -> None:
    env = DockingEnvironment(BASE)
    pose = pose_in_adapter_frame(BASE, gap=0.2)
    env.step(100_000, pose)
    with pytest.raises(ValueError, match="time went back"):
        env.step(50_000, pose)


# ----------------------------------------------------------------------------- determinism
def _scripted_run(params: DockingParameters) -> list:
    env = DockingEnvironment(params)
    out = []
    for i in range(400):
        t = i * 0.05
        pose = pose_in_adapter_frame(
            params,
            (0.004 * math.sin(t), 0.002 * math.cos(0.7 * t)),
            gap=0.2 - 0.012 * t,
            tilt=math.radians(1.0 + math.sin(t)),
            tilt_direction=0.3 * t,
            roll=0.01 * math.sin(2 * t),
        )
        out.append(env.step(i * 50_000 + (i % 3), pose))  # uneven steps on purpose
    return out


def test_same_inputs_give_the_same_samples() -> None:
    params = replace(
        BASE,
        seat_damping=300.0,
        cable_damping=100.0,
        adapter_damping=50.0,
        latch_angle_tolerance_deg=3.0,
    )
    first, second = _scripted_run(params), _scripted_run(params)
    assert first == second
    assert any(s.latched for s in first) and any(abs(s.wrench_sensor[4]) > 0 for s in first)
