"""The target impedance M·Δẍ + B·Δẋ + K·Δx = ΔF per Cartesian axis, discretised by Tustin.

SPEC §3 (the paper's eqs. 22–23, coefficients verified): with T the control period,

    ω1 = 4M + 2BT + KT²,   ω2 = −8M + 2KT²,   ω3 = 4M − 2BT + KT²,
    ΔX(n) = [T²(ΔF(n) + 2ΔF(n−1) + ΔF(n−2)) − ω2·ΔX(n−1) − ω3·ΔX(n−2)] / ω1,

i.e. H(z) = T²(z + 1)² / (ω1 z² + ω2 z + ω3), the bilinear image of 1/(M s² + B s + K).
All six axes (x, y, z, rx, ry, rz of the tool frame) run side by side as numpy vectors.

Units are SI (kg, N·s/m, N/m; kg·m², N·m·s/rad, N·m/rad for the rotations), so ΔF in N /
N·m gives ΔX in m / rad. Sign convention (docs/control.md): ΔF = F_ref − F_c with F_c the
force the environment applies to the end effector, and the commanded pose is
X_d = X_r − ΔX, so the arm gives way in the direction it is pushed or pulled.

Known artefact, kept on purpose: with K = 0 the discrete filter has a pole at
z = (4M − 2BT)/(4M + 2BT) (−0.6 for the paper's Z axis at 50 ms), which shows as a
decaying period-2 ripple after a force step. It is what the paper's method does; the
filter reproduces it rather than smoothing it away (SPEC §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AXES = ("x", "y", "z", "rx", "ry", "rz")
AXIS_COUNT = len(AXES)


@dataclass(frozen=True)
class TustinCoefficients:
    """ω1, ω2, ω3 and the numerator gain T² per axis (each shape (6,))."""

    omega1: np.ndarray
    omega2: np.ndarray
    omega3: np.ndarray
    gain: np.ndarray  # T², broadcast per axis

    def poles(self) -> np.ndarray:
        """The two poles per axis, (6, 2) complex: the roots of ω1 z² + ω2 z + ω3."""
        return np.array(
            [
                np.roots([w1, w2, w3])
                for w1, w2, w3 in zip(self.omega1, self.omega2, self.omega3, strict=True)
            ]
        )


def _axis_vector(value: np.ndarray | float | tuple[float, ...], name: str) -> np.ndarray:
    array = np.broadcast_to(np.asarray(value, dtype=np.float64), (AXIS_COUNT,)).copy()
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got {value!r}")
    return array


def tustin_coefficients(
    mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, period: float
) -> TustinCoefficients:
    """SPEC §3's ω1, ω2, ω3 for the given impedance; refuses M ≤ 0, B ≤ 0, K < 0, T ≤ 0.

    M > 0 and B > 0 keep every axis strictly proper and its poles inside the unit circle
    (or at z = 1 for K = 0, the damper's integrator): the bilinear map preserves stability.
    """
    m = _axis_vector(mass, "mass")
    b = _axis_vector(damping, "damping")
    k = _axis_vector(stiffness, "stiffness")
    if not (period > 0.0 and np.isfinite(period)):
        raise ValueError(f"period: expected a finite T > 0 s, got {period!r}")
    if np.any(m <= 0.0) or np.any(b <= 0.0) or np.any(k < 0.0):
        raise ValueError(f"impedance: expected M > 0, B > 0, K >= 0, got {m}, {b}, {k}")
    t = float(period)
    return TustinCoefficients(
        omega1=4.0 * m + 2.0 * b * t + k * t * t,
        omega2=-8.0 * m + 2.0 * k * t * t,
        omega3=4.0 * m - 2.0 * b * t + k * t * t,
        gain=np.full(AXIS_COUNT, t * t),
    )


class AdmittanceFilter:
    """ΔX(n) from ΔF(n) by SPEC §3's recursion, six axes at once; deterministic, no clock.

    The state is the last two inputs and outputs. `reset` clears it (or re-bases it at a
    held ΔX and a steady ΔF, so a switch starts without an impulse); `set_impedance`
    changes the gains keeping the history; `hold_output` overwrites the output history of
    some axes (anti-windup when a command limit clips them).
    """

    def __init__(
        self,
        mass: np.ndarray,
        damping: np.ndarray,
        stiffness: np.ndarray,
        period: float,
    ) -> None:
        self.period = float(period)
        self.coefficients = tustin_coefficients(mass, damping, stiffness, period)
        self._mass = _axis_vector(mass, "mass")
        self._damping = _axis_vector(damping, "damping")
        self._stiffness = _axis_vector(stiffness, "stiffness")
        self._f1 = np.zeros(AXIS_COUNT)
        self._f2 = np.zeros(AXIS_COUNT)
        self._x1 = np.zeros(AXIS_COUNT)
        self._x2 = np.zeros(AXIS_COUNT)

    @property
    def impedance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (M, B, K)."""
        return self._mass.copy(), self._damping.copy(), self._stiffness.copy()

    @property
    def output(self) -> np.ndarray:
        """The latest ΔX (a copy)."""
        return self._x1.copy()

    def reset(
        self,
        delta_x: np.ndarray | float = 0.0,
        delta_f: np.ndarray | float = 0.0,
    ) -> None:
        """Restart from ΔX(n−1) = ΔX(n−2) = delta_x and ΔF(n−1) = ΔF(n−2) = delta_f.

        With the defaults the filter is at rest; re-basing at the current ΔF stops the
        T²·(ΔF(n−1) + ΔF(n−2)) terms from kicking a freshly reset output.
        """
        x = _axis_vector(delta_x, "delta_x")
        f = _axis_vector(delta_f, "delta_f")
        self._x1, self._x2 = x.copy(), x.copy()
        self._f1, self._f2 = f.copy(), f.copy()

    def set_impedance(self, mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> None:
        """New M, B, K from the next step on; the input/output history is kept."""
        self.coefficients = tustin_coefficients(mass, damping, stiffness, self.period)
        self._mass = _axis_vector(mass, "mass")
        self._damping = _axis_vector(damping, "damping")
        self._stiffness = _axis_vector(stiffness, "stiffness")

    def hold_output(self, axes: np.ndarray, value: np.ndarray) -> None:
        """Set ΔX(n−1) = ΔX(n−2) = value on the `axes` mask: the filter then continues from
        a standstill at the clipped value instead of winding up behind a limit."""
        mask = np.broadcast_to(np.asarray(axes, dtype=bool), (AXIS_COUNT,))
        target = _axis_vector(value, "value")
        self._x1 = np.where(mask, target, self._x1)
        self._x2 = np.where(mask, target, self._x2)

    def step(self, delta_f: np.ndarray) -> np.ndarray:
        """One cycle: ΔF(n) (6,) in N / N·m → ΔX(n) (6,) in m / rad (a new array)."""
        f0 = np.asarray(delta_f, dtype=np.float64)
        if f0.shape != (AXIS_COUNT,):
            raise ValueError(f"delta_f: expected shape ({AXIS_COUNT},), got {f0.shape}")
        c = self.coefficients
        x0 = (
            c.gain * (f0 + 2.0 * self._f1 + self._f2) - c.omega2 * self._x1 - c.omega3 * self._x2
        ) / c.omega1
        self._f2, self._f1 = self._f1, f0.copy()
        self._x2, self._x1 = self._x1, x0
        return x0.copy()
