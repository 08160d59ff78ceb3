"""The run record: complete, atomic, reloadable and deterministic."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import pytest

from hil.scenario.events import Event, EventLog
from hil.scenario.measurements import MeasurementResult
from hil.scenario.record import (
    ControllerInfo,
    RecordWriter,
    RunRecord,
    Timing,
    collect_versions,
    comparable,
    load_record,
)
from hil.scenario.series import Series
from hil.scenario.spec import load_scenario


def make_record(wall_s: float = 1.25, started: str = "2025-01-01T00:00:00.000+00:00") -> RunRecord:
    log = EventLog()
    log.record("capture", 1.0, 20)
    log.record("fault", 30.0, 600, "drive_fault joint 3")
    return RunRecord(
        scenario=load_scenario("example").to_mapping(),
        verdict="FAIL",
        measurements=[
            MeasurementResult("peak_force", 342.125, "N", None, 340.0, "FAIL",
                              "342.125 N above high 340", (1.0, 51.0)),
            MeasurementResult("settle", None, "s", None, 30.0, "FAIL", "never settled", None),
            MeasurementResult("odd", math.nan, "", None, None, "PASS", "", (0.0, 1.0)),
        ],
        events=log,
        series_path="series.csv",
        bus_logs={"host": "host.blf"},
        seeds={"bench": 0},
        controller=ControllerInfo(["sra-controller", "run"], 0, "bye\n"),
        timing=Timing(wall_s=wall_s, bench_s=130.0, realtime_factor=130.0 / wall_s,
                      lockstep_timeouts=0),
        notes=["one note"],
        started=started,
        finished="2025-01-01T00:00:01.250+00:00",
    )


def test_write_then_load_gives_the_same_record(tmp_path: Path) -> None:
    record = make_record()
    writer = RecordWriter(tmp_path / "run")
    path = writer.write(record)
    assert path == tmp_path / "run" / "record.json"
    assert record.location == tmp_path / "run"
    back = load_record(tmp_path / "run")
    assert back.to_dict() == record.to_dict()  # (NaN != NaN: compare the stored form)
    assert back.scenario == record.scenario and back.timing == record.timing
    assert back.events == list(record.events)
    assert back.measurements[1].value is None
    assert math.isnan(back.measurements[2].value)  # type: ignore[arg-type]
    assert back.path("series.csv") == tmp_path / "run" / "series.csv"
    # strict JSON: no NaN tokens
    json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))


def test_writing_again_replaces_atomically_and_leaves_no_temp_files(tmp_path: Path) -> None:
    writer = RecordWriter(tmp_path)
    partial = RunRecord(scenario={"name": "example"})
    assert partial.verdict == "ABORTED"  # what is left if the bench dies mid-run
    writer.write(partial)
    assert load_record(writer.record_path).verdict == "ABORTED"
    final = make_record()
    seen: list[str] = []

    def read_while_writing() -> None:
        for _ in range(200):
            seen.append(json.loads(writer.record_path.read_text())["verdict"])

    reader = threading.Thread(target=read_while_writing)
    reader.start()
    for _ in range(50):
        writer.write(final)
        writer.write(partial)
    reader.join()
    writer.write(final)
    assert set(seen) <= {"ABORTED", "FAIL"}  # never a half-written file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]
    assert load_record(tmp_path / "record.json").to_dict() == final.to_dict()


def test_equal_content_gives_equal_bytes_and_comparable_drops_the_wall_clock(
        tmp_path: Path) -> None:
    a = RecordWriter(tmp_path / "a")
    b = RecordWriter(tmp_path / "b")
    a.write(make_record())
    b.write(make_record())
    assert a.record_path.read_bytes() == b.record_path.read_bytes()
    other = make_record(wall_s=9.5, started="2030-06-01T12:00:00.000+00:00")
    other.versions = {"python": "3.99"}
    first, second = make_record().to_dict(), other.to_dict()
    assert first != second
    assert comparable(first) == comparable(second)
    assert "wall_s" in first["timing"]  # comparable copies, it does not edit
    assert comparable(first)["timing"] == {"bench_s": 130.0, "lockstep_timeouts": 0}
    changed = make_record()
    changed.measurements[0] = MeasurementResult("peak_force", 342.0, "N", None, 340.0,
                                                "FAIL")
    assert comparable(changed.to_dict()) != comparable(first)


def test_floats_are_kept_exactly(tmp_path: Path) -> None:
    record = make_record()
    record.measurements[0] = MeasurementResult("x", 0.1 + 0.2, "", None, None, "PASS")
    RecordWriter(tmp_path).write(record)
    assert load_record(tmp_path).measurements[0].value == 0.1 + 0.2


def test_series_is_written_next_to_the_record(tmp_path: Path) -> None:
    series = Series()
    for i in range(5):
        series.append({"t": i * 0.05, "cycle": i, "contact_fz": i / 3})
    writer = RecordWriter(tmp_path)
    assert writer.write_series(series) == "series.csv"
    back = Series.from_csv(tmp_path / "series.csv")
    assert back.column("contact_fz").tolist() == series.column("contact_fz").tolist()


def test_versions_and_verdicts() -> None:
    versions = collect_versions()
    assert {"python", "numpy", "python-can", "canopen", "sra-hil", "platform"} <= set(versions)
    with pytest.raises(ValueError, match="verdict"):
        RunRecord(scenario={}, verdict="MAYBE")
    assert RunRecord(scenario={}, events=[Event("end", 1.0, 20)]).events[0].name == "end"
    with pytest.raises(ValueError, match="format"):
        RunRecord.from_dict({"format": 99})
