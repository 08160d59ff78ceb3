"""Figures of a whole sweep: the swept value at which a per-run measurement crosses a level.

One run cannot say where a loop's stability limit lies; a sweep over the parameter can. A
:class:`CrossingSpec` (``sweep.figures:`` in a scenario file) names a measurement every
run of the sweep has, and a level; :func:`find_crossing` returns the swept value at which
the measurement first passes the level, linearly interpolated between the two neighbouring
runs that bracket it (the sweep's values in ascending order). With the envelope growth rate
(kind ``growth_rate``) and level 0 that is the onset of ringing: the measured stability
limit. The figure is judged against its own limits like any measurement, so a sweep whose
limit lies outside them FAILs, and one that never crosses (or whose runs could not measure)
is an ERROR that says so.

Why linear interpolation: near the limit the growth rate of a delayed loop is close to
linear in the swept gain (the root crosses the imaginary axis with a finite speed), so
between grid points 5–10 % apart the interpolation error is far below the grid step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .spec import Scenario

from . import _check as c
from ._check import FieldError
from .measurements import MeasurementResult, limit_violation, outcome
from .record import RunRecord, now_iso

__all__ = ["SWEEP_SUFFIX", "CrossingSpec", "find_crossing", "sweep_record"]

#: The name of a sweep's own record: ``NAME[sweep]`` beside its runs ``NAME[key=value]``.
SWEEP_SUFFIX = "[sweep]"


@dataclass(frozen=True)
class CrossingSpec:
    """``sweep.figures[i]``: where ``measurement`` crosses ``level`` across the sweep."""

    name: str
    measurement: str
    level: float = 0.0
    unit: str = ""
    low: float | None = None
    high: float | None = None
    reference: float | None = None
    description: str = ""

    @classmethod
    def from_mapping(cls, data: Any, path: str, measurements: Sequence[str]) -> CrossingSpec:
        """Parse one entry; ``measurements`` are the scenario's measurement names."""
        data = c.mapping(data, path)
        c.known_keys(data, path, ("name", "measurement", "level", "unit", "limits",
                                  "reference", "description"), ("name", "measurement"))
        low = high = None
        if "limits" in data:
            where = c.join(path, "limits")
            limits = c.mapping(data["limits"], where)
            c.known_keys(limits, where, ("low", "high"))
            low = c.optional_number(limits.get("low"), c.join(where, "low"))
            high = c.optional_number(limits.get("high"), c.join(where, "high"))
            if low is not None and high is not None and low > high:
                raise FieldError(where, f"expected low ≤ high, got low {low!r} > high {high!r}")
        return cls(
            name=c.string(data["name"], c.join(path, "name")),
            measurement=c.string(data["measurement"], c.join(path, "measurement"),
                                 choices=tuple(measurements)),
            level=c.number(data.get("level", 0.0), c.join(path, "level")),
            unit=c.string(data.get("unit", ""), c.join(path, "unit"), nonempty=False),
            low=low,
            high=high,
            reference=c.optional_number(data.get("reference"), c.join(path, "reference")),
            description=c.string(data.get("description", ""), c.join(path, "description"),
                                 nonempty=False),
        )

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form (what :meth:`from_mapping` reads back to an equal spec)."""
        out: dict[str, Any] = {"name": self.name, "measurement": self.measurement,
                               "level": self.level}
        if self.unit:
            out["unit"] = self.unit
        if self.low is not None or self.high is not None:
            out["limits"] = {"low": self.low, "high": self.high}
        if self.reference is not None:
            out["reference"] = self.reference
        if self.description:
            out["description"] = self.description
        return out


def find_crossing(spec: CrossingSpec, values: Sequence[float],
                  results: Sequence[Mapping[str, MeasurementResult]]) -> MeasurementResult:
    """The figure over a sweep: ``values[i]`` is run i's swept value, ``results[i]`` its
    measurement results by name. Runs whose measurement has no value are left out (named
    in the note)."""

    def result(value: float | None, verdict: str, note: str) -> MeasurementResult:
        return MeasurementResult(spec.name, value, spec.unit, spec.low, spec.high,
                                 verdict, note)  # type: ignore[arg-type]

    points: list[tuple[float, float]] = []
    missing: list[str] = []
    for value, by_name in zip(values, results, strict=True):
        measured = by_name.get(spec.measurement)
        if measured is None or measured.value is None:
            missing.append(f"{value:g}")
        else:
            points.append((float(value), float(measured.value)))
    points.sort()
    left_out = f"; runs without {spec.measurement}: {', '.join(missing)}" if missing else ""
    for (x0, y0), (x1, y1) in pairwise(points):
        if (y0 - spec.level) * (y1 - spec.level) <= 0.0 and y0 != y1:
            x = x0 + (spec.level - y0) * (x1 - x0) / (y1 - y0)
            note = (f"{spec.measurement} crosses {spec.level:g} between {x0:g} ({y0:.4g}) "
                    f"and {x1:g} ({y1:.4g}){left_out}")
            fail = limit_violation(x, spec.low, spec.high, spec.unit)
            return result(x, "PASS", note) if fail is None else result(x, "FAIL",
                                                                       f"{fail}; {note}")
    shown = ", ".join(f"{x:g}: {y:.4g}" for x, y in points) or "none"
    return result(None, "ERROR", f"{spec.measurement} never crosses {spec.level:g} over the "
                                 f"sweep ({shown}){left_out}")


def sweep_record(scenario: Scenario, children: Sequence[RunRecord]) -> RunRecord:
    """The sweep's own record: its figures as measurements, judged like a run's.

    ``children`` are the records of the sweep's runs in the order of ``sweep.values``. A
    sweep with a run that did not finish (ABORTED) has no figures to speak of: ERROR. Its
    scenario mapping is the sweep's (key, values, figures), so the record says what was
    swept and is read back like any other (``hil report``, the HTML report, JUnit).
    """
    sweep = scenario.sweep
    assert sweep is not None and sweep.figures, "sweep_record needs a sweep with figures"
    mapping = scenario.to_mapping()
    mapping["name"] = scenario.name + SWEEP_SUFFIX
    unfinished = [r.name for r in children if r.verdict == "ABORTED"]
    if unfinished or len(children) != len(sweep.values):
        aborted = f"; aborted: {', '.join(unfinished)}" if unfinished else ""
        note = (f"not every run of the sweep finished ({len(children)} of "
                f"{len(sweep.values)}{aborted})")
        return RunRecord(scenario=mapping, verdict="ERROR", notes=[note], finished=now_iso())
    by_name = [{m.name: m for m in record.measurements} for record in children]
    values = [float(v) for v in sweep.values]
    figures = [find_crossing(spec, values, by_name) for spec in sweep.figures]
    return RunRecord(scenario=mapping, verdict=outcome(figures), measurements=figures,
                     notes=[f"figures of the sweep over {sweep.key}: {len(children)} runs"],
                     finished=now_iso())
