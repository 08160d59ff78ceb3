"""Measurements: each kind against a numpy oracle, windows, limits, verdicts, parsing."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from hil.scenario._check import FieldError
from hil.scenario.events import Event, EventLog
from hil.scenario.measurements import (
    Anchor,
    MeasurementResult,
    MeasurementSpec,
    Window,
    evaluate,
    outcome,
    within_limits,
)
from hil.scenario.series import Series

DT = 0.05
values = st.floats(-1e6, 1e6, allow_nan=False)
PLAIN = {
    "max": np.max,
    "min": np.min,
    "max_abs": lambda x: np.max(np.abs(x)),
    "mean": np.mean,
    "final": lambda x: x[-1],
    "peak_to_peak": lambda x: np.max(x) - np.min(x),
    "band": lambda x: np.max(np.abs(x - np.mean(x))),
}


def grid(x: list[float] | np.ndarray, dt: float = DT, **more: Any) -> Series:
    """A series sampled every ``dt`` from t = 0."""
    n = len(x)
    return Series.from_arrays({"t": np.arange(n) * dt, "cycle": np.arange(n), "x": x, **more})


def spec(kind: str, **kw: Any) -> MeasurementSpec:
    kw.setdefault("signal", "x")
    return MeasurementSpec(name="m", kind=kind, **kw)


def window(t0: float, t1: float) -> Window:
    return Window(Anchor("time", time=t0), Anchor("time", time=t1))


# ====================================================================== properties


@given(st.sampled_from(sorted(PLAIN)), st.lists(values, min_size=1, max_size=40),
       st.floats(-0.1, 2.1), st.floats(-0.1, 2.1))
def test_plain_kinds_equal_numpy_on_the_masked_window(kind: str, x: list[float], a: float,
                                                      b: float) -> None:
    t0, t1 = min(a, b), max(a, b)
    series = grid(x)
    result = evaluate(spec(kind, window=window(t0, t1)), series, EventLog())
    expected = np.asarray(x)[series.window(t0, t1)]
    assert result.window == (t0, t1)
    if expected.size == 0:
        assert result.verdict == "ERROR" and result.value is None
        assert "no samples" in result.note
    else:
        assert result.verdict == "PASS"  # no limits: recorded only
        assert result.value == pytest.approx(float(PLAIN[kind](expected)), rel=1e-12, abs=1e-6)


@given(st.integers(1, 60), st.integers(1, 60), values, values,
       st.floats(1e-3, 0.5))
def test_a_step_settles_at_the_step_within_one_sample(before: int, after: int, lo: float,
                                                      hi: float, dt: float) -> None:
    assume(abs(hi - lo) > 1e-3)
    x = [lo] * before + [hi] * after
    series = grid(x, dt=dt)
    step_time = before * dt
    tolerance = abs(hi - lo) / 2
    result = evaluate(spec("settling_time", target=hi, tolerance=tolerance), series, [])
    assert result.verdict == "PASS"
    assert result.value is not None
    assert abs(result.value - step_time) <= dt * (1 + 1e-9)
    # the default target is the final value
    again = evaluate(spec("settling_time", tolerance=tolerance), series, [])
    assert again.value == result.value


@given(values, st.integers(1, 40), st.one_of(st.none(), values),
       st.one_of(st.none(), values), st.floats(0.0, 1e3))
def test_a_constant_series_has_no_band_and_its_verdict_follows_the_limits(
        c: float, n: int, low: float | None, high: float | None, threshold: float) -> None:
    if low is not None and high is not None and low > high:
        low, high = high, low
    series = grid([c] * n)
    # band, swing and ringing of a constant are exactly zero (no rounding of the mean)
    for kind in ("band", "peak_to_peak"):
        assert evaluate(spec(kind), series, []).value == 0.0
    assert evaluate(spec("oscillations", threshold=threshold), series, []).value == 0.0
    assert evaluate(spec("settling_time", target=c, tolerance=1e-9), series, []).value == 0.0
    # the verdict is PASS exactly when low ≤ value ≤ high (an absent limit is not checked)
    result = evaluate(spec("max", low=low, high=high), series, [])
    inside = (low is None or low <= c) and (high is None or c <= high)
    assert result.verdict == ("PASS" if inside else "FAIL")
    assert within_limits(c, low, high) is inside
    assert (result.value, result.low, result.high) == (c, low, high)
    if not inside:
        assert ("below low" if low is not None and c < low else "above high") in result.note


@given(st.integers(0, 2**32 - 1), st.integers(0, 29), st.floats(-0.5, 0.5),
       st.floats(0.0, 1.0), st.integers(-5, 5))
def test_event_anchored_windows_shift_with_the_event(seed: int, at: int, offset: float,
                                                     length: float, shift: int) -> None:
    x = np.random.default_rng(seed).normal(0.0, 100.0, 30)
    series = grid(x)
    end_offset = offset + length
    m = MeasurementSpec(name="m", kind="max", signal="x",
                        window=Window(Anchor("event", event="latch", offset=offset),
                                      Anchor("event", event="latch", offset=end_offset)))
    te = at * DT
    moved_te = te + shift * DT
    first = evaluate(m, series, [Event("capture", 0.0, 0), Event("latch", te, at)])
    moved = evaluate(m, series, [Event("latch", moved_te, at + shift)])
    assert first.window == (te + offset, te + end_offset)
    assert moved.window == (moved_te + offset, moved_te + end_offset)
    for result in (first, moved):
        assert result.window is not None
        mask = series.window(*result.window)
        if mask.any():
            assert result.value == np.max(x[mask])
        else:
            assert result.verdict == "ERROR"


@pytest.mark.parametrize(("amplitude", "threshold", "expected"), [
    (10.0, 5.0, 9),  # ten alternating samples: nine sign changes
    (10.0, 10.0, 0),  # at the threshold: inside the dead band, not ringing
    (10.0, 0.0, 9),
])
def test_oscillations_count_sign_changes_beyond_the_threshold(amplitude: float,
                                                              threshold: float,
                                                              expected: int) -> None:
    x = [amplitude * (-1) ** i for i in range(10)]
    result = evaluate(spec("oscillations", threshold=threshold), grid(x), [])
    assert result.value == expected


def test_oscillations_ignore_small_ripple_and_count_a_decaying_ring() -> None:
    t = np.arange(400) * DT
    ripple = 0.5 * (-1.0) ** np.arange(400)  # the admittance filter's period-2 artefact
    ring = 80.0 * np.exp(-t / 2.0) * np.sin(2 * np.pi * 0.5 * t)
    small = evaluate(spec("oscillations", threshold=2.0), grid(ripple), [])
    assert small.value == 0
    ringing = evaluate(spec("oscillations", threshold=2.0), grid(ring + ripple), [])
    # half-periods of 1 s while the envelope 80·e^(−t/2) exceeds 2 N: t < 2·ln 40 ≈ 7.4 s
    assert 6 <= ringing.value <= 8  # type: ignore[operator]


@pytest.mark.parametrize("verdicts", [
    combo for n in range(4) for combo in itertools.product(("PASS", "FAIL", "ERROR"), repeat=n)
])
def test_outcome_fail_beats_error_beats_pass(verdicts: tuple[str, ...]) -> None:
    results = [MeasurementResult("m", 0.0, "", None, None, v) for v in verdicts]  # type: ignore[arg-type]
    expected = "FAIL" if "FAIL" in verdicts else "ERROR" if "ERROR" in verdicts else "PASS"
    assert outcome(results) == expected


# ====================================================================== cases


def test_a_window_on_an_event_that_never_happened_is_an_error() -> None:
    m = spec("max", window=Window(Anchor("event", event="latch"), Anchor("end")))
    result = evaluate(m, grid([1.0, 2.0]), [Event("capture", 0.0, 0)])
    assert (result.verdict, result.value, result.window) == ("ERROR", None, None)
    assert result.note == "event 'latch' did not occur"


def test_missing_column_empty_window_and_reversed_window_are_errors() -> None:
    series = grid([1.0, 2.0, 3.0])
    missing = evaluate(spec("max", signal="gap"), series, [])
    assert missing.verdict == "ERROR" and "no column 'gap'" in missing.note
    assert "available: t, cycle, x" in missing.note
    reversed_ = evaluate(spec("max", window=window(0.1, 0.0)), series, [])
    assert reversed_.verdict == "ERROR" and "empty window" in reversed_.note
    empty = evaluate(spec("max", window=window(5.0, 6.0)), series, [])
    assert empty.verdict == "ERROR" and "no samples" in empty.note


def test_never_settled_fails_with_no_value_and_says_so() -> None:
    result = evaluate(spec("settling_time", target=0.0, tolerance=0.1),
                      grid([0.0, 0.0, 1.0]), [])
    assert (result.verdict, result.value) == ("FAIL", None)
    assert result.note.startswith("never settled")


def test_settling_time_counts_from_the_window_start() -> None:
    x = [5.0, 4.0, 3.0, 0.05, 0.0, -0.05, 0.0]
    m = spec("settling_time", target=0.0, tolerance=0.1, window=window(0.05, 10.0))
    result = evaluate(m, grid(x), [])
    assert result.value == pytest.approx(3 * DT - 0.05)


def test_non_finite_samples_are_dropped_and_noted() -> None:
    result = evaluate(spec("max"), grid([np.nan, 1.0, 3.0]), [])
    assert result.value == 3.0 and result.verdict == "PASS"
    assert result.note == "1 non-finite sample(s) ignored"
    all_nan = evaluate(spec("max"), grid([np.nan, np.nan]), [])
    assert all_nan.verdict == "ERROR"


def test_time_between_uses_the_first_to_event_after_the_from_event() -> None:
    m = MeasurementSpec(name="d", kind="time_between", from_event="capture", to_event="latch",
                        unit="s", high=10.0)
    log = [Event("latch", 1.0, 20), Event("capture", 2.0, 40), Event("latch", 14.5, 290)]
    result = evaluate(m, Series(), log)
    assert (result.value, result.window, result.verdict) == (12.5, (2.0, 14.5), "FAIL")
    assert "above high 10" in result.note
    only_before = evaluate(m, Series(), log[:2])
    assert only_before.verdict == "ERROR"
    assert only_before.note == "event 'latch' did not occur after 'capture'"
    assert evaluate(m, Series(), []).note == "event 'capture' did not occur"


@pytest.mark.parametrize(("run_end", "verdict"), [(12.5, "FAIL"), (11.5, "ERROR")])
def test_time_between_without_its_end_event_fails_once_the_limit_has_passed(
        run_end: float, verdict: str) -> None:
    """No latch 10 s after the capture is a FAIL once the run went on past those 10 s; a run
    that ended sooner cannot tell (ERROR)."""
    m = MeasurementSpec(name="d", kind="time_between", from_event="capture", to_event="latch",
                        unit="s", high=10.0)
    series = grid([0.0] * (round(run_end / DT) + 1))
    result = evaluate(m, series, [Event("capture", 2.0, 40)])
    assert result.verdict == verdict and result.value is None
    if verdict == "FAIL":
        assert result.window == (2.0, 12.0)
        assert result.note == ("no 'latch' within 10 s of 'capture' (none in the 10.5 s the "
                               "run went on)")


def test_count_counts_named_events_in_the_window() -> None:
    log = EventLog()
    for t in (1.0, 2.0, 3.0):
        log.record("fault", t, int(t * 20), "drive_fault")
    log.record("latch", 2.5, 50)
    m = MeasurementSpec(name="n", kind="count", signal="fault",
                        window=Window(Anchor("time", time=1.5), Anchor("end")), high=1)
    result = evaluate(m, grid([0.0] * 100), log)
    assert (result.value, result.verdict) == (2.0, "FAIL")


def test_start_and_end_without_samples_fall_back_to_events() -> None:
    m = MeasurementSpec(name="n", kind="count", signal="fault")
    result = evaluate(m, Series(), [Event("fault", 3.0, 60), Event("end", 4.0, 80)])
    assert result.window == (0.0, 4.0) and result.value == 1.0


# ====================================================================== parsing


def test_from_mapping_round_trips_through_to_mapping() -> None:
    data = {
        "name": "settle", "kind": "settling_time", "signal": "contact_fz", "unit": "s",
        "window": {"from": {"event": "seated", "offset": -1.5}, "to": "end"},
        "limits": {"high": 30}, "reference": 15, "target": 0.0, "tolerance": 10.0,
        "description": "post-seat settling",
    }
    parsed = MeasurementSpec.from_mapping(data)
    assert parsed.window.start == Anchor("event", event="seated", offset=-1.5)
    assert parsed.high == 30.0 and parsed.low is None
    assert MeasurementSpec.from_mapping(parsed.to_mapping()) == parsed


@pytest.mark.parametrize(("data", "message"), [
    ({"name": "a", "kind": "max", "signal": "x", "limits": {"high": "abc"}},
     "m[0].limits.high: expected a number, got 'abc'"),
    ({"name": "a", "kind": "maximum", "signal": "x"}, "m[0].kind: expected one of max,"),
    ({"name": "a", "kind": "max"}, "m[0].signal: required key is missing"),
    ({"name": "a", "kind": "max", "signal": "x", "tolerance": 1.0},
     "m[0].tolerance: unknown key"),
    ({"name": "a", "kind": "settling_time", "signal": "x"},
     "m[0].tolerance: required key is missing"),
    ({"name": "a", "kind": "max", "signal": "x", "window": {"from": {"event": "lacth"}}},
     "m[0].window.from.event: expected one of capture,"),
    ({"name": "a", "kind": "max", "signal": "x", "limits": {"low": 2, "high": 1}},
     "m[0].limits: expected low ≤ high"),
    ({"name": "a", "kind": "count", "signal": "contact_fz"},
     "m[0].signal: expected an event name"),
    ({"name": "a", "kind": "time_between", "from_event": "capture"},
     "m[0].to_event: required key is missing"),
    ({"name": "a", "kind": "oscillations", "signal": "x"},
     "m[0].threshold: required key is missing"),
])
def test_from_mapping_errors_name_the_dotted_key(data: dict[str, Any], message: str) -> None:
    with pytest.raises(FieldError) as info:
        MeasurementSpec.from_mapping(data, "m[0]")
    assert str(info.value).startswith(message), str(info.value)


def test_result_describe_and_dict_round_trip() -> None:
    result = MeasurementResult("peak", 342.5, "N", None, 400.0, "PASS", "", (1.0, 2.0))
    assert result.describe() == "342.5 N [-inf, 400] PASS"
    assert MeasurementResult.from_dict(result.to_dict()) == result
