"""The F/T signal chain (sensor.ft_model): scaling, saturation, tare, noise, drift, filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sensor.ft_model import (
    DRAWS_PER_SAMPLE,
    FILTER_CUTOFFS_HZ,
    INT32_MAX,
    FtSensorModel,
    FtSensorParameters,
    Status,
)

IDEAL = FtSensorParameters.ideal()
PERIOD_US = 10_000


def run(model: FtSensorModel, n: int, period_us: int = PERIOD_US, start_us: int = 0) -> list:
    """``n`` samples at ``start_us + k·period_us`` (k = 0..n-1)."""
    return [model.sample(start_us + k * period_us) for k in range(n)]


def units(params: FtSensorParameters, counts: tuple[int, ...]) -> np.ndarray:
    return np.array(params.to_wrench(counts))


# -- ranges and scale ----------------------------------------------------------------------


def test_default_ranges_fit_a_750_kg_arm_and_int32() -> None:
    p = FtSensorParameters()
    assert p.rated_range == (2000.0, 2000.0, 4000.0, 1000.0, 1000.0, 1000.0)
    assert p.rated_range[2] > 1200.0 * 3  # adapter weight with a wide margin
    assert min(p.rated_range[:3]) > 340.0 * 5  # measured docking peak
    assert p.counts_per_unit == (10_000,) * 6
    # A tared full-scale swing (2 × range) still fits INT32 with a wide margin.
    assert all(2 * c < INT32_MAX / 20 for c in p.range_counts)
    assert p.force_unit == 2 and p.torque_unit == 3


def test_parameters_refuse_int32_overflow_and_bad_values() -> None:
    with pytest.raises(ValueError, match="INT32"):
        FtSensorParameters(counts_per_force=1_000_000)  # 2 × 4000 N × 1e6 > 2^31
    with pytest.raises(ValueError):
        FtSensorParameters(noise_std=(1.0,) * 5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        FtSensorParameters(noise_std=(-1.0,) + (0.0,) * 5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        FtSensorParameters(filter_cutoffs_hz=(1.0,) * 16)
    with pytest.raises(ValueError):
        FtSensorParameters(rated_range=(0.0,) + (1.0,) * 5)  # type: ignore[arg-type]


wrench_values = st.tuples(
    *[st.floats(-r, r, allow_nan=False) for r in IDEAL.rated_range]
)


@given(wrench_values)
def test_units_to_counts_within_half_a_count(wrench: tuple[float, ...]) -> None:
    counts = IDEAL.to_counts(wrench)
    back = IDEAL.to_wrench(counts)
    for value, c, b, cpu in zip(wrench, counts, back, IDEAL.counts_per_unit, strict=True):
        assert isinstance(c, int)
        assert abs(b - value) <= 0.5 / cpu + 1e-12 * abs(value)


@given(st.tuples(*[st.integers(-rc, rc) for rc in IDEAL.range_counts]))
def test_counts_to_units_and_back_is_exact(counts: tuple[int, ...]) -> None:
    assert IDEAL.to_counts(IDEAL.to_wrench(counts)) == counts


@given(wrench_values)
def test_ideal_model_reports_the_true_wrench(wrench: tuple[float, ...]) -> None:
    model = FtSensorModel(IDEAL)
    model.set_true_wrench(wrench)
    sample = model.sample(0)
    assert sample.counts == IDEAL.to_counts(wrench)
    assert sample.status == 0


# -- saturation ------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", range(6))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_saturation_flag_starts_just_above_the_range(axis: int, sign: float) -> None:
    model = FtSensorModel(IDEAL)
    limit = IDEAL.rated_range[axis]
    wrench = [0.0] * 6
    wrench[axis] = sign * limit  # exactly at the range: still in range
    model.set_true_wrench(wrench)
    at = model.sample(0)
    assert at.status == 0
    assert at.counts[axis] == sign * IDEAL.range_counts[axis]
    wrench[axis] = sign * math.nextafter(limit, math.inf)
    model.set_true_wrench(wrench)
    over = model.sample(PERIOD_US)
    assert over.status == (1 << axis) | Status.RANGE_EXCEEDED | Status.ANY_ERROR
    assert over.counts[axis] == sign * IDEAL.range_counts[axis]  # clipped
    wrench[axis] = sign * 10 * limit
    model.set_true_wrench(wrench)
    assert model.sample(2 * PERIOD_US).counts[axis] == sign * IDEAL.range_counts[axis]
    wrench[axis] = 0.0
    model.set_true_wrench(wrench)
    assert model.sample(3 * PERIOD_US).status == 0  # per sample, not latched


def test_saturation_is_on_the_gauge_signal_with_bias() -> None:
    params = FtSensorParameters.ideal(bias_offset=(0.0, 0.0, 100.0, 0.0, 0.0, 0.0))
    model = FtSensorModel(params)
    model.set_true_wrench((0, 0, 3950.0, 0, 0, 0))  # 3950 N + 100 N offset > 4000 N
    assert model.sample(0).status & Status.RANGE_EXCEEDED


# -- tare --------------------------------------------------------------------------------------


def test_tare_takes_the_next_reading_as_zero_and_clear_brings_it_back() -> None:
    offset = (4.0, -3.0, 8.0, 0.4, -0.3, 0.2)
    params = FtSensorParameters.ideal(bias_offset=offset)
    model = FtSensorModel(params)
    model.set_true_wrench((0, 0, 1200.0, 0, 0, 0))  # the adapter hangs on it
    first = model.sample(0)
    assert units(params, first.counts) == pytest.approx([4, -3, 1208, 0.4, -0.3, 0.2], abs=1e-4)
    model.request_tare()
    assert model.tare_pending
    tared = model.sample(PERIOD_US)
    assert not model.tare_pending
    assert tared.counts == (0,) * 6
    assert tared.status == Status.TARE_ACTIVE
    assert model.tare_offset == pytest.approx((4, -3, 1208, 0.4, -0.3, 0.2))
    model.set_true_wrench((10.0, 0, 1500.0, 0, 0, 5.0))
    delta = units(params, model.sample(2 * PERIOD_US).counts)
    assert delta == pytest.approx([10, 0, 300, 0, 0, 5], abs=1e-4)
    model.request_clear_tare()
    cleared = model.sample(3 * PERIOD_US)
    assert cleared.status == 0 and model.tare_offset is None
    assert units(params, cleared.counts) == pytest.approx([14, -3, 1508, 0.4, -0.3, 5.2], abs=1e-4)


def test_tare_subtracts_the_noisy_reading_itself() -> None:
    params = FtSensorParameters(drift_rate=(0.0,) * 6, seed=7)  # type: ignore[arg-type]
    model = FtSensorModel(params)
    model.sample(0)
    model.request_tare()
    assert model.sample(PERIOD_US).counts == (0,) * 6  # bias + that sample's noise removed
    assert model.tare_offset is not None
    tared_noise = np.array(model.tare_offset) - np.array(model.bias(PERIOD_US))
    n = 4000
    after = np.array([units(params, s.counts) for s in run(model, n, start_us=2 * PERIOD_US)])
    std = np.array(params.noise_std)
    assert np.any(np.abs(tared_noise) > 0.1 * std)  # the tare really held some noise
    # What is left is zero-mean noise shifted by minus the tared sample's own noise.
    assert np.all(np.abs(after.mean(axis=0) + tared_noise) < 5 * std / math.sqrt(n))


# -- noise -------------------------------------------------------------------------------------


def test_noise_mean_and_std_as_configured() -> None:
    noise = (0.3, 0.5, 0.6, 0.05, 0.02, 0.08)
    true = (100.0, -50.0, 1200.0, 20.0, -5.0, 1.0)
    params = FtSensorParameters.ideal(noise_std=noise, seed=1234)
    model = FtSensorModel(params)
    model.set_true_wrench(true)
    n = 20_000
    values = np.array([units(params, s.counts) for s in run(model, n)])
    sigma = np.array(noise)
    # Quantisation adds 1/12 count² of variance: negligible at 10⁴ counts per unit.
    assert np.all(np.abs(values.mean(axis=0) - true) < 5 * sigma / math.sqrt(n))
    assert np.all(np.abs(values.std(axis=0, ddof=1) - sigma) < 5 * sigma / math.sqrt(2 * n))
    # Axes are independent.
    corr = np.corrcoef(values.T)
    assert np.all(np.abs(corr[~np.eye(6, dtype=bool)]) < 5 / math.sqrt(n))


# -- drift -------------------------------------------------------------------------------------


def test_linear_drift_follows_bench_time() -> None:
    offset = (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    rate = (0.01, -0.02, 0.05, 0.001, -0.002, 0.0005)
    params = FtSensorParameters.ideal(bias_offset=offset, drift_rate=rate)
    model = FtSensorModel(params)
    for t_us in (0, 1_000_000, 60_000_000, 3_600_000_000):
        got = units(params, model.sample(t_us).counts)
        want = np.array(offset) + np.array(rate) * t_us * 1e-6
        assert got == pytest.approx(want, abs=0.5e-4)
        assert model.bias(t_us) == pytest.approx(tuple(want))


def test_random_walk_increments_have_the_configured_spread() -> None:
    walk = (0.1, 0.2, 0.05, 0.01, 0.02, 0.03)  # unit/√s
    params = FtSensorParameters.ideal(drift_walk=walk, seed=99)
    model = FtSensorModel(params)
    n, period_us = 10_000, 50_000
    values = np.array([units(params, s.counts) for s in run(model, n + 1, period_us)])
    steps = np.diff(values, axis=0)
    sigma = np.array(walk) * math.sqrt(period_us * 1e-6)
    assert np.all(np.abs(steps.mean(axis=0)) < 5 * sigma / math.sqrt(n))
    assert np.all(np.abs(steps.std(axis=0, ddof=1) - sigma) < 5 * sigma / math.sqrt(2 * n) + 1e-4)


# -- low-pass filter ---------------------------------------------------------------------------


@pytest.mark.parametrize("selection", [1, 3, 5, 8])
@pytest.mark.parametrize("period_us", [4_000, 50_000])
def test_filter_step_response_is_the_exact_first_order_lag(selection: int, period_us: int) -> None:
    model = FtSensorModel(IDEAL)
    model.set_filter(selection)
    tau = 1 / (2 * math.pi * FILTER_CUTOFFS_HZ[selection - 1])
    assert IDEAL.filter_tau_s(selection) == pytest.approx(tau)
    first = model.sample(0)
    assert first.counts == (0,) * 6 and first.status == Status.FILTER_ON
    step = (100.0, -100.0, 1000.0, 10.0, -10.0, 1.0)
    model.set_true_wrench(step)
    n = max(5, math.ceil(6 * tau / (period_us * 1e-6)))
    crossed_at = None
    for k in range(1, n + 1):
        s = model.sample(k * period_us)
        want = np.array(step) * (1 - math.exp(-k * period_us * 1e-6 / tau))
        assert units(IDEAL, s.counts) == pytest.approx(want, abs=0.5e-4 + 1e-12)
        if crossed_at is None and s.counts[2] >= IDEAL.to_counts(step)[2] * (1 - math.exp(-1)):
            crossed_at = k * period_us * 1e-6
    # The 63 % point is reached at τ, to within one sample period.
    assert crossed_at is not None
    assert tau <= crossed_at < tau + period_us * 1e-6 + 1e-12


def test_filter_starts_at_its_input_and_off_passes_through() -> None:
    model = FtSensorModel(IDEAL)
    model.set_true_wrench((500.0, 0, 0, 0, 0, 0))
    model.sample(0)
    model.set_filter(4)
    assert model.sample(PERIOD_US).counts[0] == 5_000_000  # no transient on switching on
    model.set_true_wrench((0.0, 0, 0, 0, 0, 0))
    assert 0 < model.sample(2 * PERIOD_US).counts[0] < 5_000_000
    model.set_filter(0)
    assert model.sample(3 * PERIOD_US).counts[0] == 0
    with pytest.raises(ValueError):
        model.set_filter(len(FILTER_CUTOFFS_HZ) + 1)


# -- counter, determinism, time ----------------------------------------------------------------


def test_sample_counter_counts_samples_and_reset_zeroes_it() -> None:
    model = FtSensorModel(IDEAL)
    assert [s.counter for s in run(model, 5)] == [1, 2, 3, 4, 5]
    model.reset()
    assert model.counter == 0
    assert model.sample(10 * PERIOD_US).counter == 1
    model.counter = 2**32 - 1
    assert model.sample(11 * PERIOD_US).counter == 0  # modulo 2^32


def test_same_seed_same_counts_other_seed_other_counts() -> None:
    def counts(seed: int) -> list[tuple[int, ...]]:
        model = FtSensorModel(FtSensorParameters(seed=seed, drift_walk=(0.1,) * 6))  # type: ignore[arg-type]
        model.set_true_wrench((10, 20, 30, 1, 2, 3))
        return [s.counts for s in run(model, 200)]

    assert counts(5) == counts(5)
    assert counts(5) != counts(6)


def test_draws_per_sample_do_not_depend_on_the_configuration() -> None:
    params = FtSensorParameters(seed=42, drift_walk=(0.05,) * 6)  # type: ignore[arg-type]
    busy, plain = FtSensorModel(params), FtSensorModel(params)
    busy.set_filter(2)
    for k in range(50):
        if k == 10:
            busy.request_tare()
        busy.set_true_wrench((5000.0 if k % 7 == 0 else 1.0, 0, 0, 0, 0, 0))  # saturates
        busy.sample(k * PERIOD_US)
        plain.sample(k * PERIOD_US)
    busy.set_true_wrench((0.0,) * 6)
    busy.set_filter(0)
    busy.request_clear_tare()
    assert busy.sample(50 * PERIOD_US).counts == plain.sample(50 * PERIOD_US).counts
    assert DRAWS_PER_SAMPLE == 12


def test_time_may_not_run_backwards() -> None:
    model = FtSensorModel(IDEAL)
    model.sample(1000)
    model.sample(1000)  # two samples at one instant are fine
    with pytest.raises(ValueError):
        model.sample(999)
