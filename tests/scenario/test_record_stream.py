"""The record stream: written by RecordStream through the writer process, read back exactly;
a torn last line tolerated; a killed run's record rebuilt (hil/scenario/rebuild.py) with
the windows the kill cut marked CUT and the ones before it judged.

The bench is a stand-in here (a BenchResult the test appends to, as the bench's loop
does): what is tested is the stream and the rebuild, not the bench (the SIGKILLed real
runs are tests/scenarios/test_killed_run.py).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.bench.record_stream import RecordStream
from hil.bench.runner import BenchResult
from hil.scenario import Event, RecordWriter, RunRecord, Series, load_scenario
from hil.scenario.rebuild import report_of
from hil.scenario.stream import STREAM_FILE, StreamError, read_stream

PERIOD_S = 0.05


def _row(cycle: int, force: float) -> dict[str, float]:
    return {"t": round(cycle * PERIOD_S, 9), "cycle": float(cycle), "contact_fz": force,
            "gap": math.nan if cycle == 0 else 0.2 - 0.004 * cycle * PERIOD_S,
            "lift": math.inf if cycle == 1 else 0.0}


def _header() -> dict[str, Any]:
    scenario = load_scenario("fig8_paper").to_mapping()
    return {"scenario": scenario, "seeds": {"bench": 0}, "versions": {"python": "3"},
            "started": "2026-01-01T00:00:00.000+00:00", "log_suffix": ".blf",
            "cycle_log": "controller.cycles.jsonl",
            "controller_stderr": "controller.stderr.log"}


def _stream(directory: Path, rows: list[dict[str, float]], events: list[Event],
            exit_code: int | None = None, end: dict[str, Any] | None = None) -> Path:
    """A stream as a bench would leave it: rows and events appended while it follows."""
    directory.mkdir(parents=True, exist_ok=True)
    result = BenchResult()
    process = SimpleNamespace(returncode=exit_code)
    stream = RecordStream(directory / STREAM_FILE, _header())
    stream.follow(SimpleNamespace(result=result, controller=process))
    stream.note("mode lockstep")
    half = len(rows) // 2
    result.rows += rows[:half]
    result.events += [e for e in events if e.t <= rows[half - 1]["t"]]
    stream.flush()
    result.rows += rows[half:]
    result.events += [e for e in events if e.t > rows[half - 1]["t"]]
    result.errors.append("timeline action x: boom")
    assert stream.close(end) is None
    return directory


def test_rows_events_and_notes_read_back_exactly(tmp_path: Path) -> None:
    rows = [_row(c, 10.0 * c + 0.1) for c in range(40)]
    events = [Event("control_start", 0.0, 0), Event("fault", 1.0, 20, "sync_loss")]
    run = read_stream(_stream(tmp_path / "run", rows, events))
    assert not run.finished and run.skipped == 0
    assert run.series.column("cycle").tolist() == list(range(40))
    assert run.series.column("contact_fz").tolist() == [r["contact_fz"] for r in rows]
    assert math.isnan(run.series.column("gap")[0]) and run.series.column("lift")[1] == math.inf
    assert run.events == events
    assert run.notes == ["mode lockstep"] and run.errors == ["timeline action x: boom"]
    assert run.last_t == pytest.approx(39 * PERIOD_S)
    assert run.header["scenario"]["name"] == "fig8_paper"


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=30))
def test_any_float_survives_the_stream(tmp_path_factory: pytest.TempPathFactory,
                                       values: list[float]) -> None:
    rows = [{"t": float(i), "cycle": float(i), "x": v} for i, v in enumerate(values)]
    run = read_stream(_stream(tmp_path_factory.mktemp("f"), rows * 2 if len(rows) == 1 else rows,
                              []))
    got = run.series.column("x").tolist()
    values = values * 2 if len(values) == 1 else values
    assert len(got) == len(values)
    for a, b in zip(got, values, strict=True):
        assert (math.isnan(a) and math.isnan(b)) or a == b


def test_a_torn_last_line_is_skipped_and_counted(tmp_path: Path) -> None:
    directory = _stream(tmp_path / "run", [_row(c, 1.0) for c in range(10)], [])
    file = directory / STREAM_FILE
    text = file.read_text(encoding="utf-8")
    file.write_text(text + '{"kind":"row","v":[0.5,10', encoding="utf-8")  # cut mid-line
    run = read_stream(file)
    assert run.skipped == 1 and len(run.series) == 10
    report = report_of(directory)
    assert "1 unreadable line(s) skipped" in " ".join(report.record.notes)


def test_a_file_that_is_no_stream_is_refused_naming_it(tmp_path: Path) -> None:
    file = tmp_path / STREAM_FILE
    file.write_text('{"kind":"row","v":[1]}\n', encoding="utf-8")
    with pytest.raises(StreamError, match=r"record\.stream\.jsonl: expected a record stream"):
        read_stream(file)
    (tmp_path / "empty").mkdir()
    with pytest.raises(StreamError, match="it has neither"):
        report_of(tmp_path / "empty")


def _fig8_rows(n: int) -> list[dict[str, float]]:
    """A force that ramps to 400 N and holds: above fig8_paper's plateau limit (352 N)."""
    return [_row(c, min(400.0, 4.0 * c)) for c in range(n)]


FIG8_EVENTS = [Event("control_start", 0.0, 0), Event("capture", 3.0, 60),
               Event("seated", 57.0, 1140), Event("latch", 57.0, 1140)]


def test_a_killed_run_is_aborted_its_cut_windows_cut_and_the_rest_judged(
        tmp_path: Path) -> None:
    directory = _stream(tmp_path / "run", _fig8_rows(1400), FIG8_EVENTS)  # to t = 69.95 s
    record = report_of(directory).record
    assert record.verdict == "ABORTED" and record.timing.bench_s == pytest.approx(69.95)
    results = {m.name: m for m in record.measurements}
    outcome = results["controller_outcome"]
    assert outcome.verdict == "CUT" and outcome.value is None  # still running at the kill
    plateau = results["plateau_force"]  # window capture + 20 s .. seated − 2 s: before it
    assert plateau.verdict == "FAIL" and plateau.value == pytest.approx(400.0)
    for name in ("peak_force", "post_seat_swing", "no_lift_off"):  # windows to the end
        assert results[name].verdict == "CUT", name
        assert "cut by the bench's death at t = 69.95 s" in results[name].note
    assert "rebuilt from record.stream.jsonl" in record.notes[-1]
    assert record.notes[:2] == ["mode lockstep", "timeline action x: boom"]


def test_a_controller_that_ended_before_the_kill_is_judged(tmp_path: Path) -> None:
    events = [*FIG8_EVENTS, Event("controller_exit", 60.0, 1200, "exit code 4")]
    directory = _stream(tmp_path / "run", _fig8_rows(1300), events, exit_code=4)
    record = report_of(directory).record
    outcome = record.measurements[0]
    assert record.controller.exit_code == 4 and outcome.value == 4.0
    assert outcome.verdict == "FAIL" and "exit 4 instead of 0" in outcome.note
    assert record.verdict == "ABORTED"


def test_a_finished_run_is_reported_from_its_record(tmp_path: Path) -> None:
    directory = _stream(tmp_path / "run", _fig8_rows(10), [], exit_code=0,
                        end={"verdict": "PASS", "bench_s": 0.45, "wall_s": 1.0})
    with pytest.raises(StreamError, match=r"record\.json"):
        report_of(directory)  # the end line says record.json is final: it must be there
    writer = RecordWriter(directory)
    series = Series()
    for row in _fig8_rows(12):  # not what the stream holds: the record is what is read
        series.append(row)
    record = RunRecord(scenario=_header()["scenario"], verdict="PASS",
                       series_path=writer.write_series(series))
    writer.write(record)
    report = report_of(directory)
    assert not report.rebuilt and report.record.verdict == "PASS"
    assert len(report.series) == 12 and len(report.specs) == 5


def test_hil_report_of_nothing_is_exit_2(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "hil.cli", "report", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.startswith("hil report: error: ")
