"""Signal chain of the emulated six-axis F/T sensor: true wrench in, INT32 counts out.

Plain deterministic logic with no CANopen in it, so it can be tested sample by sample and
reused by the plant. Per sample (one per SYNC), per axis, in the order a strain-gauge
sensor with a digital front end does it:

1. ``raw = true + bias(t) + noise`` — the gauge signal in N or N·m. The bias (the paper's
   zero drift F_b, SPEC §3) is a constant offset, a linear drift in bench time
   (``offset + rate·t``) and an optional random walk (std ``walk·√Δt`` per sample).
   Noise is white Gaussian with a per-axis standard deviation.
2. Saturation: ``|raw| > rated range`` clips the axis to ±range and sets its status bit
   (bits 0–5) and bits 30 and 31. Exactly at the range is still in range. The clip is on
   the gauge signal, before filter and tare, because that is where a real sensor
   saturates (its ADC), whatever digital offset is applied later.
3. Optional first-order low-pass, discretised exactly for the bench time between samples
   (zero-order-hold step invariance): ``y += (1 − exp(−Δt/τ))·(u − y)``, τ = 1/(2π·f_c).
   The first filtered sample starts the state at its input, so switching on gives no step.
4. Tare: a request is executed at the next sample, whose (biased, noisy, filtered) reading
   becomes the offset subtracted from then on, as ATI and CiA devices do ("bias"), so that
   sample itself reads zero. Clearing the tare also acts at the next sample.
5. Quantisation: ``counts = rint(value · counts_per_unit)`` (round half to even).

Determinism: the generator is numpy ``Generator(PCG64(seed))`` and every sample draws
exactly 12 standard normals (6 noise, then 6 random-walk), whatever the configuration,
filter, tare or saturation state, so a given seed and sample schedule always gives the
same counts.

Ranges (``FtSensorParameters`` defaults), fit for a 750 kg arm docking to a 1200 N
adapter with ~340 N measured peaks: Fx, Fy ±2000 N; Fz ±4000 N (adapter weight, end
effector weight under 1 g on the ground, ~2× margin); Tx, Ty, Tz ±1000 N·m (2000 N lateral
at the ~0.5 m lever of the end effector; one torque range keeps one counts-per-N·m).
SPEC's example 500 N / 900 N / 20 N·m is a small wrist sensor: 900 N axial is below the
adapter weight and 20 N·m saturates at 340 N on a 6 cm lever, so it would clip in every
docking. Scale 10,000 counts per N and per N·m: 0.1 mN resolution, far below the noise,
and INT32 headroom of 2³¹/(2·4000·10⁴) ≈ 27 even for a tared full-scale swing (the output
after tare can reach twice the range, which the parameters' validation checks).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AXES",
    "DRAWS_PER_SAMPLE",
    "FILTER_CUTOFFS_HZ",
    "FORCE_UNIT_NEWTON",
    "INT32_MAX",
    "TORQUE_UNIT_NEWTON_METRE",
    "FtSample",
    "FtSensorModel",
    "FtSensorParameters",
    "Status",
    "Wrench",
]

#: Axis names in object order (0x6000:1–6).
AXES: tuple[str, ...] = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
#: A value per axis: Fx, Fy, Fz in N, Tx, Ty, Tz in N·m.
Wrench = tuple[float, float, float, float, float, float]

INT32_MAX = 2**31 - 1
U32_MAX = 2**32 - 1
#: Unit codes of 0x2021:2F/:30, after ATI's F/T unit-code table (1 lbf, 2 N, …; 1 lbf·in,
#: 2 lbf·ft, 3 N·m, …). The emulated sensor reports in N and N·m only.
FORCE_UNIT_NEWTON = 2
TORQUE_UNIT_NEWTON_METRE = 3
#: Low-pass cut-offs (Hz) of filter selections 1–8 (0 = off): 40 Hz halved per step, so
#: a useful choice exists for any SYNC period from 4 ms to 50 ms.
FILTER_CUTOFFS_HZ: tuple[float, ...] = tuple(40.0 / 2**k for k in range(8))
#: Standard normals drawn per sample: 6 noise, 6 random-walk increments.
DRAWS_PER_SAMPLE = 12
#: Samples whose draws are taken from the generator at once. The sequence of normals is the
#: same as one call per sample (each value comes from the bit stream alone), but a call
#: costs a lock and a release of the GIL (another thread may take it): one per 64 samples.
DRAW_BATCH = 64
_MAX_FILTER_SELECTIONS = 15  # 4 bits of 0x7010:1


class Status:
    """Bits of the status word 0x6010 (see the module docstring of sensor.ft_sensor)."""

    AXIS_SATURATED_MASK = 0x0000_003F  # bit k: axis k (Fx..Tz) over its range this sample
    ACQUISITION_STALLED = 1 << 26  # injected dropout, when flagged
    DEVICE_FAULT = 1 << 27  # forced error
    FILTER_ON = 1 << 28
    TARE_ACTIVE = 1 << 29
    RANGE_EXCEEDED = 1 << 30
    ANY_ERROR = 1 << 31
    #: Conditions that set ANY_ERROR.
    ERRORS = RANGE_EXCEEDED | DEVICE_FAULT | ACQUISITION_STALLED


def _quantise(values: Iterable[float], counts_per_unit: Iterable[int]) -> tuple[int, ...]:
    """``rint(value × counts_per_unit)`` per axis, half to even: Python's ``round`` of a float
    is that exactly (what ``int(np.rint(·))`` gives, at a fraction of its cost per sample)."""
    return tuple(round(v * c) for v, c in zip(values, counts_per_unit, strict=True))


def _six(values: Iterable[float], name: str) -> Wrench:
    out = tuple(float(v) for v in values)
    if len(out) != 6:
        raise ValueError(f"{name} needs 6 values (Fx Fy Fz Tx Ty Tz), got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite: {out}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class FtSensorParameters:
    """Everything that makes one sensor: ranges, scale, bias, drift, noise, filters, seed.

    Per-axis tuples are Fx, Fy, Fz (N) then Tx, Ty, Tz (N·m); rates per second, random
    walk in unit/√s. Defaults are a plausible large sensor with a few newtons of zero
    offset and slow thermal drift (the controller has to tare it, as on the bench);
    :meth:`ideal` is the same sensor without bias, drift or noise.
    """

    rated_range: Wrench = (2000.0, 2000.0, 4000.0, 1000.0, 1000.0, 1000.0)
    counts_per_force: int = 10_000
    counts_per_torque: int = 10_000
    bias_offset: Wrench = (4.0, -3.0, 8.0, 0.4, -0.3, 0.2)
    drift_rate: Wrench = (0.002, -0.002, 0.005, 0.0002, -0.0002, 0.0001)
    drift_walk: Wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    noise_std: Wrench = (0.3, 0.3, 0.6, 0.05, 0.05, 0.05)
    filter_cutoffs_hz: tuple[float, ...] = FILTER_CUTOFFS_HZ
    seed: int = 0
    force_unit: int = field(default=FORCE_UNIT_NEWTON, init=False)
    torque_unit: int = field(default=TORQUE_UNIT_NEWTON_METRE, init=False)

    def __post_init__(self) -> None:
        for name in ("rated_range", "bias_offset", "drift_rate", "drift_walk", "noise_std"):
            object.__setattr__(self, name, _six(getattr(self, name), name))
        cutoffs = tuple(float(f) for f in self.filter_cutoffs_hz)
        object.__setattr__(self, "filter_cutoffs_hz", cutoffs)
        for name in ("counts_per_force", "counts_per_torque"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 < value <= U32_MAX:
                raise ValueError(f"{name} must be an integer in 1..2^32-1, not {value!r}")
        if any(r <= 0 for r in self.rated_range):
            raise ValueError(f"rated ranges must be > 0: {self.rated_range}")
        # After tare the output may swing to twice the range (clipped reading minus a
        # clipped offset): that must still fit INT32, and the range (0x2021:31-36) U32.
        for axis, r, cpu in zip(AXES, self.rated_range, self.counts_per_unit, strict=True):
            if 2 * round(r * cpu) > INT32_MAX:
                raise ValueError(f"{axis}: 2 x {r} x {cpu} counts overflows INT32")
        if any(s < 0 for s in (*self.noise_std, *self.drift_walk)):
            raise ValueError("noise_std and drift_walk must be >= 0")
        if len(cutoffs) > _MAX_FILTER_SELECTIONS or not all(
            math.isfinite(f) and f > 0 for f in cutoffs
        ):
            raise ValueError(f"filter_cutoffs_hz: up to 15 finite cut-offs > 0, not {cutoffs}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, not {self.seed!r}")

    @classmethod
    def ideal(cls, **changes: object) -> FtSensorParameters:
        """No offset, drift or noise (then ``changes``): counts follow the true wrench."""
        zero = (0.0,) * 6
        base: dict[str, object] = {
            "bias_offset": zero, "drift_rate": zero, "drift_walk": zero, "noise_std": zero,
        }
        base.update(changes)
        return cls(**base)  # type: ignore[arg-type]

    @property
    def counts_per_unit(self) -> tuple[int, int, int, int, int, int]:
        """Counts per N (forces) and per N·m (torques), per axis."""
        f, t = self.counts_per_force, self.counts_per_torque
        return (f, f, f, t, t, t)

    @property
    def range_counts(self) -> tuple[int, ...]:
        """Rated range of each axis in counts (0x2021:31–36)."""
        return tuple(
            round(r * c) for r, c in zip(self.rated_range, self.counts_per_unit, strict=True)
        )

    def to_counts(self, wrench: Sequence[float]) -> tuple[int, ...]:
        """Quantise a wrench (N, N·m) to counts: ``rint(value × counts_per_unit)``."""
        return _quantise(_six(wrench, "wrench"), self.counts_per_unit)

    def to_wrench(self, counts: Sequence[int]) -> Wrench:
        """Counts back to N and N·m (what the controller computes: counts / cpf or cpt)."""
        if len(counts) != 6:
            raise ValueError("counts needs 6 values")
        return tuple(  # type: ignore[return-value]
            int(n) / c for n, c in zip(counts, self.counts_per_unit, strict=True)
        )

    def filter_tau_s(self, selection: int) -> float | None:
        """Time constant of filter ``selection`` (None for 0 = off); ValueError if unknown."""
        if selection == 0:
            return None
        if not 1 <= selection <= len(self.filter_cutoffs_hz):
            raise ValueError(
                f"filter selection {selection} not in 0..{len(self.filter_cutoffs_hz)}"
            )
        return 1.0 / (2.0 * math.pi * self.filter_cutoffs_hz[selection - 1])


@dataclass(frozen=True, slots=True)
class FtSample:
    """One sample as the device publishes it."""

    t_us: int
    counter: int  # 0x6020, samples since reset (mod 2^32)
    counts: tuple[int, ...]  # 0x6000:1–6
    status: int  # 0x6010 bits of the signal chain (the node adds fault bits)


class FtSensorModel:
    """The signal chain of one sensor (see the module docstring)."""

    def __init__(self, params: FtSensorParameters | None = None) -> None:
        self.params = params if params is not None else FtSensorParameters()
        self._rng = np.random.Generator(np.random.PCG64(self.params.seed))
        self._drawn: list[float] = []  # normals taken from the generator, not used yet
        self._next_draw = 0
        self._true: Wrench = (0.0,) * 6  # type: ignore[assignment]
        self._walk = [0.0] * 6
        self._last_t_us: int | None = None
        self._t0_us = 0  # origin of the linear drift
        self.reset()

    # -- inputs ----------------------------------------------------------------------

    def set_true_wrench(self, wrench: Sequence[float]) -> None:
        """The wrench the sensor really feels, in its frame (N, N·m)."""
        self._true = _six(wrench, "wrench")

    @property
    def true_wrench(self) -> Wrench:
        """The wrench last set by :meth:`set_true_wrench`."""
        return self._true

    def set_filter(self, selection: int) -> None:
        """Select the low-pass filter (0 = off); the state restarts when switched on."""
        tau = self.params.filter_tau_s(selection)
        if tau is None:
            self._filter_state = None
        self._filter_selection = selection
        self._tau = tau

    @property
    def filter_selection(self) -> int:
        """Current filter selection (0 = off)."""
        return self._filter_selection

    def request_tare(self) -> None:
        """Take the next sample's reading as zero (cancels a pending clear)."""
        self._pending = "tare"

    def request_clear_tare(self) -> None:
        """Stop subtracting the tare offset from the next sample on (cancels a pending tare)."""
        self._pending = "clear"

    @property
    def tare_pending(self) -> bool:
        """True while a tare or clear-tare request waits for the next sample."""
        return self._pending is not None

    @property
    def tare_offset(self) -> Wrench | None:
        """The offset being subtracted (None when no tare is active)."""
        return self._tare

    def reset(self) -> None:
        """Device reset: counter 0, tare and filter state gone, filter off.

        The generator, the random walk and the time base are physics, not device state:
        they carry on, so a reset does not replay the same noise.
        """
        self.counter = 0
        self._tare: Wrench | None = None
        self._pending: str | None = None
        self._filter_state: list[float] | None = None
        self._filter_selection = 0
        self._tau: float | None = None
        self.last: FtSample | None = None

    def restart_physics(self, t_us: int) -> None:
        """Start the generator (from the seed), the random walk and the drift's time base
        over at bench time ``t_us``: a bench that lets a controller boot for however long it
        takes makes every run identical from its control start on."""
        self._rng = np.random.Generator(np.random.PCG64(self.params.seed))
        self._drawn = []
        self._next_draw = 0
        self._walk = [0.0] * 6
        self._t0_us = int(t_us)
        self._last_t_us = None

    def bias(self, t_us: int) -> Wrench:
        """The zero drift F_b at bench time ``t_us`` (offset + rate·t + random walk so far)."""
        t_s = (t_us - self._t0_us) * 1e-6
        p = self.params
        return tuple(  # type: ignore[return-value]
            o + r * t_s + w
            for o, r, w in zip(p.bias_offset, p.drift_rate, self._walk, strict=True)
        )

    # -- one sample ------------------------------------------------------------------

    def sample(self, t_us: int) -> FtSample:
        """Take the sample of bench time ``t_us`` (µs, not before the previous sample)."""
        t_us = int(t_us)
        last = self._last_t_us
        if last is not None and t_us < last:
            raise ValueError(f"sample time {t_us} us is before the previous one ({last} us)")
        dt_s = 0.0 if last is None else (t_us - last) * 1e-6
        self._last_t_us = t_us
        p = self.params
        draws = self._draws()

        root_dt = math.sqrt(dt_s)
        walk = self._walk
        for k, (rate, draw) in enumerate(zip(p.drift_walk, draws[6:], strict=True)):
            walk[k] += rate * root_dt * draw
        bias = self.bias(t_us)

        status = 0
        gauge = []
        for k, (true, b, std, draw, limit) in enumerate(zip(
                self._true, bias, p.noise_std, draws, p.rated_range, strict=False)):
            raw = true + b + std * draw
            if raw > limit or raw < -limit:
                status |= 1 << k
                raw = limit if raw > 0 else -limit
            gauge.append(raw)
        if status:
            status |= Status.RANGE_EXCEEDED | Status.ANY_ERROR

        reading = self._filter(gauge, dt_s)
        if self._pending == "tare":
            self._tare = tuple(reading)  # type: ignore[assignment]
        elif self._pending == "clear":
            self._tare = None
        self._pending = None
        if self._tare is not None:
            reading = [r - z for r, z in zip(reading, self._tare, strict=True)]
            status |= Status.TARE_ACTIVE
        if self._tau is not None:
            status |= Status.FILTER_ON

        counts = _quantise(reading, p.counts_per_unit)
        self.counter = (self.counter + 1) & U32_MAX
        self.last = FtSample(t_us, self.counter, counts, status)
        return self.last

    def _draws(self) -> list[float]:
        """This sample's DRAWS_PER_SAMPLE standard normals (always 12)."""
        start = self._next_draw
        if start >= len(self._drawn):
            self._drawn = self._rng.standard_normal(DRAWS_PER_SAMPLE * DRAW_BATCH).tolist()
            start = 0
        self._next_draw = start + DRAWS_PER_SAMPLE
        return self._drawn[start:start + DRAWS_PER_SAMPLE]

    def _filter(self, u: list[float], dt_s: float) -> list[float]:
        if self._tau is None:
            return u
        state = self._filter_state
        if state is None:
            self._filter_state = list(u)
            return list(u)
        alpha = -math.expm1(-dt_s / self._tau)  # 1 − e^(−Δt/τ), exact for a held input
        for k in range(6):
            state[k] += alpha * (u[k] - state[k])
        return list(state)
