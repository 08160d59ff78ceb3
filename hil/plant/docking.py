"""The docking environment: adapter, capture envelope, cable, seat, latch, lift-off.

What the end effector meets at the adapter, as deterministic logic the bench steps once per
SYNC with the tool pose the arm really has (``ArmPlant``). Nothing here knows about the
bus. The model and every number are in docs/plant.md; in short:

* **Capture** when the effector tip (tool origin + ``effector_length`` along tool z) is
  inside the envelope: lateral distance from the adapter axis ≤ ``capture_radius``,
  0 ≤ axial height above the seat face ≤ ``capture_axial``, tilt between the tool axis and
  the adapter's approach direction ≤ ``capture_angle_deg``. Sticky until :meth:`release`.
* **Cable** (hil/plant/cable.py) from the tip through a guide at the seat centre down to a
  reel ``reel_depth`` below the face: path length ``reel_depth + gap``, tension-only spring,
  reeled in at ``tighten_speed`` from the capture on. It pulls the effector along −n
  (n = adapter axis, the seat's outward normal).
* **Seat** spring/damper on the penetration ``−gap``: one-sided before the latch, two-sided
  (the latch holds) after it.
* **Latch** when ``gap ≤ −latch_depth`` inside the latch tolerances: flag + event time;
  the reel stops and, with ``release_cable_on_latch`` (the default, the SPEC §4 linear
  model), the cable is de-tensioned so the seat/latch carries the load.
* **Capture compliance**: lateral spring/damper on the offset of the adapter centre from
  the tool axis, rotational springs/dampers on the orientation error (tilt and roll).
* **Adapter lift-off**: the adapter is a mass W/g standing on the floor; it stays put while
  the net upward pull along n is ≤ W and moves along n (mass on the springs, inelastic
  landing) once the pull exceeds W.

Outputs per step (:class:`DockingSample`): the wrench at the contact point and at the F/T
sensor through T(±L) (SPEC §3, L measured; sign per ``sensor_axes``), plus the truth
signals for the recorder.

Sensor frame and sign (docs/plant.md "Frames and signs"): origin at the tool frame origin
(the roll flange where the sensor sits); the wrench is always exact rigid-body statics with
the measured contact point, which lies on the sensor axis. ``sensor_axes`` picks one of two
physically equivalent reporting conventions; in both a cable pull reads Fz > 0 (like the
paper's Fig. 8) and the seat push Fz < 0:

* ``"tool"`` (default): axes = tool axes (turned by ``sensor_roll_deg`` about z), reading =
  the environment's wrench on the effector (the load on the sensor's tool side). The contact
  is at +L·z_S, so F_sensor = T(−L)·F_contact: SPEC's T with the contact on the +z side
  (docs/control.md: ``ft.contact_side: 1``).
* ``"flipped"``: axes = tool axes·Rx(π)·Rz(roll) (z_S into the arm), reading = the wrench
  the arm applies to the effector. The contact is at −L·z_S and F_sensor = T(L)·F_contact
  with SPEC §3's matrix literally.

Time: integer µs of the bench clock; each step is split into equal integer sub-steps no
longer than :attr:`DockingEnvironment.substep_us` (derived from the stiffest spring on the
adapter mass, see :meth:`DockingParameters.max_stable_substep_s`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from .cable import CableReel

__all__ = [
    "SENSOR_AXES",
    "SUBSTEP_LADDER_US",
    "DockingEnvironment",
    "DockingParameters",
    "DockingSample",
    "EnergyState",
    "adapter_below_tool",
    "lever_arm_matrix",
    "rpy_matrix",
]

#: Sub-step lengths the automatic choice picks from (divisors of the usual SYNC periods).
SUBSTEP_LADDER_US: tuple[int, ...] = (
    10_000,
    5_000,
    2_500,
    2_000,
    1_000,
    500,
    250,
    200,
    100,
    50,
    20,
    10,
)
#: The automatic sub-step keeps ω·h ≤ this (20× inside the explicit stability limit ω·h < 2).
ACCURACY_OMEGA_H = 0.1
_FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(π)
#: Values of ``DockingParameters.sensor_axes``.
SENSOR_AXES: tuple[str, ...] = ("tool", "flipped")
#: A 3-vector as plain floats: the per-SYNC geometry is a few dozen 3-vector operations,
#: where Python floats cost a fraction of numpy's per-call overhead.
Vec3 = tuple[float, float, float]


def rpy_matrix(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """Rotation Rz(yaw)·Ry(pitch)·Rx(roll) from (roll, pitch, yaw) in degrees."""
    r, p, y = (math.radians(a) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def lever_arm_matrix(lever: float) -> np.ndarray:
    """SPEC §3 T(L): identity except T[3][1] = L and T[4][0] = −L (Fx Fy Fz Mx My Mz)."""
    t = np.eye(6)
    t[3, 1] = lever
    t[4, 0] = -lever
    return t


def _rpy_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -float(rot[2, 0]))))
    roll = math.atan2(float(rot[2, 1]), float(rot[2, 2]))
    yaw = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
    return (math.degrees(roll), math.degrees(pitch), math.degrees(yaw))


@dataclass(frozen=True)
class DockingParameters:
    """Every number of the docking environment (SI; angles in degrees where named ``_deg``).

    Defaults are the Fig. 8 bench run of SPEC §4 with an adapter at the base origin; the
    reference sets in hil/plant/data/ place the adapter for a real start pose.
    """

    # adapter: pose of the seat-face centre, z = outward seat normal n (base frame)
    adapter_position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m
    adapter_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # Rz(y)·Ry(p)·Rx(r)
    adapter_weight: float = 1200.0  # N, acts along −n (the adapter stands upright)
    gravity: float = 9.81  # m/s², turns the weight into the adapter mass
    adapter_damping: float = 0.0  # N·s/m on the lifted adapter (rig, air)
    # end effector and sensor
    effector_length: float = 0.5  # m, tool origin (sensor) → effector tip along tool z
    sensor_axes: str = "tool"  # "tool" or "flipped": reporting convention (module docstring)
    sensor_roll_deg: float = 0.0  # sensor axes turned about the tool axis
    # capture envelope (effector tip relative to the adapter)
    capture_radius: float = 0.05  # m, lateral distance from the adapter axis
    capture_axial: float = 0.3  # m, height above the seat face
    capture_angle_deg: float = 5.0  # tilt of the tool axis from −n
    # cable and reel
    cable_stiffness: float = 2.0e4  # N/m (20 N/mm, docs/plant.md)
    cable_damping: float = 0.0  # N·s/m, only while taut
    cable_initial_length: float | None = None  # m of free length at capture; None = taut
    tighten_speed: float = 0.004  # m/s, reel-in speed
    reel_delay_us: int = 0  # µs from capture to the reel starting
    reel_depth: float = 0.1  # m, cable path from the seat face down to the reel
    reel_min_length: float = 0.0  # m, the reel's end stop (free length)
    # seat and latch
    seat_stiffness: float = 1.0e4  # N/m (10 N/mm)
    seat_damping: float = 0.0  # N·s/m
    latch_depth: float = 0.0  # m of penetration at which the latch closes
    latch_lateral_tolerance: float = 0.01  # m, tip offset allowed for the latch
    latch_angle_tolerance_deg: float = 2.0  # tilt allowed for the latch
    release_cable_on_latch: bool = True
    # compliance of the capture mechanism
    lateral_stiffness: float = 1.0e4  # N/m
    lateral_damping: float = 500.0  # N·s/m
    tilt_stiffness: float = 5.0e3  # N·m/rad
    tilt_damping: float = 200.0  # N·m·s/rad
    roll_stiffness: float = 2.0e3  # N·m/rad
    roll_damping: float = 100.0  # N·m·s/rad
    # integration
    substep_us: int = 0  # 0 = automatic (ω·h ≤ 0.1), else checked against the limit

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("adapter_position", "adapter_rpy_deg"):
                if len(value) != 3 or not all(_finite(v) for v in value):
                    raise ValueError(f"{f.name}: expected three finite numbers, got {value!r}")
            elif f.name == "cable_initial_length":
                if value is not None and not (_finite(value) and value >= 0.0):
                    raise ValueError(f"{f.name}: expected null or a length ≥ 0, got {value!r}")
            elif f.name == "sensor_axes":
                if value not in SENSOR_AXES:
                    raise ValueError(
                        f"{f.name}: expected one of {', '.join(SENSOR_AXES)}, got {value!r}"
                    )
            elif f.name == "release_cable_on_latch":
                if not isinstance(value, bool):
                    raise ValueError(f"{f.name}: expected true or false, got {value!r}")
            elif f.name in ("reel_delay_us", "substep_us"):
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ValueError(f"{f.name}: expected an integer ≥ 0 (µs), got {value!r}")
            elif not _finite(value):
                raise ValueError(f"{f.name}: expected a finite number, got {value!r}")
        positive = (
            "adapter_weight",
            "gravity",
            "capture_radius",
            "capture_axial",
            "capture_angle_deg",
            "cable_stiffness",
            "seat_stiffness",
        )
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        non_negative = (
            "adapter_damping",
            "effector_length",
            "cable_damping",
            "tighten_speed",
            "reel_depth",
            "reel_min_length",
            "seat_damping",
            "latch_depth",
            "latch_lateral_tolerance",
            "latch_angle_tolerance_deg",
            "lateral_stiffness",
            "lateral_damping",
            "tilt_stiffness",
            "tilt_damping",
            "roll_stiffness",
            "roll_damping",
        )
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name}: must be ≥ 0, got {getattr(self, name)!r}")
        if self.capture_angle_deg >= 90.0 or self.latch_angle_tolerance_deg >= 90.0:
            raise ValueError("capture_angle_deg and latch_angle_tolerance_deg must be < 90")
        if self.substep_us and self.substep_us * 1e-6 >= self.max_stable_substep_s():
            raise ValueError(
                f"substep_us: {self.substep_us} µs is not below the stability limit "
                f"{self.max_stable_substep_s() * 1e6:.0f} µs of the stiffest spring on the "
                f"adapter mass (docs/plant.md)"
            )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "docking") -> DockingParameters:
        """Build from a mapping (a bench file section); unknown keys are errors."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        values: dict[str, Any] = {}
        for key, value in data.items():
            if isinstance(value, list):
                value = tuple(float(v) for v in value)
            elif (
                isinstance(value, int)
                and not isinstance(value, bool)
                and key not in ("reel_delay_us", "substep_us")
            ):
                value = float(value)
            values[key] = value
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}.{exc}") from None

    def to_mapping(self) -> dict[str, Any]:
        """The inverse of :meth:`from_mapping` (YAML-ready: tuples become lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    # ------------------------------------------------------------------ derived numbers
    @property
    def adapter_mass(self) -> float:
        """kg: the weight over g."""
        return self.adapter_weight / self.gravity

    def max_stable_substep_s(self) -> float:
        """The explicit (velocity-Verlet) stability limit on the adapter mass, s.

        Worst case: cable and seat both on the adapter, k = k_cable + k_seat, with every
        damper that can act on it, ζ = c/(2√(k·m)): h < (2/ω)(√(1+ζ²) − ζ).
        """
        k = self.cable_stiffness + self.seat_stiffness
        c = self.adapter_damping + self.cable_damping + self.seat_damping
        m = self.adapter_mass
        omega = math.sqrt(k / m)
        zeta = c / (2.0 * math.sqrt(k * m))
        return 2.0 / omega * (math.sqrt(1.0 + zeta * zeta) - zeta)

    def chosen_substep_us(self) -> int:
        """``substep_us`` if set, else the longest ladder value with ω·h ≤ 0.1 (h ≤ limit/20)."""
        if self.substep_us:
            return self.substep_us
        target = self.max_stable_substep_s() * ACCURACY_OMEGA_H / 2.0
        for h_us in SUBSTEP_LADDER_US:
            if h_us * 1e-6 <= target:
                return h_us
        raise ValueError(
            f"docking: stiffness/mass need a sub-step below "
            f"{SUBSTEP_LADDER_US[-1]} µs; set substep_us"
        )


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def adapter_below_tool(
    params: DockingParameters, tool_pose: np.ndarray, height: float
) -> DockingParameters:
    """The same parameters with the adapter ``height`` m below the effector tip, aligned.

    Below = along tool z; the adapter axis n points back at the tool (n = −z_tool) and its
    x axis is the tool x, so the start pose has no lateral, tilt or roll error.
    """
    pose = np.asarray(tool_pose, dtype=float)
    z_t = pose[:3, 2]
    tip = pose[:3, 3] + params.effector_length * z_t
    position = tip + height * z_t
    rot = pose[:3, :3] @ _FLIP
    return replace(
        params,
        adapter_position=tuple(float(v) for v in position),
        adapter_rpy_deg=_rpy_from_matrix(rot),
    )


@dataclass(frozen=True, slots=True)
class DockingSample:
    """One SYNC's worth of the environment: wrench outputs and truth signals."""

    t_us: int
    captured: bool
    latched: bool
    adapter_airborne: bool  # the adapter is off the floor right now
    gap: float  # m, tip height above the seat face along n (negative: pressed in)
    lateral_offset: float  # m, tip distance from the adapter axis
    misalignment: float  # rad, tilt of the tool axis from −n
    lever_arm: float  # m, L: sensor → contact point along the tool axis (measured)
    cable_free_length: float  # m
    cable_length: float  # m, path length tip → reel
    cable_tension: float  # N
    seat_force: float  # N, positive = seat pushes the effector out
    adapter_lift: float  # m above the floor
    adapter_velocity: float  # m/s along n
    contact_point: Vec3  # m, base frame
    force_base: Vec3  # N, environment on effector, at the contact point, base frame
    moment_base: Vec3  # N·m, environment on effector, about the contact point, base frame
    wrench_contact: tuple[float, float, float, float, float, float]  # sensor axes, at C
    # = lever_arm_matrix(lever_sign·L)·wrench_contact (lever_sign: −1 "tool", +1 "flipped")
    wrench_sensor: tuple[float, float, float, float, float, float]
    capture_us: int | None  # first capture time
    latch_us: int | None  # latch time
    lift_off_us: int | None  # first lift-off time


@dataclass(frozen=True)
class EnergyState:
    """Stored energies in J (for the energy test and the recorder)."""

    cable: float
    seat: float
    lateral: float
    rotational: float
    adapter_kinetic: float
    adapter_potential: float  # W·lift

    @property
    def total(self) -> float:
        return (
            self.cable
            + self.seat
            + self.lateral
            + self.rotational
            + self.adapter_kinetic
            + self.adapter_potential
        )


class DockingEnvironment:
    """The adapter side of the docking, stepped by the bench (see the module docstring)."""

    def __init__(self, params: DockingParameters) -> None:
        self.params = params
        self.substep_us = params.chosen_substep_us()
        rot_a = rpy_matrix(params.adapter_rpy_deg)
        self._n: Vec3 = _vec(rot_a[:, 2])
        self._p_a0: Vec3 = _vec(params.adapter_position)
        # Desired tool orientation: z_t = −n, x_t = x_a; kept as its columns.
        rot_d = rot_a @ _FLIP
        self._rot_d_cols = tuple(_vec(rot_d[:, j]) for j in range(3))
        c, s = (
            math.cos(math.radians(params.sensor_roll_deg)),
            math.sin(math.radians(params.sensor_roll_deg)),
        )
        mount = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        flipped = params.sensor_axes == "flipped"
        if flipped:
            mount = _FLIP @ mount
        self._mount = tuple(tuple(float(v) for v in row) for row in mount)
        # Reading sign and lever sign: "tool" reports +w with the contact at +L·z_S
        # (T(−L)); "flipped" reports −w with the contact at −L·z_S (T(L)).
        self._reading_sign = -1.0 if flipped else 1.0
        self.lever_sign = 1.0 if flipped else -1.0
        self._mass = params.adapter_mass
        self._cos_capture = math.cos(math.radians(params.capture_angle_deg))
        self._cos_latch = math.cos(math.radians(params.latch_angle_tolerance_deg))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the initial state: not captured, adapter on the floor, no history."""
        p = self.params
        self._cable = CableReel(
            p.cable_stiffness, p.cable_damping, p.tighten_speed, p.reel_min_length
        )
        self._t_us: int | None = None
        self._pose_prev: list[list[float]] | None = None
        self._s_eff_prev = 0.0
        self._captured = False
        self._latched = False
        self._lift = 0.0
        self._lift_rate = 0.0
        self._airborne = False
        self._capture_us: int | None = None
        self._latch_us: int | None = None
        self._lift_off_us: int | None = None
        self._last: DockingSample | None = None
        self._energy_terms = (0.0, 0.0, 0.0, 0.0)

    def release(self) -> None:
        """Open the latch and let the cable go: no contact forces until the next capture."""
        self._captured = False
        self._latched = False
        self._cable.detach()

    def stop_reel(self, now_us: int) -> None:
        """Stop pulling the cable in at ``now_us`` (the free length is held): the docking
        mechanism's interlock when the arm makes a safe stop."""
        self._cable.stop(now_us)

    @property
    def captured(self) -> bool:
        return self._captured

    @property
    def latched(self) -> bool:
        return self._latched

    @property
    def adapter_airborne(self) -> bool:
        return self._airborne

    @property
    def last(self) -> DockingSample | None:
        """The sample of the latest step (None before the first)."""
        return self._last

    def energy(self) -> EnergyState:
        """Energies stored at the latest step (springs, lifted adapter)."""
        cable, seat, lateral, rot = self._energy_terms
        return EnergyState(
            cable,
            seat,
            lateral,
            rot,
            0.5 * self._mass * self._lift_rate**2,
            self.params.adapter_weight * self._lift,
        )

    # ------------------------------------------------------------------ stepping
    def step(self, now_us: int, tool_pose: np.ndarray) -> DockingSample:
        """Advance to bench time ``now_us`` with the tool pose the arm has at ``now_us``.

        Between the previous step and this one the effector is taken to move uniformly (its
        axial height linearly); its velocity for the dampers is the backward difference over
        the step (zero on the first step).
        """
        p = self.params
        now_us = int(now_us)
        m = np.asarray(tool_pose, dtype=float).tolist()
        p_s = (m[0][3], m[1][3], m[2][3])
        z_t = (m[0][2], m[1][2], m[2][2])
        n = self._n
        el = p.effector_length
        p_a0 = self._p_a0
        rel0 = (
            p_s[0] + el * z_t[0] - p_a0[0],
            p_s[1] + el * z_t[1] - p_a0[1],
            p_s[2] + el * z_t[2] - p_a0[2],
        )
        s_eff = _dot(rel0, n)  # tip height above the resting seat face
        lat_vec = _axpy(-s_eff, n, rel0)
        lateral = math.sqrt(_dot(lat_vec, lat_vec))
        cos_tilt = -_dot(z_t, n)

        if self._t_us is None:
            dt_us = 0
            self._s_eff_prev = s_eff
        else:
            dt_us = now_us - self._t_us
            if dt_us < 0:
                raise ValueError(f"docking: time went back from {self._t_us} to {now_us} µs")
        s_prev = self._s_eff_prev

        if dt_us > 0 and (self._captured or self._airborne):
            latch_ok = lateral <= p.latch_lateral_tolerance and cos_tilt >= self._cos_latch
            self._integrate(self._t_us, dt_us, s_prev, s_eff, latch_ok)  # type: ignore[arg-type]

        # Capture is judged on the pose at the step's end (the envelope is centimetres wide;
        # the tip moves millimetres per SYNC while docking).
        gap = s_eff - self._lift
        if not self._captured and (
            lateral <= p.capture_radius
            and 0.0 <= gap <= p.capture_axial
            and cos_tilt >= self._cos_capture
        ):
            self._captured = True
            if self._capture_us is None:
                self._capture_us = now_us
            path = p.reel_depth + gap
            initial = path if p.cable_initial_length is None else p.cable_initial_length
            self._cable.attach(now_us, initial, p.reel_delay_us)

        sample = self._output(now_us, dt_us, m, s_prev, s_eff, lateral, cos_tilt)
        self._t_us = now_us
        self._pose_prev = m
        self._s_eff_prev = s_eff
        self._last = sample
        return sample

    def _axial(self, t_us: int, gap: float, gap_rate: float) -> tuple[float, float]:
        """(cable tension, seat force) in N at one instant; both act along n."""
        p = self.params
        path = p.reel_depth + gap
        if path < 0.0:
            path = 0.0
        tension = self._cable.tension(path, gap_rate, t_us) if self._captured else 0.0
        pen = -gap
        if self._latched:
            seat = p.seat_stiffness * pen - p.seat_damping * gap_rate
        elif pen > 0.0 and self._captured:
            seat = p.seat_stiffness * pen - p.seat_damping * gap_rate
            if seat < 0.0:
                seat = 0.0
        else:
            seat = 0.0
        return tension, seat

    def _integrate(self, t0_us: int, dt_us: int, s0: float, s1: float, latch_ok: bool) -> None:
        """Sub-stepped velocity Verlet of the adapter along n; latch detection per sub-step.

        The effector's height is interpolated linearly over the step; the reel law is exact.
        While the adapter stands on the floor only the lift-off test runs.
        """
        p = self.params
        count = -(-dt_us // self.substep_us)
        mass = self._mass
        weight = p.adapter_weight
        damping = p.adapter_damping
        rate_eff = (s1 - s0) / (dt_us * 1e-6)
        u, w, airborne = self._lift, self._lift_rate, self._airborne
        done_us = 0
        tension, seat = self._axial(t0_us, s0 - u, rate_eff - w)
        acc = (tension - seat - weight - damping * w) / mass if airborne else 0.0
        for i in range(1, count + 1):
            step_us = (dt_us * i) // count - done_us
            done_us += step_us
            t_us = t0_us + done_us
            h = step_us * 1e-6
            s = s0 + (s1 - s0) * (done_us / dt_us)
            if airborne:
                w_half = w + 0.5 * h * acc
                u += h * w_half
                if u <= 0.0:  # inelastic landing
                    u, w, airborne = 0.0, 0.0, False
                else:
                    tension, seat = self._axial(t_us, s - u, rate_eff - w_half)
                    acc = (tension - seat - weight - damping * w_half) / mass
                    w = w_half + 0.5 * h * acc
            if not airborne:
                tension, seat = self._axial(t_us, s - u, rate_eff)
                if tension - seat > weight:  # strictly above the weight: lift-off
                    airborne = True
                    acc = (tension - seat - weight) / mass
                    if self._lift_off_us is None:
                        self._lift_off_us = t_us
            if self._captured and not self._latched and latch_ok and s - u <= -p.latch_depth:
                self._latched = True
                self._latch_us = t_us
                self._cable.stop(t_us)
                if p.release_cable_on_latch:
                    self._cable.release()
                if airborne:
                    tension, seat = self._axial(t_us, s - u, rate_eff - w)
                    acc = (tension - seat - weight - damping * w) / mass
        self._lift, self._lift_rate, self._airborne = u, w, airborne

    def _output(
        self,
        now_us: int,
        dt_us: int,
        m: list[list[float]],
        s_prev: float,
        s_eff: float,
        lateral: float,
        cos_tilt: float,
    ) -> DockingSample:
        p = self.params
        n = self._n
        p_s = (m[0][3], m[1][3], m[2][3])
        z_t = (m[0][2], m[1][2], m[2][2])
        u = self._lift
        p_a = _axpy(u, n, self._p_a0)
        lever = _dot(_sub(p_a, p_s), z_t)
        p_c = _axpy(lever, z_t, p_s)
        gap = s_eff - u
        path = max(0.0, p.reel_depth + gap)
        rate_eff = (s_eff - s_prev) / (dt_us * 1e-6) if dt_us > 0 else 0.0
        gap_rate = rate_eff - self._lift_rate
        free_length, _ = self._cable.free_length(now_us)
        zero: Vec3 = (0.0, 0.0, 0.0)
        if not self._captured:
            tension = seat = 0.0
            force = moment = zero
            self._energy_terms = (0.0, 0.0, 0.0, 0.0)
        else:
            tension, seat = self._axial(now_us, gap, gap_rate)
            # Velocity of the effector: backward difference of the poses over the step.
            prev = self._pose_prev
            if dt_us > 0 and prev is not None:
                inv_dt = 1.0 / (dt_us * 1e-6)
                v_o = (
                    (p_s[0] - prev[0][3]) * inv_dt,
                    (p_s[1] - prev[1][3]) * inv_dt,
                    (p_s[2] - prev[2][3]) * inv_dt,
                )
                d_rot = _mul_abt(m, prev)  # R_t·R_prevᵀ
                omega = _scale(0.5 * inv_dt, _vee(d_rot))
            else:
                v_o = omega = zero
            # Lateral spring/damper on the adapter centre's offset from the tool axis.
            off = _sub(p_c, p_a)
            e_lat = _axpy(-_dot(off, n), n, off)
            v_c = _add(v_o, _cross(omega, _sub(p_c, p_s)))
            v_lat = _axpy(-_dot(v_c, n), n, v_c)
            kl, cl = p.lateral_stiffness, p.lateral_damping
            axial = seat - tension
            force = (
                axial * n[0] - kl * e_lat[0] - cl * v_lat[0],
                axial * n[1] - kl * e_lat[1] - cl * v_lat[1],
                axial * n[2] - kl * e_lat[2] - cl * v_lat[2],
            )
            # Rotational springs/dampers on the orientation error R_t·R_dᵀ (rotation vector).
            phi = _rotation_vector(_mul_cols_t(m, self._rot_d_cols))
            phi_n = _dot(phi, n)
            w_n = _dot(omega, n)
            phi_perp = _axpy(-phi_n, n, phi)
            w_perp = _axpy(-w_n, n, omega)
            kt, ct = p.tilt_stiffness, p.tilt_damping
            roll = p.roll_stiffness * phi_n + p.roll_damping * w_n
            moment = (
                -kt * phi_perp[0] - ct * w_perp[0] - roll * n[0],
                -kt * phi_perp[1] - ct * w_perp[1] - roll * n[1],
                -kt * phi_perp[2] - ct * w_perp[2] - roll * n[2],
            )
            stretch = path - free_length
            e_cable = (
                0.5 * p.cable_stiffness * stretch * stretch
                if stretch > 0.0 and not self._cable.released
                else 0.0
            )
            pen = -gap
            e_seat = 0.5 * p.seat_stiffness * pen * pen if (pen > 0.0 or self._latched) else 0.0
            self._energy_terms = (
                e_cable,
                e_seat,
                0.5 * kl * _dot(e_lat, e_lat),
                0.5 * (kt * _dot(phi_perp, phi_perp) + p.roll_stiffness * phi_n * phi_n),
            )
        # Sensor axes S = R_t·mount; reading sign and lever side per ``sensor_axes``.
        mt = self._mount
        sign = self._reading_sign
        cols = [
            (
                m[0][0] * mt[0][j] + m[0][1] * mt[1][j] + m[0][2] * mt[2][j],
                m[1][0] * mt[0][j] + m[1][1] * mt[1][j] + m[1][2] * mt[2][j],
                m[2][0] * mt[0][j] + m[2][1] * mt[1][j] + m[2][2] * mt[2][j],
            )
            for j in range(3)
        ]
        fx, fy, fz = (sign * _dot(force, c) for c in cols)
        mx, my, mz = (sign * _dot(moment, c) for c in cols)
        contact = (fx, fy, fz, mx, my, mz)
        arm = self.lever_sign * lever
        sensor = (fx, fy, fz, mx + arm * fy, my - arm * fx, mz)  # T(±L)·contact
        return DockingSample(
            t_us=now_us,
            captured=self._captured,
            latched=self._latched,
            adapter_airborne=self._airborne,
            gap=gap,
            lateral_offset=lateral,
            misalignment=math.acos(max(-1.0, min(1.0, cos_tilt))),
            lever_arm=lever,
            cable_free_length=free_length,
            cable_length=path,
            cable_tension=tension,
            seat_force=seat,
            adapter_lift=u,
            adapter_velocity=self._lift_rate,
            contact_point=p_c,
            force_base=force,
            moment_base=moment,
            wrench_contact=contact,
            wrench_sensor=sensor,
            capture_us=self._capture_us,
            latch_us=self._latch_us,
            lift_off_us=self._lift_off_us,
        )


# ---------------------------------------------------------------------- float 3-vector helpers
def _vec(values: Any) -> Vec3:
    a, b, c = (float(v) for v in values)
    return (a, b, c)


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def _axpy(k: float, a: Vec3, b: Vec3) -> Vec3:
    """k·a + b."""
    return (k * a[0] + b[0], k * a[1] + b[1], k * a[2] + b[2])


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _mul_abt(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """A·Bᵀ of the rotation parts of two 4×4 row lists."""
    return [
        [a[i][0] * b[j][0] + a[i][1] * b[j][1] + a[i][2] * b[j][2] for j in range(3)]
        for i in range(3)
    ]


def _mul_cols_t(a: list[list[float]], cols: tuple[Vec3, ...]) -> list[list[float]]:
    """A·Dᵀ where D is given by its columns (row j of Dᵀ is column j of D)."""
    return [
        [a[i][0] * cols[0][j] + a[i][1] * cols[1][j] + a[i][2] * cols[2][j] for j in range(3)]
        for i in range(3)
    ]


def _vee(r: list[list[float]]) -> Vec3:
    """(R − Rᵀ)∨ = 2·sin θ·axis."""
    return (r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1])


def _rotation_vector(rot: list[list[float]]) -> Vec3:
    """Axis·angle of a rotation matrix; exact below ~179° (docs/plant.md)."""
    vee = _vee(rot)
    sin2 = math.sqrt(_dot(vee, vee))  # 2·sin θ
    if sin2 < 1e-12:
        return _scale(0.5, vee)
    cos_t = 0.5 * (rot[0][0] + rot[1][1] + rot[2][2] - 1.0)
    return _scale(math.atan2(0.5 * sin2, cos_t) / sin2, vee)
