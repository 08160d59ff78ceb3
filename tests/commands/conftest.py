"""A fake bench for `hil run` / `hil accept`: canned records in milliseconds, no processes.

The commands call ``hil.bench.session.run_scenario`` through the module, so patching that
attribute replaces the whole bench. The fake writes a real record directory (RecordWriter)
so everything downstream (reports, paths in the summary) reads what a bench would leave.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from hil.bench import session
from hil.scenario import MeasurementResult, RecordWriter, RunRecord, Scenario, Timing

PNG = b"\x89PNG\r\n\x1a\nnot really a picture"

_PEAK = MeasurementResult("peak", 234.3, "N", None, 1200.0, "PASS", window=(0.05, 6.0))
CANNED: dict[str, tuple[list[MeasurementResult], list[str]]] = {
    "PASS": ([_PEAK, MeasurementResult("final_gap", 0.001, "m", -0.01, 0.01, "PASS")], []),
    "FAIL": ([_PEAK, MeasurementResult("plateau_force", 410.0, "N", 288.0, 352.0, "FAIL")],
             []),
    "ERROR": ([_PEAK, MeasurementResult("settling", None, "s", None, 25.0, "ERROR",
                                        note="event 'seated' did not occur")], []),
    "ABORTED": ([], ["interrupted (Ctrl-C)"]),
}


def _growth(scenario: Scenario, verdict: str) -> list[MeasurementResult]:
    """stability_paper's per-run figure, so its sweep has a crossing (at 60 N/mm) to find."""
    if verdict == "ABORTED" or not any(m.name == "swing_growth" for m in scenario.measurements):
        return []
    k = float(scenario.bench.plant_overrides["seat_stiffness"])
    return [MeasurementResult("swing_growth", (k - 60.0e3) * 1e-6, "1/s", None, None, "PASS")]


@dataclass
class FakeBench:
    """Stands in for run_scenario; ``verdicts`` by run name or base name, else PASS."""

    verdicts: dict[str, str] = field(default_factory=dict)
    interrupt: str | None = None  # this run writes its record, then raises KeyboardInterrupt
    calls: list[dict[str, Any]] = field(default_factory=list)

    def verdict(self, name: str) -> str:
        return self.verdicts.get(name, self.verdicts.get(name.split("[")[0], "PASS"))

    def __call__(self, scenario: Scenario, directory: str | Path, *, mode: str | None = None,
                 progress: Callable[[str], None] | None = None,
                 plot: bool = True, log_suffix: str = ".blf") -> RunRecord:
        self.calls.append({"name": scenario.name, "directory": Path(directory), "mode": mode,
                           "plot": plot, "log_suffix": log_suffix})
        writer = RecordWriter(directory)
        if progress is not None:
            progress(f"{scenario.name}: bench up, controller starting (fake)")
        interrupted = scenario.name == self.interrupt
        verdict = "ABORTED" if interrupted else self.verdict(scenario.name)
        measurements, notes = CANNED[verdict]
        measurements = list(measurements) + _growth(scenario, verdict)
        record = RunRecord(
            scenario=scenario.to_mapping(), verdict=verdict, measurements=measurements,
            notes=list(notes), bus_logs={"host": "bus_host.blf"},
            timing=Timing(wall_s=0.01, bench_s=6.0, realtime_factor=600.0))
        (writer.directory / "bus_host.blf").write_bytes(b"")
        if plot and verdict != "ABORTED":
            (writer.directory / "plot.png").write_bytes(PNG)
        writer.write(record)
        if interrupted:
            raise KeyboardInterrupt
        if progress is not None:
            progress(f"{scenario.name}: {verdict}")
        return record


@pytest.fixture
def fake_bench(monkeypatch: pytest.MonkeyPatch) -> FakeBench:
    fake = FakeBench()
    monkeypatch.setattr(session, "run_scenario", fake)
    return fake


SCENARIO = """\
name: {name}
bench: {{plant: fig8_bench, duration: 6.0}}
measurements:
  - name: peak
    kind: max
    signal: contact_fz
    window: {{from: start, to: end}}
    unit: N
    limits: {{high: 1200.0}}
"""


def write_scenario(directory: Path, name: str = "tiny", extra: str = "") -> Path:
    """A small valid scenario file (``extra``: more top-level YAML, e.g. a sweep)."""
    path = directory / f"{name}.yaml"
    path.write_text(SCENARIO.format(name=name) + textwrap.dedent(extra), encoding="utf-8")
    return path


@pytest.fixture
def make_scenario(tmp_path: Path) -> Callable[..., Path]:
    """write_scenario into tmp_path (fixtures, because test modules cannot import conftest)."""
    return lambda name="tiny", extra="": write_scenario(tmp_path, name, extra)
