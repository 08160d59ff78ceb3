"""Servo physics of the emulated Elmo axis: integration, limits, thermal model, factor group."""

from __future__ import annotations

import functools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drives.servo import POSITION, TORQUE, VELOCITY, FactorGroup, ServoAxis, ServoParameters

P = ServoParameters()
K = math.tau / P.encoder_increments  # motor rad per count


def powered(params: ServoParameters = P, **kw: float) -> ServoAxis:
    axis = ServoAxis(params, **kw)
    axis.set_power(True)
    return axis


AMP, W = 1.0e5, math.tau * 0.5


def smooth_demand(t: float) -> float:
    """1 − cos: zero initial velocity, peak 3.1e5 counts/s, 9.9e5 counts/s², no limit hit."""
    return AMP * (1 - math.cos(W * t))


@functools.cache
def reference_run(t_end: float = 1.0, h: float = 2e-6, every_us: int = 10000
                  ) -> dict[int, float]:
    """Independent check: explicit Euler of the continuous cascaded loop at 2 µs."""
    demand = smooth_demand
    J, kt, b = P.inertia, P.torque_constant, P.viscous_friction
    kv, ki, kp = P.velocity_kv, P.velocity_ki, P.position_kp
    th = w = z = 0.0
    out: dict[int, float] = {}
    every = round(every_us * 1e-6 / h)
    for j in range(round(t_end / h)):
        t = j * h
        pd, vf = demand(t) * K, (demand(t + h) - demand(t)) / h * K
        ev = vf + kp * (pd - th) - w
        i = kv * (ev + ki * z)
        z += ev * h
        w += (kt * i - b * w) / J * h
        th += w * h
        if (j + 1) % every == 0:
            out[round((j + 1) * h * 1e6)] = th / K
    return out


# ---- factor group ------------------------------------------------------------------------


@given(st.integers(-(2**31), 2**31 - 1))
def test_counts_to_rad_and_back_is_exact(counts: int) -> None:
    fg = P.factor_group()
    assert fg.joint_rad_to_counts(fg.user_to_joint_rad(counts)) == counts


@given(st.floats(-20.0, 20.0, allow_nan=False))
def test_rad_to_counts_and_back_within_half_a_count(rad: float) -> None:
    fg = P.factor_group()
    half_count = math.tau / fg.increments_per_joint_rev / 2
    assert abs(fg.user_to_joint_rad(fg.joint_rad_to_counts(rad)) - rad) <= half_count * (1 + 1e-9)


@given(
    st.integers(1, 1 << 20), st.integers(1, 8), st.integers(1, 100_000), st.integers(1, 64),
    st.integers(1, 10**9), st.integers(1, 64), st.floats(-1e6, 1e6, allow_nan=False),
)
def test_factor_group_general_factor(enc: int, mrev: int, gm: int, gs: int, feed: int,
                                     frev: int, user: float) -> None:
    """0x608F/0x6091/0x6092: internal = user · factor, and joint angle agrees both ways."""
    fg = FactorGroup(enc, mrev, gm, gs, feed, frev)
    factor = (enc / mrev) * (gm / gs) / (feed / frev)
    assert fg.position_factor == pytest.approx(factor, rel=1e-12)
    internal = fg.user_to_internal(user)
    assert fg.internal_to_user(internal) == pytest.approx(user, rel=1e-12, abs=1e-9)
    via_internal = internal * math.tau / fg.increments_per_joint_rev
    assert fg.user_to_joint_rad(user) == pytest.approx(via_internal, rel=1e-12, abs=1e-15)
    assert fg.joint_rad_to_user(fg.user_to_joint_rad(user)) == pytest.approx(user, rel=1e-12,
                                                                               abs=1e-9)


def test_default_factor_is_one_count_per_increment() -> None:
    fg = P.factor_group()
    assert fg.position_factor == 1.0
    assert fg.increments_per_joint_rev == 4096 * 16000
    assert P.gear_ratio == 16000  # 160 planetary × 100 harmonic


def test_joint_angle_and_counts_agree() -> None:
    axis = ServoAxis(joint_angle=0.3)
    assert axis.joint_angle == pytest.approx(0.3)
    assert axis.position_actual == P.factor_group().joint_rad_to_counts(0.3)


# ---- integration --------------------------------------------------------------------------


@pytest.mark.parametrize("dt_us", [1000, 5000, 10000])
def test_exact_discretisation_matches_fine_reference(dt_us: int) -> None:
    """A smooth demand inside the limits, against 2 µs Euler of the same continuous loop.

    The servo sees the demand as linear inside each sub-step (velocity feed-forward =
    chord slope), which differs from the true demand by at most a·dt²/8; the loop passes
    that through at most ~twice (the demand error and its ff), so the bound is a·dt²/4,
    plus 0.5 count for the reference's own Euler error.
    """
    ref = reference_run()
    axis = powered(ServoParameters(dt_us=dt_us))
    worst = 0.0
    for t_us in range(dt_us, 1_000_001, dt_us):
        axis.step(t_us, smooth_demand(t_us * 1e-6))
        if t_us in ref:
            worst = max(worst, abs(axis.position - ref[t_us]))
    assert worst <= AMP * W * W * (dt_us * 1e-6) ** 2 / 4 + 0.5


def test_steady_ramp_has_no_following_error() -> None:
    """Velocity feed-forward + PI: a constant-velocity demand is followed exactly."""
    axis = powered()
    v = 300_000.0
    for t_us in range(5000, 1_000_001, 5000):
        axis.step(t_us, v * t_us * 1e-6)
    assert axis.position == pytest.approx(v, abs=1e-3)
    assert axis.velocity == pytest.approx(v, rel=1e-6)


def test_step_between_grid_points_splits_into_substeps() -> None:
    """One long call = the sub-steps with the demand interpolated linearly."""
    a, b = powered(), powered()
    a.step(5000, 0.0)
    b.step(5000, 0.0)
    a.step(17_345, 1000.0)
    for t in (10000, 15000):
        b.step(t, 1000.0 * (t - 5000) / 12_345)
    b.step(17_345, 1000.0)
    assert a.position == pytest.approx(b.position, abs=1e-9)
    with pytest.raises(ValueError):
        a.step(10_000, 0.0)


def test_torque_mode_accelerates_as_kt_i_over_j() -> None:
    axis = powered()
    axis.step(100_000, 500.0, TORQUE)  # 500 ‰ of rated current = 2 A
    i = 0.5 * P.rated_current
    a = P.torque_constant * i / P.inertia
    beta = P.viscous_friction / P.inertia
    t = 0.1
    w_expected = a / beta * (1 - math.exp(-beta * t))
    assert axis.velocity * K == pytest.approx(w_expected, rel=1e-9)
    assert axis.current_actual == 500 and axis.torque_actual == 500


def test_power_off_coasts_with_friction_and_load() -> None:
    axis = powered()
    for t in range(5000, 505_000, 5000):
        axis.step(t, 400_000.0, VELOCITY)
    w0 = axis.velocity
    axis.set_power(False)
    axis.step(axis.t_us + 1_000_000, 0.0)
    beta = P.viscous_friction / P.inertia
    assert axis.velocity == pytest.approx(w0 * math.exp(-beta * 1.0), rel=1e-9)
    assert axis.current == 0.0
    load = ServoAxis()
    load.set_load_torque(100.0)  # N·m at the joint, the power stage off
    load.step(100_000)
    assert load.joint_velocity > 0 and load.joint_angle > 0


def test_blocked_joint_saturates_the_current_and_does_not_move() -> None:
    axis = powered()
    axis.blocked = True
    for t in range(5000, 205_000, 5000):
        axis.step(t, 1e5 * t * 1e-6 * 10)
    assert axis.position == 0.0 and axis.velocity == 0.0
    assert abs(axis.current) == pytest.approx(axis.current_limit)
    assert axis.current_limited


@given(
    bandwidth=st.floats(150.0, 600.0),
    load_inertia=st.floats(0.0, 2.0e4),
    limit=st.integers(300, 3000),
    load=st.floats(-0.5, 0.5),
    target=st.floats(-2e6, 2e6),
    dt_us=st.sampled_from([2500, 5000, 10000]),
    velocity_mode=st.booleans(),
)
def test_current_and_speed_limits_hold(bandwidth: float, load_inertia: float, limit: int,
                                       load: float, target: float, dt_us: int,
                                       velocity_mode: bool) -> None:
    """Position or velocity steps under a load: |i| ≤ 0x6073 always; speed ≤ 0x6080 + margin.

    The speed margin is derived, not tuned: 2 % for the PI loop's own overshoot, plus the
    droop of the velocity loop under the load while its integrator is still frozen from
    the acceleration at the current limit, Δω = τ_load / (kt·Kv). The load stays below
    half the motor's torque at the current limit (a load the motor cannot hold drives
    the joint past any speed limit: that is physics, not a drive fault).
    """
    params = ServoParameters.tuned(bandwidth, load_inertia=load_inertia, dt_us=dt_us,
                                   max_current_permille=limit)
    axis = powered(params)
    motor_load = load * params.torque_constant * axis.current_limit  # N·m at the motor
    axis.set_load_torque(motor_load * params.gear_ratio)
    droop = abs(motor_load) / (params.torque_constant * params.velocity_kv) / K  # counts/s
    vmax = params.max_speed_counts * 1.02 + droop
    kind = VELOCITY if velocity_mode else POSITION
    demand = target * 0.6 if velocity_mode else target
    saw_limit = False
    for t in range(dt_us, 200_001, dt_us):
        axis.step(t, demand, kind)
        assert abs(axis.current) <= axis.current_limit * (1 + 1e-12)
        assert abs(axis.current_actual) <= limit
        assert abs(axis.velocity) <= vmax
        saw_limit |= axis.current_limited
    # from rest the first sub-step starts at i₀ = Kv·v_cmd₀ (v_cmd₀ = the velocity step, or
    # Kp·error capped at 0x6080): beyond the limit, the limit must have been reported
    vcap = params.max_speed_counts
    v_cmd0 = min(abs(demand) if velocity_mode else params.position_kp * abs(target), vcap)
    if params.velocity_kv * v_cmd0 * K > axis.current_limit * 1.001:
        assert saw_limit


def test_speed_limit_of_a_large_step() -> None:
    axis = powered()
    peak = 0.0
    for t in range(5000, 1_000_001, 5000):
        axis.step(t, 1e6)
        peak = max(peak, axis.velocity)
    assert axis.speed_limited or axis.position == pytest.approx(1e6, abs=1)
    assert P.max_speed_counts * 0.99 <= peak <= P.max_speed_counts * 1.005


# ---- thermal ------------------------------------------------------------------------------


def test_temperature_first_order_and_over_temperature_flag() -> None:
    params = ServoParameters(thermal_time_constant=2.0, over_temperature=60.0)
    axis = powered(params)
    i = params.rated_current * 2.0  # 2000 ‰ = the current limit
    t_inf = params.ambient_temperature + params.heating_resistance * i * i \
        * params.thermal_resistance
    first_hot = None
    for t in range(5000, 10_000_001, 5000):
        axis.blocked = True  # hold the current without moving
        axis.step(t, 2000.0, TORQUE)
        expected = t_inf + (params.ambient_temperature - t_inf) * math.exp(-t * 1e-6 / 2.0)
        assert axis.temperature == pytest.approx(expected, rel=1e-9)
        if axis.over_temperature and first_hot is None:
            first_hot = t
    # analytic crossing time of 60 °C, resolved to one sub-step
    crossing = -2.0 * math.log((t_inf - 60.0) / (t_inf - params.ambient_temperature))
    assert first_hot is not None
    assert 0 <= first_hot * 1e-6 - crossing < 0.005
    axis.step(axis.t_us + 30_000_000, 0.0, TORQUE)  # cool down
    assert not axis.over_temperature


def test_homing_offset_shifts_counts_not_the_joint() -> None:
    axis = ServoAxis(joint_angle=0.1)
    before = axis.joint_angle
    delta = axis.set_position_actual(1234)
    assert axis.position_actual == 1234
    assert axis.offset == delta
    assert axis.joint_angle == before


def test_parameters_are_validated() -> None:
    with pytest.raises(ValueError):
        ServoParameters(torque_constant=0.0)
    with pytest.raises(TypeError):
        ServoParameters(dt_us=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        powered().set_current_limit(0)


def test_the_default_joint_inertia_is_what_a_bench_drive_reports() -> None:
    """The scenario loader's coupling check (hil/scenario/spec.py) uses
    `default_joint_inertia` before any drive exists; it must be a live drive's figure."""
    from drive_rig import ManualDriveRig

    from drives.elmo import default_joint_inertia

    rig = ManualDriveRig()
    try:
        live = rig.node.joint_dynamics()[1]
    finally:
        rig.close()
    params = ServoParameters()
    assert default_joint_inertia() == pytest.approx(live, rel=1e-12)
    assert live == pytest.approx(params.inertia * params.gear_ratio**2, rel=1e-12)
