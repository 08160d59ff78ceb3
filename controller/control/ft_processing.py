"""From the F/T sensor's frames to the contact wrench the control law uses (SPEC §3, §5).

Per sample, in this order:

1. Qualify the sample (`SampleGate`) by its counter 0x6020 (U32, modulo 2³²) and status
   0x6010: the same counter as last cycle is a stale sample; counter 0 before any other
   means "no sample yet", while 2³² − 1 → 0 is an ordinary step (the wrap); a step of
   2³¹ or more is a counter that went back (a sensor reset): that sample is rejected and
   tracking restarts from it (a reset after 2³¹ samples, 3.4 years at 20 Hz, cannot be
   told from a gap and counts as missed samples); status bit 31 (any error) or bit 30
   (sensing range exceeded) makes a fresh sample unusable. Only the documented protocol
   is used (the sensor's EDS header, SPEC §5).
2. Counts → N and N·m with the counts per unit read from the device, 0x2021:0x37 (per N)
   and 0x2021:0x38 (per N·m), after checking its unit codes 0x2021:0x2F = 2 (N) and
   0x2021:0x30 = 3 (N·m) (`FtCalibration`).
3. Zero drift (eq. 20): F_c = F_a − F_b, with F_b the mean of N unloaded fresh samples
   (`BiasCapture`). The sensor's own tare (0x7010:1 bit 0) is not used: the paper's method
   is a software bias, and keeping it in software lets the log show it.
4. Lever arm (eq. 21): the sensor sits a distance L from the contact point, so
   F_sensor = T(L)·F_contact with T = identity except T[3][1] = L and T[4][0] = −L (rows
   and columns Fx Fy Fz Mx My Mz). T = I + N with N² = 0 (N's only entries are in rows 3,
   4 and columns 0, 1), so T(L)⁻¹ = I − N = T(−L): the controller recovers the contact
   wrench as F_contact = T(−L)·F_sensor, exactly, with no matrix inversion.

Geometry of T(L): moving a wrench from the contact point P to the sensor origin O adds
(P − O) × F to the moment. With P − O = s·L·ẑ that is Mx += −s·L·Fy, My += s·L·Fx, so
SPEC's T(L) is the case s = −1 (the contact on the sensor's −z side). `contact_side`
selects s; the default −1 reproduces SPEC's matrix, which is the contract with the plant:
a plant built to SPEC computes F_sensor = T(L)·F_contact with exactly this T, and the
controller inverts exactly that (docs/control.md).

5. Into the control's convention (`tool_wrench`): the law wants F_c, the wrench the
   environment applies to the end effector, in tool-frame axes. The sensor's axes are a
   mounting datum R_TS (v_tool = R_TS·v_sensor; the bench mounts it turned by Rx(π), so
   z_S points into the arm) and its reading may be the arm's wrench on the effector (the
   negative of the environment's): F_c = sign·diag(R_TS, R_TS)·F_contact,S. Bias and
   lever arm are applied before, in the sensor frame, where T(L) is the exact statics.

L itself: L0 − v·(t − t_start) while tightening (the paper), or L_seated + gap when a
measured gap is available, clamped to [L0 − seat travel, L0] (`lever_arm_length`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from controller.config import FtConfig
from controller.control.frames import matmul

AXIS_COUNT = 6
U32_MODULO = 2**32
HALF_RANGE = 2**31  # a counter step this large or larger is a step backwards
STATUS_RANGE_EXCEEDED = 1 << 30
STATUS_ANY_ERROR = 1 << 31
FORCE_UNIT_NEWTON = 2  # 0x2021:0x2F, ATI's unit-code table
TORQUE_UNIT_NEWTON_METRE = 3  # 0x2021:0x30
_ZEROS = np.zeros(AXIS_COUNT)
_ZEROS.setflags(write=False)


class SampleQuality(Enum):
    """What one cycle's sample is worth; only FRESH samples are used."""

    FRESH = "fresh"
    STALE = "stale"  # the counter did not move: no new sample this cycle
    NO_SAMPLE = "no sample"  # counter 0: the sensor has not sampled since reset
    BACKWARDS = "counter went back"  # the sensor was reset; tracking restarts
    ERROR = "status error"  # bit 31
    RANGE_EXCEEDED = "range exceeded"  # bit 30

    @property
    def usable(self) -> bool:
        return self is SampleQuality.FRESH


@dataclass(frozen=True)
class GateResult:
    quality: SampleQuality
    missed: int  # samples skipped between the previous counter and this one (0 normally)


class SampleGate:
    """Stale-sample rejection by the sample counter (U32, wrapping) and the status bits."""

    def __init__(self) -> None:
        self._last: int | None = None

    @property
    def last_counter(self) -> int | None:
        return self._last

    def reset(self) -> None:
        """Forget the last counter (e.g. after the sensor was reconfigured)."""
        self._last = None

    def classify(self, counter: int, status: int) -> GateResult:
        """Qualify the sample carrying `counter` and `status` (both U32)."""
        if not (0 <= counter < U32_MODULO and 0 <= status < U32_MODULO):
            raise ValueError(f"counter and status must be U32, got {counter!r}, {status!r}")
        missed = 0
        if self._last is None:
            if counter == 0:
                return GateResult(SampleQuality.NO_SAMPLE, 0)
        else:
            step = (counter - self._last) % U32_MODULO
            if step == 0:
                return GateResult(SampleQuality.STALE, 0)
            if step >= HALF_RANGE:
                # Went back: the sensor was reset (0 = it has not sampled again yet).
                self._last = counter if counter != 0 else None
                return GateResult(SampleQuality.BACKWARDS, 0)
            missed = step - 1  # 2³² − 1 → 0 is a normal step: the counter wraps
        self._last = counter
        if status & STATUS_ANY_ERROR:
            return GateResult(SampleQuality.ERROR, missed)
        if status & STATUS_RANGE_EXCEEDED:
            return GateResult(SampleQuality.RANGE_EXCEEDED, missed)
        return GateResult(SampleQuality.FRESH, missed)


@dataclass(frozen=True)
class FtCalibration:
    """Counts per N and per N·m, as read from 0x2021:0x37 and 0x2021:0x38."""

    counts_per_force: float
    counts_per_torque: float

    def __post_init__(self) -> None:
        for name in ("counts_per_force", "counts_per_torque"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")

    @classmethod
    def from_device(
        cls, force_unit: int, torque_unit: int, counts_per_force: float, counts_per_torque: float
    ) -> FtCalibration:
        """From the four 0x2021 entries; refuses units other than N and N·m."""
        if force_unit != FORCE_UNIT_NEWTON or torque_unit != TORQUE_UNIT_NEWTON_METRE:
            raise ValueError(
                f"0x2021:2F/:30: expected units N ({FORCE_UNIT_NEWTON}) and N·m "
                f"({TORQUE_UNIT_NEWTON_METRE}), got {force_unit!r} and {torque_unit!r}"
            )
        return cls(float(counts_per_force), float(counts_per_torque))

    def to_wrench(self, counts: np.ndarray) -> np.ndarray:
        """INT32 counts Fx Fy Fz Tx Ty Tz → N, N·m (6,)."""
        raw = np.asarray(counts, dtype=np.float64)
        if raw.shape != (AXIS_COUNT,):
            raise ValueError(f"counts: expected shape ({AXIS_COUNT},), got {raw.shape}")
        return raw / self._scale

    @functools.cached_property
    def _scale(self) -> np.ndarray:
        """The counts per unit of each axis (built once; the fields are frozen)."""
        scale = np.array([self.counts_per_force] * 3 + [self.counts_per_torque] * 3)
        scale.setflags(write=False)
        return scale


class BiasCapture:
    """The zero drift F_b: the mean of the first `samples` fresh wrenches offered."""

    def __init__(self, samples: int) -> None:
        if samples < 1:
            raise ValueError(f"samples: expected at least 1, got {samples!r}")
        self.samples = samples
        self._sum = np.zeros(AXIS_COUNT)
        self._count = 0
        self._bias: np.ndarray | None = None

    @property
    def ready(self) -> bool:
        return self._bias is not None

    @property
    def count(self) -> int:
        return self._count

    @property
    def bias(self) -> np.ndarray:
        """F_b (6,); zeros until the capture is complete."""
        return np.zeros(AXIS_COUNT) if self._bias is None else self._bias.copy()

    def restart(self) -> None:
        """Discard the captured bias and collect afresh."""
        self._sum = np.zeros(AXIS_COUNT)
        self._count = 0
        self._bias = None

    def remove(self, wrench: np.ndarray) -> np.ndarray:
        """wrench − F_b (a new array; F_b is zeros until the capture is complete)."""
        return wrench - (_ZEROS if self._bias is None else self._bias)

    def add(self, wrench: np.ndarray) -> bool:
        """Offer one unloaded fresh sample; returns True once F_b is available."""
        if self._bias is not None:
            return True
        self._sum += np.asarray(wrench, dtype=np.float64)
        self._count += 1
        if self._count >= self.samples:
            self._bias = self._sum / self._count
        return self._bias is not None


def lever_arm_matrix(length: float, contact_side: int = -1) -> np.ndarray:
    """T(L) (6×6): F_sensor = T(L)·F_contact; contact_side −1 is SPEC §3's matrix."""
    t = np.eye(AXIS_COUNT)
    t[3, 1] = -contact_side * length
    t[4, 0] = contact_side * length
    return t


def contact_from_sensor(wrench: np.ndarray, length: float, contact_side: int = -1) -> np.ndarray:
    """F_contact = T(L)⁻¹·F_sensor = T(−L)·F_sensor (the inverse is exact, N² = 0)."""
    w = np.asarray(wrench, dtype=np.float64)
    out = w.copy()
    out[3] = w[3] + contact_side * length * w[1]
    out[4] = w[4] - contact_side * length * w[0]
    return out


def tool_wrench(wrench: np.ndarray, sensor_axes: np.ndarray, sign: float) -> np.ndarray:
    """A sensor-frame wrench (6,) as F_c in tool axes: sign·(R_TS·F, R_TS·M)."""
    w = np.asarray(wrench, dtype=np.float64)
    r = np.asarray(sensor_axes, dtype=np.float64)
    return sign * np.concatenate([matmul(r, w[:3]), matmul(r, w[3:])])


def lever_arm_length(
    t: float,
    tighten_start: float | None,
    initial: float,
    speed: float,
    seat_travel: float,
    gap: float | None = None,
) -> float:
    """L (m): L_seated + gap if a gap is measured, else L0 − v·(t − t_start) while tightening.

    Clamped to [L0 − seat_travel, L0]: the lever never grows past its start nor shrinks
    past the seated one, whatever a noisy gap or a late clock says.
    """
    seated = initial - seat_travel
    if gap is not None and math.isfinite(gap):
        length = seated + gap
    elif tighten_start is None or t <= tighten_start:
        length = initial
    else:
        length = initial - speed * (t - tighten_start)
    return min(max(length, seated), initial)


@dataclass(frozen=True)
class FtReading:
    """One cycle of the processed sensor: what to feed the law and what to log."""

    quality: SampleQuality
    missed: int
    fresh: bool
    raw: np.ndarray | None  # F_a (N, N·m, sensor frame) of this sample, None when not fresh
    wrench: np.ndarray  # F_c (tool axes) to use: this sample's, or the last fresh one held
    lever_arm: float  # L used (m)
    bias_ready: bool


class FtProcessor:
    """Gate → counts to units → bias → lever arm → tool axes, for one sensor; deterministic.

    `start_bias_capture` makes the next `bias_samples` fresh samples the zero drift (the
    caller starts it while the tool is unloaded). Unusable samples change nothing but the
    reported quality: the previous contact wrench is held (zero-order hold) and the safety
    supervisor counts the unusable cycles. The defaults (sensor axes = tool axes, reading =
    the environment's wrench) suit tests; the run loop builds it with `from_config`.
    """

    def __init__(
        self,
        calibration: FtCalibration,
        bias_samples: int,
        contact_side: int = -1,
        sensor_axes: np.ndarray | None = None,
        reading_sign: float = 1.0,
    ) -> None:
        if contact_side not in (-1, 1):
            raise ValueError(f"contact_side: expected -1 or 1, got {contact_side!r}")
        if reading_sign not in (-1.0, 1.0):
            raise ValueError(f"reading_sign: expected -1 or 1, got {reading_sign!r}")
        self.calibration = calibration
        self.contact_side = contact_side
        self.sensor_axes = np.eye(3) if sensor_axes is None else np.array(sensor_axes, float)
        self.reading_sign = float(reading_sign)
        self.gate = SampleGate()
        self.bias = BiasCapture(bias_samples)
        self.capturing_bias = False
        self._held = np.zeros(AXIS_COUNT)

    @classmethod
    def from_config(cls, ft: FtConfig, calibration: FtCalibration) -> FtProcessor:
        """The processor of the configured control sensor (calibration read from it)."""
        sign = -1.0 if ft.reading == "arm_on_effector" else 1.0
        return cls(calibration, ft.bias_samples, ft.contact_side, np.array(ft.sensor_axes), sign)

    def start_bias_capture(self) -> None:
        self.bias.restart()
        self.capturing_bias = True

    def process(self, counts: np.ndarray, status: int, counter: int, lever_arm: float) -> FtReading:
        """One cycle's TPDO contents (6 counts, status, counter) and the current L."""
        gate = self.gate.classify(int(counter), int(status))
        if not gate.quality.usable:
            return FtReading(
                gate.quality,
                gate.missed,
                False,
                None,
                self._held.copy(),
                lever_arm,
                self.bias.ready,
            )
        raw = self.calibration.to_wrench(counts)
        if self.capturing_bias and self.bias.add(raw):
            self.capturing_bias = False
        sensor = self.bias.remove(raw)
        at_contact = contact_from_sensor(sensor, lever_arm, self.contact_side)
        contact = tool_wrench(at_contact, self.sensor_axes, self.reading_sign)
        self._held = contact
        return FtReading(
            gate.quality, gate.missed, True, raw, contact.copy(), lever_arm, self.bias.ready
        )
