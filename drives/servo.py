"""Physics of one emulated Elmo axis: brushless motor, two-stage gear, cascaded servo loop.

Plain deterministic logic, no bus and no clock: the caller passes bench time in integer
microseconds and the axis integrates up to it. The CANopen wiring reads the actual values
(0x6064, 0x606C, 0x6077, 0x6078) from here; the plant reads the joint angle and gives back
the load torque.

Model (motor side, SI units; ``N`` = gear ratio motor revs per joint rev)::

    J·ω' = kt·i − b·ω + τ_ext / N          J = J_rotor + J_load / N²   (rigid, ideal gear)
    θ'   = ω                                joint angle = θ / N
    v_cmd = v_ff + Kp·(p_dem − θ)           P position loop with velocity feed-forward,
    i     = Kv·(v_cmd − ω) + Kv·Ki·∫(v_cmd − ω) dt      PI velocity loop (series form),
    |v_cmd| ≤ ω_max (0x6080), |i| ≤ I_max (0x6073 · 0x6075 / 1000)

The current loop is taken as ideal (its bandwidth is far above the velocity loop's).

Why exact discretisation: the axis must cost well under 100 µs of CPU per 50 ms SYNC
cycle, so it cannot integrate at the 4–16 kHz a real drive samples at. Between limits the
loop is linear, and with the demand linear inside a sub-step (first-order hold, the
velocity feed-forward is that slope) the sub-step is advanced *exactly* by a precomputed
matrix exponential: ~15 multiply-adds, the same result for any sub-step length. Only when a
limit is touched (current or speed at either end of the sub-step) the sub-step is redone in
fine zero-order-hold steps (ω_v·h ≤ 0.25, the controller sampled like a digital drive, the
plant still exact for the held current), with conditional integration as anti-windup; once
the limit lets go, the rest of the sub-step is one exact jump again.
Accuracy: exact at the sub-step ends on the linear part; limits are checked at sub-step ends
only (a current peak strictly inside a sub-step is not clipped); curved demands (trapezoid
ramps, cubic IP) are seen as piecewise linear at the sub-step grid (error ≤ a·dt²/8, the
current then carries a ±Kv·a·dt/2 sawtooth, which is why 0x6078 reports the sub-step mean).
Checked against a 2 µs Euler reference in tests/drives/test_servo.py.

Units: positions in encoder counts (user unit, factor 1), velocities counts/s, currents and
torques per mille of rated (0x6075, 0x6076 = kt·rated current) in the OD views, SI
(A, N·m, rad) in the float views; load torque N·m at the joint; time µs (int).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from .brake import coulomb_coast

__all__ = [
    "POSITION",
    "TORQUE",
    "VELOCITY",
    "FactorGroup",
    "ServoAxis",
    "ServoParameters",
]

POSITION = 0
"""Demand kind: position in counts (user units, 0x6062), loop = position + velocity + current."""
VELOCITY = 1
"""Demand kind: velocity in counts/s (0x606B), loop = velocity + current."""
TORQUE = 2
"""Demand kind: torque in per mille of rated torque (0x6074), current loop only."""

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FactorGroup:
    """CiA 402 factor group: user position units ↔ encoder increments ↔ joint radians.

    ``internal [inc] = user × position_factor`` with
    ``position_factor = (0x608F:1 / 0x608F:2) · (0x6091:1 / 0x6091:2) / (0x6092:1 / 0x6092:2)``
    (encoder increments per motor rev · motor revs per shaft rev / feed per shaft rev).
    The emulated Elmo drive works in encoder counts (its user unit *is* the increment, as
    on the real drives): the default feed constant is one joint rev worth of increments,
    so the factor is exactly 1. Velocities (per s) and accelerations (per s²) scale the
    same way. The joint (gear output shaft) angle is ``internal · 2π / (inc per joint rev)``.
    """

    encoder_increments: int = 4096  # 0x608F:1
    encoder_motor_revs: int = 1  # 0x608F:2
    gear_motor_revs: int = 16000  # 0x6091:1
    gear_shaft_revs: int = 1  # 0x6091:2
    feed: int | None = None  # 0x6092:1, None = increments per shaft rev (factor 1)
    feed_shaft_revs: int = 1  # 0x6092:2

    def __post_init__(self) -> None:
        for name in ("encoder_increments", "encoder_motor_revs", "gear_motor_revs",
                     "gear_shaft_revs", "feed_shaft_revs"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if self.feed is not None and self.feed <= 0:
            raise ValueError("feed must be positive")

    @property
    def increments_per_joint_rev(self) -> float:
        return (self.encoder_increments / self.encoder_motor_revs) * (
            self.gear_motor_revs / self.gear_shaft_revs
        )

    @property
    def feed_per_shaft_rev(self) -> float:
        if self.feed is None:
            return self.increments_per_joint_rev
        return self.feed / self.feed_shaft_revs

    @property
    def position_factor(self) -> float:
        """Increments per user unit (1.0 with the default feed constant)."""
        return self.increments_per_joint_rev / self.feed_per_shaft_rev

    def user_to_internal(self, user: float) -> float:
        return user * self.position_factor

    def internal_to_user(self, internal: float) -> float:
        return internal / self.position_factor

    def user_to_joint_rad(self, user: float) -> float:
        """User position (0x6064 counts) → joint angle in rad (also per s, per s²)."""
        return user * TWO_PI / self.feed_per_shaft_rev

    def joint_rad_to_user(self, rad: float) -> float:
        """Joint angle in rad → user position as a float (round it for 0x607A)."""
        return rad * self.feed_per_shaft_rev / TWO_PI

    def joint_rad_to_counts(self, rad: float) -> int:
        """Joint angle → nearest integer user position (what a master writes to 0x607A)."""
        return math.floor(self.joint_rad_to_user(rad) + 0.5)


@dataclass(frozen=True)
class ServoParameters:
    """Everything fixed about one axis: motor, gear, encoder, loop gains, thermal model.

    Defaults describe a plausible SSRMS-like joint: a 50 mN·m/A frameless BLDC with a
    4096-count encoder behind a two-stage reduction, 160:1 planetary × 100:1 harmonic =
    16000:1 (0x6091 = 16000 : 1). At the 12000 rpm speed limit the joint turns 4.5 °/s
    (the arm needs 4 °/s); 8 A peak × 0.05 N·m/A × 16000 ≈ 6.4 kN·m at the joint. Gains
    give a ~400 rad/s velocity loop and a 60 /s position loop with the default inertia
    (`tuned` recomputes them for other inertias). All motor-side quantities are SI.
    """

    encoder_increments: int = 4096  # 0x608F:1, per motor rev
    gear_motor_revs: int = 16000  # 0x6091:1 (160 × 100)
    gear_shaft_revs: int = 1  # 0x6091:2
    torque_constant: float = 0.05  # kt, N·m/A
    rotor_inertia: float = 2.0e-5  # kg·m², motor side
    load_inertia: float = 5000.0  # kg·m², joint side (reflected through N²)
    viscous_friction: float = 1.0e-5  # b, N·m·s/rad, motor side (gear losses lumped in)
    rated_current_ma: int = 4000  # 0x6075; rated torque 0x6076 = kt · this
    max_current_permille: int = 2000  # 0x6073, of the rated current
    max_motor_speed_rpm: float = 12000.0  # 0x6080
    position_kp: float = 60.0  # 1/s
    velocity_kv: float = 0.31625  # A·s/rad (ω_v = kt·Kv/J = 400 rad/s with defaults)
    velocity_ki: float = 60.0  # 1/s, PI zero
    heating_resistance: float = 0.6  # Ω, I²R losses (winding + power stage)
    thermal_resistance: float = 1.5  # K/W, drive to ambient
    thermal_time_constant: float = 120.0  # s
    ambient_temperature: float = 25.0  # °C
    over_temperature: float = 80.0  # °C, flag threshold (0x4310 later)
    temperature_hysteresis: float = 5.0  # K, flag clears this far below the threshold
    dt_us: int = 5000  # sub-step: resolution of monitoring and of curved demands
    fine_step_ratio: float = 0.25  # ω_v·h of the fine steps near limits

    def __post_init__(self) -> None:
        positive = ("encoder_increments", "gear_motor_revs", "gear_shaft_revs",
                    "torque_constant", "rotor_inertia", "rated_current_ma",
                    "max_current_permille", "max_motor_speed_rpm", "velocity_kv",
                    "thermal_resistance", "thermal_time_constant", "dt_us",
                    "fine_step_ratio")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("load_inertia", "viscous_friction", "position_kp", "velocity_ki",
                     "heating_resistance", "temperature_hysteresis"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        if not isinstance(self.dt_us, int):
            raise TypeError("dt_us must be an integer number of microseconds")

    @classmethod
    def tuned(cls, velocity_bandwidth: float = 400.0, **values: object) -> ServoParameters:
        """Parameters with gains placed for ``velocity_bandwidth`` (rad/s) at this inertia.

        Kv = ω_v·J/kt, Ki = Kp = 0.15·ω_v: real poles near 0.11·ω_v and a pair damped
        at ζ ≈ 0.99 — no overshoot to speak of, so the speed limit holds.
        """
        base = cls(**values)  # type: ignore[arg-type]
        kv = velocity_bandwidth * base.inertia / base.torque_constant
        return replace(base, velocity_kv=kv, position_kp=0.15 * velocity_bandwidth,
                       velocity_ki=0.15 * velocity_bandwidth)

    @classmethod
    def from_objects(
        cls, objects: Mapping[tuple[int, int], int], velocity_bandwidth: float = 400.0,
        **physics: object,
    ) -> ServoParameters:
        """Parameters from object dictionary values (e.g. the EDS defaults), gains `tuned`.

        Reads 0x608F:1/:2 (increments per motor rev, must divide), 0x6091:1/:2, 0x6075,
        0x6073, 0x6080 and the thermal objects of drives/data/elmo_gold.eds: 0x2F01 fault
        threshold, 0x2F03 ambient, 0x2F04 time constant (s), 0x2F05 temperature rise at
        the rated current (only R·R_th is identifiable, so R_th = 1 K/W). Missing keys keep
        the defaults; ``physics`` sets the rest (inertias, kt, friction, dt_us).
        """
        values: dict[str, object] = {}
        get = objects.get
        if (0x608F, 1) in objects:
            inc, revs = get((0x608F, 1)), get((0x608F, 2), 1) or 1
            if inc % revs:  # type: ignore[operator]
                raise ValueError("0x608F: increments per motor revolution must be whole")
            values["encoder_increments"] = inc // revs  # type: ignore[operator]
        names = {(0x6091, 1): "gear_motor_revs", (0x6091, 2): "gear_shaft_revs",
                 (0x6075, 0): "rated_current_ma", (0x6073, 0): "max_current_permille",
                 (0x6080, 0): "max_motor_speed_rpm", (0x2F01, 0): "over_temperature",
                 (0x2F03, 0): "ambient_temperature", (0x2F04, 0): "thermal_time_constant"}
        for key, name in names.items():
            if key in objects:
                values[name] = objects[key]
        if (0x2F05, 0) in objects:
            rated_ma = values.get("rated_current_ma", cls.rated_current_ma)
            rated = float(rated_ma) / 1000.0  # type: ignore[arg-type]
            values["thermal_resistance"] = 1.0
            values["heating_resistance"] = objects[(0x2F05, 0)] / rated**2
        values.update(physics)
        return cls.tuned(velocity_bandwidth, **values)

    # ---- derived values (SI) ---------------------------------------------------------------

    @property
    def gear_ratio(self) -> float:
        """Motor revs per joint rev (N)."""
        return self.gear_motor_revs / self.gear_shaft_revs

    @property
    def inertia(self) -> float:
        """Total inertia at the motor, kg·m²."""
        return self.rotor_inertia + self.load_inertia / self.gear_ratio**2

    @property
    def joint_inertia(self) -> float:
        """The same inertia seen at the joint (× N²), kg·m²: what the plant's coupling of a
        free joint divides by (hil/plant/coupling.py)."""
        return self.inertia * self.gear_ratio**2

    @property
    def rad_per_count(self) -> float:
        """Motor radians per encoder count."""
        return TWO_PI / self.encoder_increments

    @property
    def rated_current(self) -> float:
        return self.rated_current_ma / 1000.0

    @property
    def rated_torque(self) -> float:
        """Motor rated torque (0x6076 is this in mN·m), N·m."""
        return self.torque_constant * self.rated_current

    @property
    def velocity_bandwidth(self) -> float:
        """ω_v = kt·Kv/J, rad/s."""
        return self.torque_constant * self.velocity_kv / self.inertia

    @property
    def max_speed_counts(self) -> float:
        """0x6080 in counts/s."""
        return self.max_motor_speed_rpm / 60.0 * self.encoder_increments

    def factor_group(self) -> FactorGroup:
        return FactorGroup(
            encoder_increments=self.encoder_increments,
            gear_motor_revs=self.gear_motor_revs,
            gear_shaft_revs=self.gear_shaft_revs,
        )


# ---- exact discretisation ----------------------------------------------------------------


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (numpy only).

    The matrices here are small (≤ 6×6) and stable; scaled to norm ≤ 1/4 a 20-term series
    is exact to rounding.
    """
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    scaled = a / 2.0**squarings
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 21):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class _Disc:
    """Coefficients that advance the axis exactly over one interval of ``h`` seconds.

    Built from the augmented transition matrices ``phi_pos`` (state e = p_dem − θ, ω, z,
    v_ff, τ_ext) and ``phi_vel`` (θ, ω, z, v_dem, dv_dem/dt, τ_ext) of that interval.
    """

    __slots__ = (
        "E", "Eth", "fine", "g1", "g2", "h", "h_us", "n_fine",
        "pe", "pos", "pw", "pz", "rest", "vel", "vt", "vw", "vz",
    )

    def __init__(
        self, p: ServoParameters, h: float, phi_pos: np.ndarray, phi_vel: np.ndarray
    ) -> None:
        self.h = h
        self.h_us = round(h * 1e6)
        self.pe, self.pw, self.pz = (tuple(row) for row in phi_pos[:3].tolist())
        self.pos = self.pe + self.pw + self.pz  # flat, unpacked in one go on the hot path
        self.vt, self.vw, self.vz = (tuple(row) for row in phi_vel[:3, 1:].tolist())
        self.vel = self.vt + self.vw + self.vz
        # plant alone with a held current: ω' = −β·ω + u
        beta = p.viscous_friction / p.inertia
        bh = beta * h
        self.E = math.exp(-bh)
        if bh < 1e-4:
            self.g1 = h * (1.0 - bh / 2.0 + bh * bh / 6.0)
            self.g2 = h * h * (0.5 - bh / 6.0 + bh * bh / 24.0)
        else:
            self.g1 = -math.expm1(-bh) / beta
            self.g2 = (h - self.g1) / beta
        self.Eth = math.exp(-h / p.thermal_time_constant)
        self.n_fine = 1
        self.fine = self
        self.rest: tuple[_Disc, ...] = ()


def _loop_matrices(p: ServoParameters) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time augmented system matrices of the position and the velocity loop."""
    J = p.inertia
    beta = p.viscous_friction / J
    wv = p.velocity_bandwidth
    kp, ki = p.position_kp, p.velocity_ki
    m_pos = np.zeros((5, 5))  # [e, ω, z, v_ff, τ]: e' = v_ff − ω
    m_pos[0, 1], m_pos[0, 3] = -1.0, 1.0
    m_pos[1] = (wv * kp, -(wv + beta), wv * ki, wv, 1.0 / J)
    m_pos[2] = (kp, -1.0, 0.0, 1.0, 0.0)
    m_vel = np.zeros((6, 6))  # [θ, ω, z, v, a, τ]: v' = a
    m_vel[0, 1] = 1.0
    m_vel[1] = (0.0, -(wv + beta), wv * ki, wv, 0.0, 1.0 / J)
    m_vel[2] = (0.0, -1.0, 0.0, 1.0, 0.0, 0.0)
    m_vel[3, 4] = 1.0
    return m_pos, m_vel


@lru_cache(maxsize=256)
def _discretisation(params: ServoParameters, h_us: int) -> _Disc:
    """Sub-step of ``h_us`` with its fine steps (ω_v·h_f ≤ fine_step_ratio) and the jumps.

    One matrix exponential per loop for the fine step; the sub-step and the "rest of the
    sub-step" jumps are its powers (exact: the inputs are states of the augmented system).
    """
    h = h_us * 1e-6
    n = max(1, math.ceil(params.velocity_bandwidth * h / params.fine_step_ratio))
    m_pos, m_vel = _loop_matrices(params)
    hf = h / n
    fpos, fvel = _expm(m_pos * hf), _expm(m_vel * hf)
    powers = [(np.eye(5), np.eye(6)), (fpos, fvel)]
    for _ in range(2, n + 1):
        a, b = powers[-1]
        powers.append((a @ fpos, b @ fvel))
    D = _Disc(params, h, *powers[n])
    D.fine = _Disc(params, hf, fpos, fvel)
    D.n_fine = n
    # rest[j]: the remaining (n − j) fine steps in one exact jump (rest[0] unused)
    D.rest = (D, *(_Disc(params, hf * (n - j), *powers[n - j]) for j in range(1, n)))
    return D


# ---- the axis ----------------------------------------------------------------------------


class ServoAxis:
    """One motor + gear + drive loop, advanced in bench time (integer µs).

    Position values are in encoder counts of the user unit (0x6064 = raw encoder count +
    the offset set by homing, `set_position_actual`); `joint_angle` is the physical angle
    the plant sees, unaffected by homing.
    """

    __slots__ = (
        "_J", "_amb", "_b", "_coarse", "_dt_us", "_eth", "_heat", "_i", "_il2", "_ilim",
        "_invj", "_irated", "_k", "_ki", "_kind", "_kp", "_kpc", "_kt", "_kv", "_kvki", "_ot",
        "_ot_clear", "_prev", "_tau", "_tau_th", "_tb", "_th", "_vm2", "_vmax", "_w", "_z",
        "blocked", "braked",
        "current_limited", "offset", "over_temperature", "params", "position", "powered",
        "speed_limited", "t_us", "temperature", "velocity",
    )

    def __init__(
        self, params: ServoParameters | None = None, *, t_us: int = 0,
        joint_angle: float = 0.0,
    ) -> None:
        p = params or ServoParameters()
        self.params = p
        self._dt_us = p.dt_us
        self._coarse = _discretisation(p, p.dt_us)
        self._k = p.rad_per_count
        self._kpc = 1.0 / p.rad_per_count
        self._ilim = p.rated_current * p.max_current_permille / 1000.0
        self._vmax = p.max_motor_speed_rpm * TWO_PI / 60.0
        # plain floats for the hot path
        self._kp, self._kv, self._ki = p.position_kp, p.velocity_kv, p.velocity_ki
        self._kvki = p.velocity_kv * p.velocity_ki
        self._J, self._b = p.inertia, p.viscous_friction
        self._il2 = self._ilim * self._ilim
        self._vm2 = self._vmax * self._vmax
        self._kt, self._invj, self._irated = p.torque_constant, 1.0 / p.inertia, p.rated_current
        self._amb = p.ambient_temperature
        self._heat = p.heating_resistance * p.thermal_resistance
        self._ot = p.over_temperature
        self._ot_clear = p.over_temperature - p.temperature_hysteresis
        self._tau_th = p.thermal_time_constant
        self._eth = self._coarse.Eth
        self.t_us = t_us
        """Bench time the state belongs to, µs."""
        self._th = joint_angle * p.gear_ratio  # motor angle, rad (physical)
        self._w = 0.0
        self._z = 0.0
        self._i = 0.0
        self._tau = 0.0
        self._kind = -1  # kind of the previous demand (-1: none, restart the hold)
        self._prev = 0.0  # previous demand in its own units (counts or counts/s)
        self.offset = 0
        """User counts minus raw encoder counts (set by homing)."""
        self.temperature = p.ambient_temperature
        """Drive temperature, °C."""
        self.over_temperature = False
        """Latched at `ServoParameters.over_temperature`, clears below it − hysteresis."""
        self.powered = False
        """Power stage on: the loop drives the motor. Off: i = 0, the joint coasts."""
        self.blocked = False
        """Test/fault switch: the joint cannot move (ω = 0), the loop still pushes."""
        self.braked = False
        """The holding brake is closed: with the power stage off the joint sticks or slips
        against `brake_torque` (drives/brake.py). Powered, the loop holds the joint."""
        self._tb = 0.0
        self.current_limited = False
        """The current limit was reached in the last sub-step (statusword bit 11)."""
        self.speed_limited = False
        """The velocity command was clamped at 0x6080 in the last sub-step."""
        self.position = self._th * self._kpc
        """Exact (unquantised) position in user counts (raw encoder + offset)."""
        self.velocity = 0.0
        """Motor velocity, counts/s (float; 0x606C is its rounded value)."""

    # ---- inputs ----------------------------------------------------------------------------

    def set_load_torque(self, joint_Nm: float) -> None:
        """External torque the plant puts on the joint output, N·m, positive = positive
        joint direction (gravity, contact, cable). Held until the next call."""
        self._tau = joint_Nm / self.params.gear_ratio

    def set_joint_state(self, angle: float, velocity: float) -> None:
        """Put the joint at ``angle`` rad moving at ``velocity`` rad/s (the plant stepped a
        free joint together with its contact, hil/plant/coupling.py)."""
        n = self.params.gear_ratio
        self._th = angle * n
        self._w = velocity * n
        self.position = self._th * self._kpc + self.offset
        self.velocity = self._w * self._kpc

    def set_brake_torque(self, joint_Nm: float) -> None:
        """Holding torque of the joint brake, N·m at the joint (0x2F12)."""
        if not joint_Nm >= 0.0:
            raise ValueError("brake holding torque must be ≥ 0")
        self._tb = joint_Nm / self.params.gear_ratio

    @property
    def brake_torque(self) -> float:
        """Holding torque of the joint brake, N·m at the joint."""
        return self._tb * self.params.gear_ratio

    def set_power(self, on: bool) -> None:
        """Switch the power stage; switching on starts from a clean integrator."""
        if on and not self.powered:
            self._z = 0.0
            self._kind = -1
        if not on:
            self._i = 0.0
        self.powered = on

    def set_current_limit(self, permille: int) -> None:
        """0x6073 max current, per mille of the rated current (0x6075)."""
        if permille <= 0:
            raise ValueError("current limit must be positive")
        self._ilim = self.params.rated_current * permille / 1000.0
        self._il2 = self._ilim * self._ilim

    def set_max_speed(self, rpm: float) -> None:
        """0x6080 max motor speed, rpm."""
        if rpm <= 0:
            raise ValueError("max speed must be positive")
        self._vmax = rpm * TWO_PI / 60.0
        self._vm2 = self._vmax * self._vmax

    def set_thermal(
        self, *, over_temperature: float | None = None, ambient: float | None = None,
        time_constant_s: float | None = None, rise_at_rated: float | None = None,
    ) -> None:
        """Change the thermal model at run time (0x2F01, 0x2F03, 0x2F04, 0x2F05 writes)."""
        p = self.params
        if over_temperature is not None:
            self._ot = float(over_temperature)
            self._ot_clear = self._ot - p.temperature_hysteresis
        if ambient is not None:
            self._amb = float(ambient)
        if time_constant_s is not None:
            if time_constant_s <= 0:
                raise ValueError("thermal time constant must be positive")
            self._tau_th = float(time_constant_s)
            self._eth = math.exp(-p.dt_us * 1e-6 / self._tau_th)
        if rise_at_rated is not None:
            self._heat = float(rise_at_rated) / p.rated_current**2

    @property
    def over_temperature_threshold(self) -> float:
        return self._ot

    def set_position_actual(self, counts: int) -> int:
        """Make 0x6064 read ``counts`` here (homing); returns the change of the offset."""
        old = self.offset
        self.offset = counts - math.floor(self._th * self._kpc + 0.5)
        if self._kind == POSITION:
            self._prev += self.offset - old
        self.position = self._th * self._kpc + self.offset
        return self.offset - old

    # ---- outputs ---------------------------------------------------------------------------

    @property
    def position_actual(self) -> int:
        """0x6064 position actual value, counts (encoder count + homing offset)."""
        return math.floor(self._th * self._kpc + 0.5) + self.offset

    @property
    def raw_position(self) -> float:
        """Physical motor position in counts, independent of homing (switches live here)."""
        return self._th * self._kpc

    @property
    def velocity_actual(self) -> int:
        """0x606C velocity actual value, counts/s."""
        return math.floor(self._w * self._kpc + 0.5)

    @property
    def joint_angle(self) -> float:
        """Gear output angle, rad: what the plant reads."""
        return self._th / self.params.gear_ratio

    @property
    def joint_velocity(self) -> float:
        return self._w / self.params.gear_ratio

    @property
    def current(self) -> float:
        """Motor current, A (signed)."""
        return self._i

    @property
    def current_limit(self) -> float:
        """Present current limit, A."""
        return self._ilim

    @property
    def max_speed(self) -> float:
        """Present speed limit, counts/s."""
        return self._vmax * self._kpc

    @property
    def current_actual(self) -> int:
        """0x6078 current actual value, per mille of the rated current."""
        return math.floor(self._i * 1000.0 / self.params.rated_current + 0.5)

    @property
    def torque_actual(self) -> int:
        """0x6077 torque actual value, per mille of rated torque (= current ‰: τ = kt·i)."""
        return self.current_actual

    @property
    def motor_torque(self) -> float:
        """kt·i, N·m at the motor."""
        return self.params.torque_constant * self._i

    @property
    def joint_torque(self) -> float:
        """Motor torque through the ideal gear, N·m at the joint."""
        return self.params.torque_constant * self._i * self.params.gear_ratio

    # ---- integration -----------------------------------------------------------------------

    def step(self, until_us: int, demand: float = 0.0, kind: int = POSITION) -> None:
        """Advance to ``until_us`` with ``demand`` reached at that time.

        ``kind`` says what ``demand`` is: POSITION (user counts), VELOCITY (counts/s),
        TORQUE (per mille of rated torque). Position and velocity demands are ramped
        linearly from the previous demand of the same kind (that slope is the velocity
        feed-forward); a demand of a new kind is held from the start. Torque is held.
        Intervals other than ``dt_us`` are split into sub-steps (plus one short one).
        """
        h_us = until_us - self.t_us
        if h_us == self._dt_us:
            self.substep(demand, kind)
        elif h_us <= 0:
            if h_us < 0:
                raise ValueError(f"time runs backwards: {until_us} < {self.t_us}")
            return
        else:
            dt = self._dt_us
            n, rest = divmod(h_us, dt)
            start = self._prev if self._kind == kind and kind != TORQUE else demand
            for k in range(1, n + 1):
                self.substep(start + (demand - start) * (k * dt / h_us), kind)
            if rest:
                self.substep(demand, kind, _discretisation(self.params, rest))
        self.t_us = until_us

    def substep(self, demand: float, kind: int = POSITION, D: _Disc | None = None) -> None:
        """Advance exactly one sub-step ``dt_us`` (the hot path of the motion layer).

        Same meaning of ``demand`` and ``kind`` as `step`; ``D`` (internal) advances by
        another interval instead.
        """
        if D is None:
            D = self._coarse
            eth = self._eth
        else:
            eth = math.exp(-D.h / self._tau_th)
        self.t_us += D.h_us
        tau = self._tau
        ilim = self._ilim
        limited = vlimited = False
        if not self.powered:
            i = 0.0
            self._z = 0.0
            self._kind = -1
            if self.blocked:
                pass
            elif self.braked and self._tb > 0.0:
                dth, self._w = coulomb_coast(self._w, tau, self._tb, self._invj, D.g1, D.g2,
                                             D.E)
                self._th += dth
            else:
                u = tau * self._invj
                w = self._w
                self._th += w * D.g1 + u * D.g2
                self._w = w * D.E + u * D.g1
        elif kind == POSITION:
            k = self._k
            off = self.offset
            pb = (demand - off) * k
            pa = (self._prev - off) * k if self._kind == POSITION else pb
            vf = (pb - pa) / D.h
            if self.blocked:
                i, limited, vlimited = self._blocked(D.h, vf + self._kp * (pb - self._th))
                self._w = 0.0
            else:
                w, z = self._w, self._z
                e = pa - self._th
                a0, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = D.pos
                e1 = a0 * e + a1 * w + a2 * z + a3 * vf + a4 * tau
                w1 = b0 * e + b1 * w + b2 * z + b3 * vf + b4 * tau
                z1 = c0 * e + c1 * w + c2 * z + c3 * vf + c4 * tau
                kv, kp, kvki = self._kv, self._kp, self._kvki
                vc0 = vf + kp * e
                vc1 = vf + kp * e1
                i0 = kv * (vc0 - w) + kvki * z
                i = kv * (vc1 - w1) + kvki * z1
                il2, vm2 = self._il2, self._vm2
                th0 = self._th
                if i0 * i0 <= il2 and i * i <= il2 and vc0 * vc0 <= vm2 and vc1 * vc1 <= vm2:
                    self._th, self._w, self._z = pb - e1, w1, z1
                else:
                    i, limited, vlimited = self._fine(D, pa, vf, POSITION)
                i = self._mean_current(D.h, th0, w, tau)
            self._kind = POSITION
            self._prev = demand
        elif kind == VELOCITY:
            kv, ki = self._kv, self._ki
            vmax = self._vmax
            k = self._k
            vb = demand * k
            if vb > vmax:
                vb, vlimited = vmax, True
            elif vb < -vmax:
                vb, vlimited = -vmax, True
            va = self._prev * k if self._kind == VELOCITY else vb
            if va > vmax:
                va = vmax
            elif va < -vmax:
                va = -vmax
            acc = (vb - va) / D.h
            th, w, z = self._th, self._w, self._z
            if self.blocked:
                i, limited, _ = self._blocked(D.h, vb)
                self._w = 0.0
            else:
                a0, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = D.vel
                th1 = th + a0 * w + a1 * z + a2 * va + a3 * acc + a4 * tau
                w1 = b0 * w + b1 * z + b2 * va + b3 * acc + b4 * tau
                z1 = c0 * w + c1 * z + c2 * va + c3 * acc + c4 * tau
                i0 = kv * (va - w + ki * z)
                i = kv * (vb - w1 + ki * z1)
                il2 = self._il2
                if i0 * i0 <= il2 and i * i <= il2:
                    self._th, self._w, self._z = th1, w1, z1
                else:
                    i, limited, _ = self._fine(D, va, acc, VELOCITY)
                i = self._mean_current(D.h, th, w, tau)
            self._kind = VELOCITY
            self._prev = demand
        else:  # TORQUE: the current loop alone, no speed limit
            i = demand * 0.001 * self._irated
            if i > ilim:
                i, limited = ilim, True
            elif i < -ilim:
                i, limited = -ilim, True
            if self._ki > 0.0:
                self._z = i / (self._kv * self._ki)  # bumpless back to a loop
            if self.blocked:
                self._w = 0.0
            else:
                u = (self._kt * i + tau) * self._invj
                w = self._w
                self._th += w * D.g1 + u * D.g2
                self._w = w * D.E + u * D.g1
            self._kind = TORQUE
            self._prev = demand
        if i > ilim:
            i = ilim
        elif i < -ilim:
            i = -ilim
        self._i = i
        self.current_limited = limited
        self.speed_limited = vlimited
        kpc = self._kpc
        self.position = self._th * kpc + self.offset
        self.velocity = self._w * kpc
        # first-order thermal model: C·T' = R·i² − (T − T_amb)/R_th, exact for held i²
        t_inf = self._amb + self._heat * i * i
        temp = t_inf + (self.temperature - t_inf) * eth
        self.temperature = temp
        if self.over_temperature:
            if temp < self._ot_clear:
                self.over_temperature = False
        elif temp >= self._ot:
            self.over_temperature = True

    def _mean_current(self, h: float, th0: float, w0: float, tau: float) -> float:
        """Mean current over the sub-step, exact from the momentum balance.

        J·Δω = ∫(kt·i − b·ω + τ) dt  ⇒  ī = (J·Δω + b·Δθ − τ·h) / (kt·h). Reported as
        0x6078 / 0x6077 because the instantaneous end value carries the sawtooth of the
        piecewise-constant feed-forward (±Kv·a·dt/2), which a drive's filtered reading
        does not show.
        """
        return (self._J * (self._w - w0) + self._b * (self._th - th0) - tau * h) / (self._kt * h)

    def _blocked(self, h: float, v_cmd: float) -> tuple[float, bool, bool]:
        """Loop output with the joint held: the integrator winds up to the current limit."""
        vmax, ilim = self._vmax, self._ilim
        vlimited = False
        if v_cmd > vmax:
            v_cmd, vlimited = vmax, True
        elif v_cmd < -vmax:
            v_cmd, vlimited = -vmax, True
        ev = v_cmd  # ω = 0
        iu = self._kv * (ev + self._ki * self._z)
        if iu > ilim:
            i, limited = ilim, True
        elif iu < -ilim:
            i, limited = -ilim, True
        else:
            i, limited = iu, False
        if not limited or (iu > 0.0) != (ev > 0.0):
            self._z += ev * h
        return i, limited, vlimited

    def _fine(
        self, D: _Disc, a0: float, slope: float, kind: int
    ) -> tuple[float, bool, bool]:
        """Redo sub-step ``D`` in fine steps because a limit was touched.

        POSITION: ``a0`` = demand at the start (rad), ``slope`` = v_ff (rad/s).
        VELOCITY: ``a0`` = velocity demand at the start, ``slope`` = its rate (rad/s²).
        A limited fine step holds the clamped current over the fine step, the integrator
        running only when that does not push further into the limit (anti-windup). The
        first unlimited fine step after a limited one tries to finish the sub-step in one
        exact jump (accepted if the end is within limits too); other unlimited fine
        steps are exact as well.
        """
        F = D.fine
        n = D.n_fine
        kv, ki, kp = self._kv, self._ki, self._kp
        ilim, vmax = self._ilim, self._vmax
        il2, vm2 = self._il2, self._vm2
        tau = self._tau
        hf = F.h
        th, w, z = self._th, self._w, self._z
        limited = vlimited = False
        was_limited = False
        i = 0.0
        inv_j = self._invj
        kt = self._kt
        is_pos = kind == POSITION
        d_end = a0 + slope * D.h
        for j in range(n):
            d0 = a0 + slope * hf * j
            if is_pos:
                e = d0 - th
                vc = slope + kp * e
            else:
                e = 0.0
                vc = d0
            clamped = False
            if vc > vmax:
                vc, clamped = vmax, True
            elif vc < -vmax:
                vc, clamped = -vmax, True
            ev = vc - w
            iu = kv * (ev + ki * z)
            if not clamped and -ilim <= iu <= ilim:
                jump = was_limited and j > 0
                was_limited = False
                R = D.rest[j] if jump else F
                d1 = d_end if jump else d0 + slope * hf
                if is_pos:
                    a0_, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = R.pos
                    e1 = a0_ * e + a1 * w + a2 * z + a3 * slope + a4 * tau
                    w1 = b0 * e + b1 * w + b2 * z + b3 * slope + b4 * tau
                    z1 = c0 * e + c1 * w + c2 * z + c3 * slope + c4 * tau
                    vc1 = slope + kp * e1
                    i1 = kv * (vc1 - w1 + ki * z1)
                    if jump and (i1 * i1 > il2 or vc1 * vc1 > vm2):
                        R, d1 = F, d0 + slope * hf  # the jump would cross a limit
                        a0_, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = R.pos
                        e1 = a0_ * e + a1 * w + a2 * z + a3 * slope + a4 * tau
                        w1 = b0 * e + b1 * w + b2 * z + b3 * slope + b4 * tau
                        z1 = c0 * e + c1 * w + c2 * z + c3 * slope + c4 * tau
                        i1 = kv * (slope + kp * e1 - w1 + ki * z1)
                        jump = False
                    th, w, z, i = d1 - e1, w1, z1, i1
                else:
                    a0_, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = R.vel
                    th1 = th + a0_ * w + a1 * z + a2 * d0 + a3 * slope + a4 * tau
                    w1 = b0 * w + b1 * z + b2 * d0 + b3 * slope + b4 * tau
                    z1 = c0 * w + c1 * z + c2 * d0 + c3 * slope + c4 * tau
                    i1 = kv * (d1 - w1 + ki * z1)
                    if jump and i1 * i1 > il2:
                        R, d1 = F, d0 + slope * hf
                        a0_, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4 = R.vel
                        th1 = th + a0_ * w + a1 * z + a2 * d0 + a3 * slope + a4 * tau
                        w1 = b0 * w + b1 * z + b2 * d0 + b3 * slope + b4 * tau
                        z1 = c0 * w + c1 * z + c2 * d0 + c3 * slope + c4 * tau
                        i1 = kv * (d1 - w1 + ki * z1)
                        jump = False
                    th, w, z, i = th1, w1, z1, i1
                if jump:
                    break
            else:
                was_limited = True
                vlimited |= clamped
                if iu > ilim:
                    i, sat = ilim, True
                elif iu < -ilim:
                    i, sat = -ilim, True
                else:
                    i, sat = iu, False
                limited |= sat
                if not sat or (iu > 0.0) != (ev > 0.0):
                    z += ev * hf
                u = (kt * i + tau) * inv_j
                th += w * F.g1 + u * F.g2
                w = w * F.E + u * F.g1
        self._th, self._w, self._z = th, w, z
        return i, limited, vlimited
