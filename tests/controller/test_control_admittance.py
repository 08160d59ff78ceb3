"""The Tustin admittance filter against scipy's own bilinear transform and lfilter.

Tolerance: both sides evaluate the same rational function H(z) = T²(z+1)²/(ω1z²+ω2z+ω3);
scipy normalises by ω1 first, the filter divides at the end, so they differ only by
rounding. Each step adds a few ulps (≈ 1e-16 relative) and a marginal pole (z = 1, the
K = 0 damper's integrator) accumulates them at most linearly: over N = 2000 steps
≲ 10·N·2.2e-16 ≈ 5e-12 of max|ΔX|. 1e-9 of max|ΔX| is that bound with a margin of 200.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controller.config import load_config
from controller.control.admittance import AdmittanceFilter, tustin_coefficients

T = 0.05
N = 2000
RTOL = 1e-9


@pytest.fixture(scope="module")
def impedance() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return load_config().control.impedance.arrays()


def _inputs() -> dict[str, np.ndarray]:
    n = np.arange(N)
    rng = np.random.default_rng(20140108)
    scale = np.array([100.0, 100.0, 300.0, 20.0, 20.0, 20.0])  # N, N·m
    return {
        "step": np.outer(np.ones(N), scale),
        "ramp": np.outer(n * T, scale),
        "random": rng.standard_normal((N, 6)) * scale,
    }


@pytest.mark.parametrize("kind", ["step", "ramp", "random"])
def test_filter_matches_scipy_bilinear_lfilter(kind: str, impedance) -> None:
    mass, damping, stiffness = impedance
    force = _inputs()[kind]
    filt = AdmittanceFilter(mass, damping, stiffness, T)
    ours = np.array([filt.step(f) for f in force])
    for axis in range(6):
        b, a = signal.bilinear([1.0], [mass[axis], damping[axis], stiffness[axis]], fs=1 / T)
        reference = signal.lfilter(b, a, force[:, axis])
        scale = np.max(np.abs(reference))
        assert scale > 0
        np.testing.assert_allclose(ours[:, axis], reference, rtol=0, atol=RTOL * scale)


def test_coefficients_are_the_paper_formulas_and_scipys(impedance) -> None:
    mass, damping, stiffness = impedance
    c = tustin_coefficients(mass, damping, stiffness, T)
    np.testing.assert_allclose(c.omega1, 4 * mass + 2 * damping * T + stiffness * T**2, rtol=1e-15)
    np.testing.assert_allclose(c.omega2, -8 * mass + 2 * stiffness * T**2, rtol=1e-15)
    np.testing.assert_allclose(c.omega3, 4 * mass - 2 * damping * T + stiffness * T**2, rtol=1e-15)
    for axis in range(6):
        b, a = signal.bilinear([1.0], [mass[axis], damping[axis], stiffness[axis]], fs=1 / T)
        np.testing.assert_allclose(b, T**2 * np.array([1, 2, 1]) / c.omega1[axis], rtol=1e-12)
        np.testing.assert_allclose(
            a,
            np.array([c.omega1[axis], c.omega2[axis], c.omega3[axis]]) / c.omega1[axis],
            rtol=1e-12,
            atol=1e-15,
        )


def test_pure_damper_pole_and_its_period_two_ripple_are_kept(impedance) -> None:
    """K = 0 (paper's Z): poles 1 and (4M − 2BT)/(4M + 2BT) = −0.6; a force step leaves a
    decaying alternating component in the velocity — the documented artefact."""
    mass, damping, stiffness = impedance
    c = tustin_coefficients(mass, damping, stiffness, T)
    poles = np.sort_complex(c.poles()[2])
    expected = (4 * 500.0 - 2 * 8.0e4 * T) / (4 * 500.0 + 2 * 8.0e4 * T)
    assert expected == pytest.approx(-0.6)
    np.testing.assert_allclose(poles, [expected, 1.0], atol=1e-12)
    filt = AdmittanceFilter(mass, damping, stiffness, T)
    force = np.zeros(6)
    force[2] = 320.0
    x = np.array([filt.step(force)[2] for _ in range(12)])
    velocity = np.diff(x) / T
    steady = 320.0 / 8.0e4  # F/B
    deviation = velocity - steady
    assert np.all(np.sign(deviation[:-1]) == -np.sign(deviation[1:]))  # alternating
    ratios = deviation[1:] / deviation[:-1]
    np.testing.assert_allclose(ratios, expected, rtol=1e-6)


def test_steady_velocity_of_the_damper_is_force_over_b(impedance) -> None:
    mass, damping, stiffness = impedance
    filt = AdmittanceFilter(mass, damping, stiffness, T)
    force = np.array([0.0, 0.0, 320.0, 0.0, 0.0, 0.0])
    xs = np.array([filt.step(force) for _ in range(200)])
    assert (xs[-1, 2] - xs[-2, 2]) / T == pytest.approx(320.0 / 8.0e4, rel=1e-12)
    # The spring axes settle at F/K (zero here).
    np.testing.assert_allclose(xs[-1, [0, 1, 3, 4, 5]], 0.0, atol=1e-15)


def test_reset_set_impedance_and_hold_output(impedance) -> None:
    mass, damping, stiffness = impedance
    filt = AdmittanceFilter(mass, damping, stiffness, T)
    force = np.full(6, 50.0)
    for _ in range(10):
        filt.step(force)
    filt.reset()
    np.testing.assert_array_equal(filt.step(np.zeros(6)), np.zeros(6))
    # Re-based at a constant ΔF with K·ΔX = ΔF the spring axes stay put.
    filt.reset(delta_x=50.0 / np.where(stiffness > 0, stiffness, 1.0), delta_f=50.0)
    out = filt.step(np.full(6, 50.0))
    spring = stiffness > 0
    np.testing.assert_allclose(out[spring], 50.0 / stiffness[spring], rtol=1e-12)
    # hold_output: the damper continues from a standstill at the held value.
    filt.reset()
    mask = np.zeros(6, dtype=bool)
    mask[2] = True
    filt.hold_output(mask, np.full(6, 0.01))
    assert filt.step(np.zeros(6))[2] == pytest.approx(0.01, abs=1e-15)
    stiff = stiffness.copy()
    stiff[2] = 1.0e6
    filt.set_impedance(mass, damping, stiff)
    np.testing.assert_array_equal(filt.impedance[2], stiff)


@pytest.mark.parametrize(
    ("mass", "damping", "stiffness", "period"),
    [
        (0.0, 1.0, 0.0, T),
        (1.0, 0.0, 0.0, T),
        (1.0, 1.0, -1.0, T),
        (1.0, 1.0, 0.0, 0.0),
        (np.nan, 1.0, 0.0, T),
    ],
)
def test_bad_parameters_are_refused(mass, damping, stiffness, period) -> None:
    with pytest.raises(ValueError):
        AdmittanceFilter(mass, damping, stiffness, period)


def test_step_refuses_a_wrong_shape(impedance) -> None:
    with pytest.raises(ValueError, match="shape"):
        AdmittanceFilter(*impedance, T).step(np.zeros(3))
