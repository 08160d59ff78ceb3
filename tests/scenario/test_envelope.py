"""The envelope growth rate (kind growth_rate) and the sweep crossing built on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.scenario._check import FieldError
from hil.scenario.envelope import MIN_PEAKS, envelope_peaks, growth_rate
from hil.scenario.events import EventLog
from hil.scenario.measurements import MeasurementResult, MeasurementSpec, evaluate
from hil.scenario.series import Series
from hil.scenario.sweep_figures import CrossingSpec, find_crossing

T = 0.05  # the bench's sample period


def ringing(sigma: float, period: float, amplitude: float, phase: float,
            duration: float, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration, T)
    omega = 2.0 * math.pi / period
    return t, offset + amplitude * np.exp(sigma * t) * np.sin(omega * t + phase)


@given(sigma=st.floats(-0.15, 0.15), period=st.floats(2.0, 12.0),
       amplitude=st.floats(30.0, 500.0), phase=st.floats(0.0, 2 * math.pi),
       offset=st.floats(-100.0, 100.0))
def test_the_rate_of_an_exponential_envelope_is_recovered(
        sigma: float, period: float, amplitude: float, phase: float, offset: float) -> None:
    """Sampled every T, a peak is read at a sample t_s at most T/2 from the crest t_c of
    x = A·e^{σt}·sin(ωt + φ). The fit takes (t_s, ln|x(t_s)|) = (t_s, σ·t_s + ln|sin|), and
    at the crest d ln|sin|/dt = −σ (the crest condition tan = −ω/σ), d² ln|x|/dt² =
    −(ω² + σ²): each point lies off the line σ·t + c by at most e = |σ|·T/2 + (ω² + σ²)·T²/8.
    The least-squares slope of errors bounded by e over peaks spanning D seconds is off by
    at most e·Σ|t − t̄| / Σ(t − t̄)² ≤ 4e/D (equally spaced peaks give 3e/D)."""
    duration = 6.0 * period
    t, x = ringing(sigma, period, amplitude, phase, duration, offset)
    threshold = 0.5 * amplitude * math.exp(min(sigma, 0.0) * duration)  # every swing counts
    rate, peaks = growth_rate(t, x, offset, threshold)
    times, _ = envelope_peaks(t, x, offset, threshold)
    assert rate is not None and peaks >= MIN_PEAKS
    omega = 2.0 * math.pi / period
    e = abs(sigma) * T / 2.0 + (omega**2 + sigma**2) * T**2 / 8.0
    span = float(times[-1] - times[0])
    assert rate == pytest.approx(sigma, abs=4.0 * e / span + 1e-9)


def test_noise_inside_the_dead_band_makes_no_swing() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 60.0, T)
    x = rng.uniform(-4.9, 4.9, t.size)  # all inside ±5
    assert growth_rate(t, x, 0.0, 5.0) == (None, 0)
    assert envelope_peaks(t, x, 0.0, 5.0)[0].size == 0


def test_the_window_ends_are_not_peaks() -> None:
    """Cut mid-swing at both ends: a growing signal's last, cut half-cycle (its largest
    sample at the cut) would flatten the fit; it is dropped, as is the first."""
    t, x = ringing(0.0, 8.0, 100.0, 0.3, 26.0)  # constant amplitude, cut at 3.25 periods
    _, peaks = envelope_peaks(t, x, 0.0, 1.0)
    assert peaks.size == 5  # 7 half-cycles begun, the first and the last cut
    assert peaks == pytest.approx(100.0, rel=1e-3)
    assert growth_rate(t, x, 0.0, 1.0)[0] == pytest.approx(0.0, abs=1e-4)


def test_too_few_swings_is_an_error_naming_them() -> None:
    t, x = ringing(-0.5, 8.0, 100.0, 0.0, 40.0)  # dead after two swings
    spec = MeasurementSpec(name="g", kind="growth_rate", signal="f", threshold=5.0, unit="1/s")
    series = as_series(t, x)
    result = evaluate(spec, series, EventLog())
    assert result.verdict == "ERROR" and result.value is None
    assert "at least 3 are needed" in result.note


def test_a_growing_swing_fails_a_limit_at_zero() -> None:
    t, x = ringing(0.05, 8.0, 50.0, 0.0, 60.0)
    series = as_series(t, x)
    spec = MeasurementSpec(name="g", kind="growth_rate", signal="f", threshold=5.0,
                           high=0.0, unit="1/s")
    result = evaluate(spec, series, EventLog())
    assert result.verdict == "FAIL" and result.value == pytest.approx(0.05, abs=1e-3)


def test_growth_rate_needs_a_threshold() -> None:
    with pytest.raises(FieldError, match="threshold"):
        MeasurementSpec(name="g", kind="growth_rate", signal="f")


def as_series(t: np.ndarray, x: np.ndarray) -> Series:
    series = Series()
    for i, (ti, xi) in enumerate(zip(t.tolist(), x.tolist(), strict=True)):
        series.append({"t": ti, "cycle": float(i), "f": xi})
    return series


# ---------------------------------------------------------------------- sweep crossing

def _runs(pairs: list[tuple[float, float | None]]) -> tuple[list[float],
                                                             list[dict[str, MeasurementResult]]]:
    values = [v for v, _ in pairs]
    results = [{"g": MeasurementResult("g", y, "1/s", None, None,
                                       "PASS" if y is not None else "ERROR")}
               for _, y in pairs]
    return values, results


ONSET = CrossingSpec(name="onset", measurement="g", unit="N/m", low=53.0, high=72.0)


@given(x0=st.floats(40.0, 60.0), step=st.floats(1.0, 10.0), y0=st.floats(-1.0, -1e-3),
       y1=st.floats(1e-3, 1.0))
def test_the_crossing_is_the_linear_interpolation(x0: float, step: float, y0: float,
                                                  y1: float) -> None:
    values, results = _runs([(x0 + step, y1), (x0, y0), (x0 - step, y0 - 0.5)])  # unsorted
    result = find_crossing(ONSET, values, results)
    expected = x0 + (0.0 - y0) * step / (y1 - y0)
    assert result.value == pytest.approx(expected, rel=1e-12)
    assert result.verdict == ("PASS" if 53.0 <= expected <= 72.0 else "FAIL")


def test_no_crossing_is_an_error_listing_the_values() -> None:
    values, results = _runs([(50.0, -0.2), (60.0, -0.1), (70.0, None)])
    result = find_crossing(ONSET, values, results)
    assert result.verdict == "ERROR" and result.value is None
    assert "never crosses 0" in result.note and "without g: 70" in result.note


def test_a_crossing_outside_the_limits_fails() -> None:
    values, results = _runs([(40.0, -0.1), (45.0, 0.1)])  # onset at 42.5
    result = find_crossing(ONSET, values, results)
    assert result.verdict == "FAIL" and result.value == pytest.approx(42.5)
    assert "below low 53" in result.note


def test_a_figure_names_a_measurement_of_the_scenario() -> None:
    with pytest.raises(FieldError, match=r"sweep.figures\[0\].measurement"):
        CrossingSpec.from_mapping({"name": "o", "measurement": "nope"}, "sweep.figures[0]",
                                  ["swing_growth"])
