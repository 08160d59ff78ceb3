"""F/T processing: sample gate (incl. U32 wrap), counts → units, bias, lever-arm correction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.config import load_config
from controller.control.ft_processing import (
    STATUS_ANY_ERROR,
    STATUS_RANGE_EXCEEDED,
    BiasCapture,
    FtCalibration,
    FtProcessor,
    SampleGate,
    SampleQuality,
    contact_from_sensor,
    lever_arm_length,
    lever_arm_matrix,
    tool_wrench,
)

U32 = 2**32
CAL = FtCalibration(10_000.0, 10_000.0)


# --- lever arm ------------------------------------------------------------------------------


def test_lever_arm_matrix_is_specs() -> None:
    t = lever_arm_matrix(0.7)
    expected = np.eye(6)
    expected[3][1] = 0.7
    expected[4][0] = -0.7
    np.testing.assert_array_equal(t, expected)


def test_lever_arm_hand_built_case() -> None:
    """Contact wrench (10, 20, 30 N; 1, 2, 3 N·m), L = 0.5 m. SPEC's T: Mx gains L·Fy =
    10, My loses L·Fx = 5, so the sensor reads (10, 20, 30; 11, −3, 3) — which is the
    moment transfer for a contact point at −L on the sensor z axis: M + r × F."""
    contact = np.array([10.0, 20.0, 30.0, 1.0, 2.0, 3.0])
    sensor = lever_arm_matrix(0.5) @ contact
    np.testing.assert_allclose(sensor, [10.0, 20.0, 30.0, 11.0, -3.0, 3.0])
    r = np.array([0.0, 0.0, -0.5])
    np.testing.assert_allclose(sensor[3:], contact[3:] + np.cross(r, contact[:3]))
    np.testing.assert_allclose(contact_from_sensor(sensor, 0.5), contact)
    # The mirrored geometry (contact on +z): the other sign, and its own exact inverse.
    mirrored = lever_arm_matrix(0.5, contact_side=1) @ contact
    np.testing.assert_allclose(mirrored[3:], contact[3:] + np.cross(-r, contact[:3]))
    np.testing.assert_allclose(contact_from_sensor(mirrored, 0.5, contact_side=1), contact)


@given(
    st.lists(st.floats(-1e4, 1e4), min_size=6, max_size=6),
    st.floats(0.0, 2.0),
    st.sampled_from([-1, 1]),
)
def test_contact_from_sensor_inverts_t_exactly(
    wrench: list[float], length: float, side: int
) -> None:
    w = np.array(wrench)
    back = lever_arm_matrix(length, side) @ contact_from_sensor(w, length, side)
    np.testing.assert_allclose(back, w, rtol=1e-12, atol=1e-8)
    inverse = np.linalg.inv(lever_arm_matrix(length, side))
    np.testing.assert_allclose(inverse, lever_arm_matrix(-length, side), atol=1e-15)


def test_lever_arm_length_from_time_or_gap() -> None:
    kw = dict(initial=0.7, speed=0.004, seat_travel=0.2)
    assert lever_arm_length(10.0, None, **kw) == 0.7
    assert lever_arm_length(10.0, 12.0, **kw) == 0.7
    assert lever_arm_length(22.0, 12.0, **kw) == pytest.approx(0.66)
    assert lever_arm_length(500.0, 12.0, **kw) == pytest.approx(0.5)  # seated
    assert lever_arm_length(22.0, 12.0, gap=0.05, **kw) == pytest.approx(0.55)
    assert lever_arm_length(22.0, 12.0, gap=-0.01, **kw) == pytest.approx(0.5)
    assert lever_arm_length(22.0, 12.0, gap=0.9, **kw) == pytest.approx(0.7)


# --- units ----------------------------------------------------------------------------------


def test_counts_to_units_and_device_units() -> None:
    cal = FtCalibration.from_device(2, 3, 10_000, 5_000)
    np.testing.assert_allclose(
        cal.to_wrench(np.array([10_000, -20_000, 3_000_000, 5_000, -500, 0])),
        [1.0, -2.0, 300.0, 1.0, -0.1, 0.0],
    )
    with pytest.raises(ValueError, match="units"):
        FtCalibration.from_device(1, 3, 10_000, 10_000)  # lbf
    with pytest.raises(ValueError, match="counts_per_force"):
        FtCalibration(0.0, 1.0)


# --- the sample gate ------------------------------------------------------------------------


def test_gate_fresh_stale_missed_and_flags() -> None:
    gate = SampleGate()
    assert gate.classify(0, 0).quality is SampleQuality.NO_SAMPLE
    assert gate.classify(5, 0).quality is SampleQuality.FRESH
    assert gate.classify(5, 0).quality is SampleQuality.STALE
    result = gate.classify(8, 0)
    assert result.quality is SampleQuality.FRESH and result.missed == 2
    assert gate.classify(9, STATUS_ANY_ERROR).quality is SampleQuality.ERROR
    assert gate.classify(10, STATUS_RANGE_EXCEEDED).quality is SampleQuality.RANGE_EXCEEDED
    both = STATUS_RANGE_EXCEEDED | STATUS_ANY_ERROR
    assert gate.classify(11, both).quality is SampleQuality.ERROR
    assert gate.classify(12, 1 << 28).quality is SampleQuality.FRESH  # filter-on bit: fine
    # A stale sample stays stale whatever its (old) flags say.
    assert gate.classify(12, STATUS_ANY_ERROR).quality is SampleQuality.STALE


def test_gate_counter_wraps_around_u32() -> None:
    gate = SampleGate()
    assert gate.classify(U32 - 2, 0).quality is SampleQuality.FRESH
    assert gate.classify(U32 - 1, 0).quality is SampleQuality.FRESH
    wrapped = gate.classify(0, 0)
    assert wrapped.quality is SampleQuality.FRESH and wrapped.missed == 0
    assert gate.classify(0, 0).quality is SampleQuality.STALE
    skipped = gate.classify(3, 0)
    assert skipped.quality is SampleQuality.FRESH and skipped.missed == 2
    gate2 = SampleGate()
    gate2.classify(U32 - 1, 0)
    jump = gate2.classify(1, 0)
    assert jump.quality is SampleQuality.FRESH and jump.missed == 1


def test_gate_sensor_reset_is_rejected_once_then_tracked() -> None:
    gate = SampleGate()
    for counter in (100, 101, 102):
        gate.classify(counter, 0)
    assert gate.classify(0, 0).quality is SampleQuality.BACKWARDS  # reset: no sample yet
    assert gate.classify(0, 0).quality is SampleQuality.NO_SAMPLE
    assert gate.classify(1, 0).quality is SampleQuality.FRESH
    assert gate.classify(2, 0).quality is SampleQuality.FRESH
    gate.classify(50, 0)
    assert gate.classify(7, 0).quality is SampleQuality.BACKWARDS
    assert gate.classify(8, 0).quality is SampleQuality.FRESH


@given(st.integers(0, U32 - 1), st.integers(1, 2**31 - 1))
def test_gate_any_forward_step_is_fresh_and_counts_misses(start: int, step: int) -> None:
    gate = SampleGate()
    first = start or 1
    gate.classify(first, 0)
    result = gate.classify((first + step) % U32, 0)
    assert result.quality is SampleQuality.FRESH
    assert result.missed == step - 1


def test_gate_refuses_values_outside_u32() -> None:
    with pytest.raises(ValueError):
        SampleGate().classify(U32, 0)


# --- bias -----------------------------------------------------------------------------------


def test_bias_capture_averages_n_samples() -> None:
    bias = BiasCapture(4)
    samples = [np.arange(6.0) + k for k in range(4)]
    assert [bias.add(s) for s in samples] == [False, False, False, True]
    np.testing.assert_allclose(bias.bias, np.arange(6.0) + 1.5)
    assert bias.add(np.full(6, 1e6))  # further samples do not move it
    np.testing.assert_allclose(bias.bias, np.arange(6.0) + 1.5)
    bias.restart()
    assert not bias.ready and np.all(bias.bias == 0)


def test_processor_bias_skips_unusable_samples_and_holds_the_last_wrench() -> None:
    proc = FtProcessor(CAL, bias_samples=3)
    drift = np.array([4.0, -3.0, 8.0, 0.4, -0.3, 0.2])
    counts = np.rint(drift * 10_000).astype(np.int64)
    proc.start_bias_capture()
    assert proc.process(counts, 0, 1, 0.7).fresh
    stale = proc.process(counts + 99_999, 0, 1, 0.7)  # same counter: ignored
    assert not stale.fresh and stale.quality is SampleQuality.STALE
    flagged = proc.process(counts + 99_999, STATUS_ANY_ERROR, 2, 0.7)
    assert flagged.quality is SampleQuality.ERROR
    proc.process(counts, 0, 3, 0.7)
    ready = proc.process(counts, 0, 4, 0.7)
    assert ready.bias_ready and not proc.capturing_bias
    np.testing.assert_allclose(proc.bias.bias, drift)
    np.testing.assert_allclose(ready.wrench, 0.0, atol=1e-12)
    # Loaded: 300 N along z and 20 N along x at the contact, L = 0.7 m.
    contact = np.array([20.0, 0.0, 300.0, 0.0, 0.0, 0.0])
    sensor = lever_arm_matrix(0.7) @ contact + drift
    reading = proc.process(np.rint(sensor * 10_000), 0, 5, 0.7)
    np.testing.assert_allclose(reading.wrench, contact, atol=2e-4)
    np.testing.assert_allclose(reading.raw, sensor, atol=1e-4)
    held = proc.process(np.zeros(6), 0, 5, 0.7)
    assert not held.fresh and held.raw is None
    np.testing.assert_allclose(held.wrench, reading.wrench)


def test_sensor_mounting_and_reading_sign_give_the_tool_frame_wrench() -> None:
    """The bench's sensor (axes Rx(π) from the tool's, reading = the arm's wrench on the
    effector): a 300 N pull toward the adapter (+z tool) reads Fz = +300 N, a 20 N push
    along +x tool reads Fx = −20 N; the controller turns both back into F_c."""
    config = load_config().ft
    assert config.reading == "arm_on_effector"
    proc = FtProcessor.from_config(config, CAL)
    env_on_effector = np.array([20.0, -7.0, 300.0, 1.0, 2.0, 3.0])  # tool axes, at contact
    axes = np.array(config.sensor_axes)
    reading_at_contact = -np.concatenate(
        [axes.T @ env_on_effector[:3], axes.T @ env_on_effector[3:]]
    )
    assert reading_at_contact[2] == pytest.approx(300.0)  # Fig. 8's sign
    assert reading_at_contact[0] == pytest.approx(-20.0)
    np.testing.assert_allclose(tool_wrench(reading_at_contact, axes, -1.0), env_on_effector)
    proc.start_bias_capture()
    proc.process(np.zeros(6), 0, 1, 0.6)  # bias_samples = 20: finish the capture
    for k in range(2, 21):
        proc.process(np.zeros(6), 0, k, 0.6)
    sensed = lever_arm_matrix(0.6) @ reading_at_contact
    reading = proc.process(np.rint(sensed * 10_000), 0, 21, 0.6)
    np.testing.assert_allclose(reading.wrench, env_on_effector, atol=2e-4)
