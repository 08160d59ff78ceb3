"""Plots and suite reports: PNGs that never fail a run, JUnit/HTML/JSON that read back."""

from __future__ import annotations

import base64
import json
import re
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from hil.scenario.events import EventLog
from hil.scenario.measurements import MeasurementSpec, evaluate_all, outcome
from hil.scenario.plots import decimate, plot_run, plot_sweep
from hil.scenario.record import RecordWriter, RunRecord, Timing
from hil.scenario.report import suite_outcome, write_html, write_junit, write_summary_json
from hil.scenario.series import Series
from hil.scenario.spec import load_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def docking_run(n: int = 2600, dt: float = 0.05) -> tuple[Series, EventLog]:
    """A Fig. 8-like run: force rises to ~320 N, holds, drops and rings after seating."""
    t = np.arange(n) * dt
    seat = 0.75 * t[-1]
    force = np.where(t < 5.0, 0.0, 320.0 * (1 - np.exp(-(t - 5.0) / 2.0)))
    after = t >= seat
    force[after] = 80.0 * np.exp(-(t[after] - seat) / 3.0) * np.cos(2 * np.pi * 0.3
                                                                   * (t[after] - seat))
    gap = np.maximum(0.2 - 0.004 * np.maximum(t - 5.0, 0.0), 0.0)
    series = Series.from_arrays({"t": t, "cycle": np.arange(n), "contact_fz": force,
                                 "gap": gap})
    log = EventLog()
    log.record("capture", 5.0, 100)
    log.record("latch", 20.0, 400)
    log.record("seated", seat, int(seat / dt))
    log.record("fault", seat + 10.0, int((seat + 10.0) / dt), "drive_fault")
    log.record("safe_stop", seat + 10.2, int((seat + 10.2) / dt))
    return series, log


@pytest.fixture(scope="module")
def example_specs() -> tuple[MeasurementSpec, ...]:
    return load_scenario("example").measurements


def test_plot_run_draws_a_png_quickly(tmp_path: Path,
                                      example_specs: tuple[MeasurementSpec, ...]) -> None:
    series, log = docking_run(n=30_000, dt=0.005)
    results = evaluate_all(example_specs, series, log)
    plot_run(series, log, results, example_specs, tmp_path / "warm.png")  # imports, fonts
    times = []
    for _ in range(3):  # the best of three: a busy CI host must not fail this
        start = time.perf_counter()
        path = plot_run(series, log, results, example_specs, tmp_path / "run.png", title="ex")
        times.append(time.perf_counter() - start)
    assert path.read_bytes().startswith(PNG_MAGIC)
    assert min(times) < 0.5, f"plot took {min(times):.3f} s"


def test_plot_run_survives_missing_columns_and_an_empty_series(
        tmp_path: Path, example_specs: tuple[MeasurementSpec, ...]) -> None:
    series, log = docking_run(n=50)
    results = evaluate_all(example_specs, series, log)
    path = plot_run(series, log, results, example_specs, tmp_path / "a.png",
                    force_signal="ft_fz", position_signal="tip_z")
    assert path.read_bytes().startswith(PNG_MAGIC)
    empty = plot_run(Series(), [], [], [], tmp_path / "b.png")
    assert empty.read_bytes().startswith(PNG_MAGIC)


def test_plot_sweep(tmp_path: Path, example_specs: tuple[MeasurementSpec, ...]) -> None:
    series, log = docking_run(n=400)
    results = evaluate_all(example_specs[:3], series, log)
    points = [(k, results) for k in (1e4, 2e4, 4e4)]
    path = plot_sweep(points, tmp_path / "sweep.png", key="seat_stiffness")
    assert path.read_bytes().startswith(PNG_MAGIC)


def test_decimate_keeps_every_extreme_within_the_point_budget() -> None:
    rng = np.random.default_rng(7)
    for n in (10, 4999, 5000, 5001, 12_345, 100_000):
        t = np.arange(n, dtype=float)
        x = rng.normal(size=n)
        td, xd = decimate(t, x, 5000)
        assert len(td) <= 5000
        assert xd.max() == x.max() and xd.min() == x.min()
        assert np.all(np.diff(td) > 0)
        assert td[0] >= t[0] and td[-1] <= t[-1]


# ====================================================================== reports


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, example_specs: tuple[MeasurementSpec, ...]
         ) -> list[tuple[RunRecord, Path | None]]:
    """Three recorded runs under ``<tmp>/runs/``; the reports go to ``<tmp>``."""
    tmp_path = tmp_path_factory.getbasetemp() / "suite"
    out: list[tuple[RunRecord, Path | None]] = []
    scenario = load_scenario("example")
    for i, (name, n) in enumerate((("good", 2600), ("short", 300), ("aborted", 10))):
        series, log = docking_run(n=n)
        specs = example_specs[:4] if name == "good" else example_specs
        results = evaluate_all(specs, series, log)
        writer = RecordWriter(tmp_path / "runs" / name)
        mapping = scenario.to_mapping() | {"name": name}
        record = RunRecord(scenario=mapping, verdict=outcome(results), measurements=results,
                           events=log, bus_logs={"host": "host.log"},
                           timing=Timing(wall_s=1.0 + i, bench_s=float(series.column("t")[-1])))
        record.series_path = writer.write_series(series)
        if name == "aborted":
            record.verdict = "ABORTED"
            record.notes.append("controller died <badly> & early")
        writer.write(record)
        png = None if name == "aborted" else plot_run(series, log, results, specs,
                                                      writer.file("plot.png"))
        out.append((record, png))
    assert [r.verdict for r, _ in out][:1] == ["PASS"]
    return out


def suite_dir(runs: list[tuple[RunRecord, Path | None]]) -> Path:
    location = runs[0][0].location
    assert location is not None
    return location.parent.parent


def test_junit_has_one_case_per_scenario_with_properties_and_failures(
        runs: list[tuple[RunRecord, Path | None]]) -> None:
    (suite_dir(runs) / "report").mkdir(exist_ok=True)
    path = write_junit(suite_dir(runs) / "report" / "junit.xml", runs)
    root = ET.parse(path).getroot()
    suite = root.find("testsuite")
    assert suite is not None and suite.get("name") == "hil.accept"
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == ["good", "short", "aborted"]
    not_passed = [r for r, _ in runs if r.verdict != "PASS"]
    assert suite.get("tests") == "3" and suite.get("failures") == str(len(not_passed))
    for case, (record, _) in zip(cases, runs, strict=True):
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        assert props.pop("verdict") == record.verdict
        assert set(props) == {m.name for m in record.measurements}
        for m in record.measurements:
            assert re.fullmatch(r"\S+( \S+)? \[\S+, \S+\] (PASS|FAIL|ERROR)", props[m.name])
            assert props[m.name] == m.describe()
        failure = case.find("failure")
        if record.verdict == "PASS":
            assert failure is None
        else:
            assert failure is not None and failure.get("type") == record.verdict
            for m in record.measurements:
                if m.verdict != "PASS":
                    assert m.name in (failure.text or "")
        out = case.find("system-out")
        assert out is not None and f"../runs/{record.name}/record.json" in (out.text or "")


def test_html_is_self_contained_with_every_scenario_and_plot(
        runs: list[tuple[RunRecord, Path | None]]) -> None:
    path = write_html(suite_dir(runs) / "report.html", runs)
    text = path.read_text()
    for record, png in runs:
        assert f">{record.name}<" in text
        assert f'href="runs/{record.name}/record.json"' in text
        assert f'href="runs/{record.name}/host.log"' in text
        if png is not None:
            assert base64.b64encode(png.read_bytes()).decode() in text
    assert text.count('<img alt="') == 2
    assert '<img alt="good" src="data:image/png;base64,' in text
    assert "controller died &lt;badly&gt; &amp; early" in text
    assert "<badly>" not in text


def test_summary_json(runs: list[tuple[RunRecord, Path | None]]) -> None:
    path = write_summary_json(suite_dir(runs) / "summary.json", runs)
    data = json.loads(path.read_text())
    assert data["suite"] == "hil.accept"
    assert data["outcome"] == suite_outcome([r for r, _ in runs])
    assert sum(data["counts"].values()) == 3 and data["counts"]["ABORTED"] == 1
    assert [r["scenario"] for r in data["runs"]] == ["good", "short", "aborted"]
    assert data["runs"][0]["record"] == "runs/good/record.json"
    assert data["runs"][0]["plot"] == "runs/good/plot.png"
    assert data["runs"][2]["plot"] is None


@pytest.mark.parametrize(("verdicts", "expected"), [
    ((), "PASS"), (("PASS",), "PASS"), (("PASS", "ABORTED"), "ERROR"),
    (("ERROR", "FAIL"), "FAIL"), (("ERROR",), "ERROR"),
])
def test_suite_outcome(verdicts: tuple[str, ...], expected: str) -> None:
    assert suite_outcome([RunRecord(scenario={}, verdict=v) for v in verdicts]) == expected


def test_the_package_re_exports_plots_and_reports_lazily() -> None:
    import hil.scenario as package

    assert package.plot_run is plot_run and package.write_junit is write_junit
    with pytest.raises(AttributeError, match="no attribute 'plot_runs'"):
        _ = package.plot_runs
