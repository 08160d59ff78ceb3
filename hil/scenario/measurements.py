"""Measurements with units and limits (the OpenHTF shape): what a run is judged on.

A :class:`MeasurementSpec` says what to compute (``kind``) from which signal (a
:class:`~hil.scenario.series.Series` column, or events), over which window, and the
limits the value must lie in (``low ≤ value ≤ high``; either may be absent; neither:
recorded only, always PASS). :func:`evaluate` turns it into a :class:`MeasurementResult`.

Kinds (value over the samples with ``t0 ≤ t ≤ t1``):

* ``max``, ``min``, ``max_abs`` (peak of |x|), ``mean``, ``final`` (last sample),
  ``peak_to_peak`` (max − min), ``band`` (max |x − mean|);
* ``settling_time``: seconds from the window start to the first sample from which
  |x − target| ≤ tolerance holds to the window end (``target`` defaults to the final
  value). Never settled (out of tolerance at the window end): FAIL, value None;
* ``oscillations`` (ringing): sign changes of x − mean, counting only excursions beyond
  ±``threshold`` (a dead band, so noise around the mean is not ringing);
* ``growth_rate``: the rate σ (1/s) of the envelope of the swings of x about ``target``
  [0] beyond ±``threshold`` (hil/scenario/envelope.py): < 0 dying out, > 0 growing; ERROR
  with fewer than three swings to fit;
* ``count``: events called ``signal`` in the window (e.g. ``fault``);
* ``time_between``: seconds from the first ``from_event`` to the first ``to_event`` at or
  after it (no series, no window); no ``to_event`` at all is a FAIL once the run went on
  past the high limit (it did not come in time), an ERROR before that.

Windows are ``{from: ANCHOR, to: ANCHOR}``; ANCHOR is ``start``/``end`` (first/last sample),
``{time: s}`` or ``{event: name, offset: s}`` (the first such event; offset may be
negative). An anchor event that never happened makes the result ERROR with a note, as do a
missing column, an empty window or a window whose end precedes its start. NaN samples (a
column that started late) are dropped and counted in the note.

:func:`outcome` folds results: any FAIL → FAIL, else any ERROR or CUT → ERROR, else PASS. A
limit violation is the stronger statement (the device under test is wrong), an ERROR only
says the bench could not tell. CUT is what a window the controller's death cut short is
marked (hil/scenario/controller_outcome.py): neither PASS nor FAIL.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from . import _check as c
from ._check import FieldError
from .envelope import MIN_PEAKS, growth_rate
from .events import EVENT_NAMES, Event, EventLog
from .series import Series

__all__ = [
    "KINDS",
    "VERDICTS",
    "Anchor",
    "MeasurementResult",
    "MeasurementSpec",
    "Window",
    "evaluate",
    "evaluate_all",
    "format_limits",
    "limit_violation",
    "outcome",
    "results_by_name",
    "within_limits",
]

#: Every measurement kind (see the module docstring).
KINDS: tuple[str, ...] = (
    "max", "min", "max_abs", "mean", "final", "band", "peak_to_peak",
    "settling_time", "oscillations", "growth_rate", "count", "time_between",
)
#: Kinds computed from a Series column.
SERIES_KINDS = frozenset(KINDS) - {"count", "time_between"}
#: CUT: the controller died inside the window (controller_outcome.py): not judged.
VERDICTS: tuple[str, ...] = ("PASS", "FAIL", "ERROR", "CUT")
Verdict = Literal["PASS", "FAIL", "ERROR", "CUT"]
_Result = Callable[[float | None, Verdict, str, tuple[float, float] | None], "MeasurementResult"]
_Judged = Callable[[float, str, tuple[float, float]], "MeasurementResult"]

#: Spec keys each kind allows beyond the common ones.
_KIND_KEYS: dict[str, tuple[str, ...]] = {
    "settling_time": ("target", "tolerance"),
    "oscillations": ("threshold",),
    "growth_rate": ("target", "threshold"),
    "time_between": ("from_event", "to_event"),
}
_COMMON_KEYS = ("name", "kind", "signal", "window", "unit", "limits", "reference",
                "description")


# ====================================================================== windows


@dataclass(frozen=True)
class Anchor:
    """One end of a window: ``start``, ``end``, a time, or an event plus an offset."""

    kind: Literal["start", "end", "time", "event"]
    time: float = 0.0
    event: str = ""
    offset: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("start", "end", "time", "event"):
            raise FieldError("", f"expected start, end, {{time: s}} or {{event: name, "
                                 f"offset: s}}, got kind {self.kind!r}")
        if self.kind == "event" and self.event not in EVENT_NAMES:
            raise FieldError("event", f"expected one of {', '.join(EVENT_NAMES)}, "
                                      f"got {self.event!r}")

    @classmethod
    def parse(cls, value: Any, path: str) -> Anchor:
        """From the YAML form (see the module docstring)."""
        if value in ("start", "end"):
            return cls(value)
        if not isinstance(value, Mapping):
            raise FieldError(path, f"expected start, end, {{time: s}} or {{event: name, "
                                   f"offset: s}}, got {c.show(value)}")
        data = c.mapping(value, path)
        if "time" in data:
            c.known_keys(data, path, ("time",))
            return cls("time", time=c.number(data["time"], c.join(path, "time")))
        if "event" in data:
            c.known_keys(data, path, ("event", "offset"))
            name = c.string(data["event"], c.join(path, "event"), choices=EVENT_NAMES)
            offset = c.number(data.get("offset", 0.0), c.join(path, "offset"))
            return cls("event", event=name, offset=offset)
        raise FieldError(path, f"expected a mapping with 'time' or 'event', got {c.show(value)}")

    def to_mapping(self) -> str | dict[str, Any]:
        """The YAML form."""
        if self.kind in ("start", "end"):
            return self.kind
        if self.kind == "time":
            return {"time": self.time}
        return {"event": self.event, "offset": self.offset}

    def resolve(self, series: Series, events: EventLog) -> float:
        """The anchor's bench time; raises LookupError if its event never happened."""
        if self.kind == "time":
            return self.time
        if self.kind == "event":
            found = events.first(self.event)
            if found is None:
                raise LookupError(f"event '{self.event}' did not occur")
            return found.t + self.offset
        if len(series):
            t = series.column("t")
            return float(t[0] if self.kind == "start" else t[-1])
        if self.kind == "start":
            return 0.0
        end = events.first("end")
        if end is not None:
            return end.t
        last = events.last_time
        return 0.0 if last is None else last


@dataclass(frozen=True)
class Window:
    """``[start, end]`` of a measurement (default: the whole run)."""

    start: Anchor = Anchor("start")
    end: Anchor = Anchor("end")

    @classmethod
    def parse(cls, value: Any, path: str) -> Window:
        """From ``{from: ANCHOR, to: ANCHOR}`` (either key may be left out)."""
        data = c.mapping(value, path)
        c.known_keys(data, path, ("from", "to"))
        return cls(Anchor.parse(data.get("from", "start"), c.join(path, "from")),
                   Anchor.parse(data.get("to", "end"), c.join(path, "to")))

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form."""
        return {"from": self.start.to_mapping(), "to": self.end.to_mapping()}

    def resolve(self, series: Series, events: EventLog) -> tuple[float, float]:
        """``(t0, t1)``; LookupError names an anchor event that never happened."""
        return self.start.resolve(series, events), self.end.resolve(series, events)


# ====================================================================== specs


@dataclass(frozen=True)
class MeasurementSpec:
    """What to measure and its limits (the module docstring describes the kinds)."""

    name: str
    kind: str
    signal: str | None = None
    window: Window = field(default_factory=Window)
    unit: str = ""
    low: float | None = None
    high: float | None = None
    reference: float | None = None
    description: str = ""
    target: float | None = None
    tolerance: float | None = None
    threshold: float | None = None
    from_event: str | None = None
    to_event: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise FieldError("name", f"expected a non-empty string, got {c.show(self.name)}")
        if self.kind not in KINDS:
            raise FieldError("kind", f"expected one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "time_between":
            if self.signal is not None:
                raise FieldError("signal", "time_between takes from_event/to_event, no signal")
            if self.window != Window():
                raise FieldError("window", "time_between has no window (it spans its events)")
            for key in ("from_event", "to_event"):
                value = getattr(self, key)
                if value is None:
                    raise FieldError(key, "required key is missing (kind time_between)")
                if value not in EVENT_NAMES:
                    raise FieldError(key, f"expected one of {', '.join(EVENT_NAMES)}, "
                                          f"got {value!r}")
        else:
            if not isinstance(self.signal, str) or not self.signal:
                raise FieldError("signal", "required key is missing (a series column name"
                                 + (", here an event name)" if self.kind == "count" else ")"))
            if self.kind == "count" and self.signal not in EVENT_NAMES:
                raise FieldError("signal", f"expected an event name ({', '.join(EVENT_NAMES)})"
                                           f", got {self.signal!r}")
        allowed = _KIND_KEYS.get(self.kind, ())
        for key in ("target", "tolerance", "threshold", "from_event", "to_event"):
            if getattr(self, key) is not None and key not in allowed:
                raise FieldError(key, f"not a key of kind {self.kind}"
                                      + (f" (it takes {', '.join(allowed)})" if allowed else ""))
        if self.kind == "settling_time" and self.tolerance is None:
            raise FieldError("tolerance", "required key is missing (kind settling_time)")
        if self.tolerance is not None and not self.tolerance > 0:
            raise FieldError("tolerance", f"expected a number > 0, got {self.tolerance!r}")
        if self.kind in ("oscillations", "growth_rate") and self.threshold is None:
            raise FieldError("threshold", f"required key is missing (kind {self.kind})")
        if self.threshold is not None and not self.threshold >= 0:
            raise FieldError("threshold", f"expected a number ≥ 0, got {self.threshold!r}")
        if self.low is not None and self.high is not None and self.low > self.high:
            raise FieldError("limits", f"expected low ≤ high, got low {self.low!r} > "
                                       f"high {self.high!r}")

    @classmethod
    def from_mapping(cls, data: Any, path: str = "") -> MeasurementSpec:
        """Parse one ``measurements:`` entry; FieldError names the dotted key."""
        data = c.mapping(data, path)
        kind = c.string(data.get("kind"), c.join(path, "kind"), choices=KINDS)
        c.known_keys(data, path, _COMMON_KEYS + _KIND_KEYS.get(kind, ()), ("name", "kind"))
        values: dict[str, Any] = {
            "name": c.string(data["name"], c.join(path, "name")),
            "kind": kind,
        }
        if "signal" in data:
            values["signal"] = c.string(data["signal"], c.join(path, "signal"))
        if "window" in data:
            values["window"] = Window.parse(data["window"], c.join(path, "window"))
        if "unit" in data:
            values["unit"] = c.string(data["unit"], c.join(path, "unit"), nonempty=False)
        if "description" in data:
            values["description"] = c.string(data["description"], c.join(path, "description"),
                                             nonempty=False)
        if "limits" in data:
            where = c.join(path, "limits")
            limits = c.mapping(data["limits"], where)
            c.known_keys(limits, where, ("low", "high"))
            values["low"] = c.optional_number(limits.get("low"), c.join(where, "low"))
            values["high"] = c.optional_number(limits.get("high"), c.join(where, "high"))
        for key in ("reference", "target", "tolerance", "threshold"):
            if key in data:
                values[key] = c.optional_number(data[key], c.join(path, key))
        for key in ("from_event", "to_event"):
            if key in data:
                values[key] = c.string(data[key], c.join(path, key))
        try:
            return cls(**values)
        except FieldError as exc:
            raise FieldError(c.join(path, exc.path) if exc.path else path, exc.message) from None

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form (what :meth:`from_mapping` reads back to an equal spec)."""
        out: dict[str, Any] = {"name": self.name, "kind": self.kind}
        if self.signal is not None:
            out["signal"] = self.signal
        if self.kind != "time_between":
            out["window"] = self.window.to_mapping()
        if self.unit:
            out["unit"] = self.unit
        if self.low is not None or self.high is not None:
            out["limits"] = {"low": self.low, "high": self.high}
        for key in ("reference", "target", "tolerance", "threshold", "from_event", "to_event"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.description:
            out["description"] = self.description
        return out


# ====================================================================== results


@dataclass(frozen=True)
class MeasurementResult:
    """A measured value, its limits and verdict; ``window`` is the resolved ``[t0, t1]``."""

    name: str
    value: float | None
    unit: str
    low: float | None
    high: float | None
    verdict: Verdict
    note: str = ""
    window: tuple[float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready mapping."""
        return {
            "name": self.name,
            "value": self.value,
            "unit": self.unit,
            "low": self.low,
            "high": self.high,
            "verdict": self.verdict,
            "note": self.note,
            "window": None if self.window is None else list(self.window),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MeasurementResult:
        """The inverse of :meth:`to_dict` (non-finite numbers may come back as strings)."""
        window = data.get("window")
        return cls(
            name=str(data["name"]),
            value=_maybe_float(data.get("value")),
            unit=str(data.get("unit", "")),
            low=_maybe_float(data.get("low")),
            high=_maybe_float(data.get("high")),
            verdict=data["verdict"],
            note=str(data.get("note", "")),
            window=None if window is None else (float(window[0]), float(window[1])),
        )

    def describe(self) -> str:
        """``value unit [low, high] verdict``: one line for logs and JUnit properties."""
        value = "None" if self.value is None else f"{self.value:.6g}"
        unit = f" {self.unit}" if self.unit else ""
        return f"{value}{unit} {format_limits(self.low, self.high)} {self.verdict}"


def _maybe_float(value: Any) -> float | None:
    return None if value is None else float(value)


def format_limits(low: float | None, high: float | None) -> str:
    """``[low, high]`` with an absent limit shown as -inf / inf."""
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return f"[{lo}, {hi}]"


def within_limits(value: float, low: float | None, high: float | None) -> bool:
    """``low ≤ value ≤ high`` with an absent limit not checked."""
    return (low is None or value >= low) and (high is None or value <= high)


def limit_violation(value: float, low: float | None, high: float | None,
                    unit: str = "") -> str | None:
    """``"410 N above high 352"`` when ``value`` is outside its limits, else None."""
    if within_limits(value, low, high):
        return None
    side = f"below low {low:g}" if low is not None and value < low else f"above high {high:g}"
    return f"{value:.6g}{f' {unit}' if unit else ''} {side}"


def outcome(results: Iterable[MeasurementResult]) -> Verdict:
    """Any FAIL → FAIL, else any ERROR or CUT → ERROR, else PASS (also for no results)."""
    verdicts = {r.verdict for r in results}
    if "FAIL" in verdicts:
        return "FAIL"
    if verdicts & {"ERROR", "CUT"}:
        return "ERROR"
    return "PASS"


# ====================================================================== evaluation


def evaluate_all(specs: Iterable[MeasurementSpec], series: Series,
                 events: EventLog | Iterable[Event]) -> list[MeasurementResult]:
    """:func:`evaluate` for each spec, in order."""
    log = events if isinstance(events, EventLog) else EventLog(events)
    return [evaluate(spec, series, log) for spec in specs]


def evaluate(spec: MeasurementSpec, series: Series,
             events: EventLog | Iterable[Event]) -> MeasurementResult:
    """Compute one measurement and judge it against its limits."""
    log = events if isinstance(events, EventLog) else EventLog(events)

    def result(value: float | None, verdict: Verdict, note: str,
               window: tuple[float, float] | None) -> MeasurementResult:
        return MeasurementResult(spec.name, value, spec.unit, spec.low, spec.high, verdict,
                                 note, window)

    def judged(value: float, note: str, window: tuple[float, float]) -> MeasurementResult:
        fail = limit_violation(value, spec.low, spec.high, spec.unit)
        if fail is None:
            return result(value, "PASS", note, window)
        return result(value, "FAIL", f"{fail}; {note}" if note else fail, window)

    if spec.kind == "time_between":
        times = series.column("t") if "t" in series and len(series) else None
        run_end = float(times[-1]) if times is not None else None
        return _time_between(spec, log, result, judged, run_end)
    try:
        t0, t1 = spec.window.resolve(series, log)
    except LookupError as exc:
        return result(None, "ERROR", str(exc), None)
    window = (t0, t1)
    if t0 > t1:
        return result(None, "ERROR", f"empty window: from {t0:g} s is after to {t1:g} s",
                      window)
    if spec.kind == "count":
        return judged(float(len(log.between(t0, t1, spec.signal))), "", window)

    assert spec.signal is not None  # checked by MeasurementSpec
    if spec.signal not in series:
        return result(None, "ERROR", f"no column '{spec.signal}' in the series; available: "
                                     f"{', '.join(series.names)}", window)
    mask = series.window(t0, t1)
    x = np.asarray(series.column(spec.signal), dtype=np.float64)[mask]
    tt = series.column("t")[mask]
    finite = np.isfinite(x)
    note = ""
    if not finite.all():
        dropped = int(x.size - np.count_nonzero(finite))
        x, tt = x[finite], tt[finite]
        note = f"{dropped} non-finite sample(s) ignored"
    if x.size == 0:
        return result(None, "ERROR", f"no samples of '{spec.signal}' in the window "
                                     f"[{t0:g}, {t1:g}] s", window)
    kind = spec.kind
    if kind == "settling_time":
        target = float(x[-1]) if spec.target is None else spec.target
        assert spec.tolerance is not None
        outside = np.abs(x - target) > spec.tolerance
        if outside[-1]:
            never = (f"never settled: |{spec.signal} − {target:g}| ≤ {spec.tolerance:g} "
                     f"does not hold at the window end ({float(tt[-1]):g} s)")
            return result(None, "FAIL", f"{never}; {note}" if note else never, window)
        first = int(np.flatnonzero(outside)[-1]) + 1 if outside.any() else 0
        return judged(float(tt[first]) - t0, note, window)
    if kind == "growth_rate":
        assert spec.threshold is not None
        target = 0.0 if spec.target is None else spec.target
        rate, peaks = growth_rate(tt, x, target, spec.threshold)
        if rate is None:
            few = (f"{peaks} swing(s) of {spec.signal} beyond ±{spec.threshold:g} about "
                   f"{target:g}: at least {MIN_PEAKS} are needed to fit a growth rate")
            return result(None, "ERROR", f"{few}; {note}" if note else few, window)
        fitted = f"{peaks} swings fitted"
        return judged(rate, f"{fitted}; {note}" if note else fitted, window)
    return judged(_reduce(kind, x, spec.threshold), note, window)


def _mean(x: np.ndarray) -> float:
    """The mean taken about the first sample: exact for a constant signal (a plain
    ``np.mean`` of 13 equal values may differ from them in the last bit, and a band or
    a ringing count must then not see a deviation that is not there)."""
    first = float(x[0])
    return first + float(np.mean(x - first))


def _reduce(kind: str, x: np.ndarray, threshold: float | None) -> float:
    """The value of a plain series kind over the window's samples."""
    if kind == "max":
        return float(np.max(x))
    if kind == "min":
        return float(np.min(x))
    if kind == "max_abs":
        return float(np.max(np.abs(x)))
    if kind == "mean":
        return _mean(x)
    if kind == "final":
        return float(x[-1])
    if kind == "peak_to_peak":
        return float(np.max(x) - np.min(x))
    if kind == "band":
        return float(np.max(np.abs(x - _mean(x))))
    if kind == "oscillations":
        deviation = x - _mean(x)
        level = 0.0 if threshold is None else threshold
        signs = np.where(deviation > level, 1, np.where(deviation < -level, -1, 0))
        signs = signs[signs != 0]
        return float(np.count_nonzero(signs[1:] != signs[:-1]))
    raise ValueError(f"unknown measurement kind {kind!r}")


def _time_between(spec: MeasurementSpec, log: EventLog, result: _Result,
                  judged: _Judged, run_end: float | None) -> MeasurementResult:
    """The first ``to_event`` at or after the first ``from_event``. None came: FAIL when
    the run went on past the high limit (it did not come in time: that is the violation),
    else ERROR (the run ended too early to tell)."""
    start = log.first(spec.from_event or "")
    if start is None:
        return result(None, "ERROR", f"event '{spec.from_event}' did not occur", None)
    later = [e for e in log.all(spec.to_event or "") if e.t >= start.t]
    if not later and spec.high is not None and run_end is not None and (
            run_end - start.t > spec.high):
        return result(None, "FAIL", f"no '{spec.to_event}' within {spec.high:g} s of "
                                    f"'{spec.from_event}' (none in the "
                                    f"{run_end - start.t:.6g} s the run went on)",
                      (start.t, start.t + spec.high))
    if not later:
        before = f" after '{spec.from_event}'" if log.first(spec.to_event or "") else ""
        return result(None, "ERROR", f"event '{spec.to_event}' did not occur{before}",
                      (start.t, start.t))
    stop = min(later, key=lambda e: e.t)
    return judged(stop.t - start.t, "", (start.t, stop.t))


def results_by_name(results: Sequence[MeasurementResult]) -> dict[str, MeasurementResult]:
    """Results keyed by measurement name (for plots and reports)."""
    return {r.name: r for r in results}
