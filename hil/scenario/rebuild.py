"""A run's report from its directory: the record a killed run never wrote, rebuilt from its
stream (``hil report RUN_DIR``, hil/commands/report.py).

A stream with its end line belongs to a run that finished: its record.json and series.csv
are final and are taken as they are. Without one (the bench was killed: SIGKILL, the
machine's OOM killer, a lost container) the record is rebuilt from what the stream holds:
verdict ABORTED, ``timing.bench_s`` the last row's bench time, the events, notes and errors
streamed, the ``load_<bus>`` columns computed from the bus logs (complete after any kill:
hil/bench/buslog.py), the controller's outcome and the measurements judged as run_scenario
judges them
(controller_outcome.judge_run) on the series that is there. Then every window the kill cut,
or that could not be placed (an anchor event that had not come yet), is CUT
(``cut by the bench's death at t = …``), and so is the controller's outcome when the bench
died before the controller ended (`bench_killed`: it cannot be known). Measurements wholly
before the kill keep their verdicts: a FAIL there is a real one.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ._check import FieldError
from .controller_outcome import (
    Expectation,
    bench_killed,
    cut_windows,
    judge_run,
    seen_outcome,
)
from .events import EventLog
from .measurements import MeasurementSpec, evaluate_all
from .record import RECORD_FILE, SERIES_FILE, ControllerInfo, RunRecord, Timing, load_record
from .series import Series
from .stream import STREAM_FILE, StreamedRun, StreamError, read_stream

__all__ = ["RunReport", "report_of", "with_bus_loads"]

STDERR_LINES = 40  # the controller's stderr lines a record keeps (as the bench does)


@dataclass
class RunReport:
    """A run's record, its series and its measurement specs; ``rebuilt``: from the stream
    (the run did not finish), else the record.json the run wrote."""

    record: RunRecord
    series: Series
    specs: tuple[MeasurementSpec, ...]
    rebuilt: bool


def report_of(directory: str | os.PathLike[str]) -> RunReport:
    """The report of the run in ``directory``; StreamError (naming the file) if it holds no
    readable run."""
    where = Path(directory)
    if not where.is_dir():
        raise StreamError(f"{where}: expected a run directory (hil run -o DIR)")
    stream_file, record_file = where / STREAM_FILE, where / RECORD_FILE
    if stream_file.is_file():
        run = read_stream(stream_file)
        if not run.finished:
            return _rebuilt(run, where)
    elif not record_file.is_file():
        raise StreamError(f"{where}: expected a run directory, with {STREAM_FILE} or "
                          f"{RECORD_FILE}; it has neither")
    return _finished(where)


def _finished(where: Path) -> RunReport:
    """A run that finished: record.json and series.csv as it wrote them."""
    try:
        record = load_record(where)
        series_file = record.path(record.series_path)
        series = (Series.from_csv(series_file) if series_file is not None
                  and series_file.is_file() else Series())
        specs = _specs(record.scenario, where / RECORD_FILE)
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise StreamError(f"{where / RECORD_FILE}: {exc}") from None
    return RunReport(record, series, specs, rebuilt=False)


def _specs(scenario: Mapping[str, Any], file: Path) -> tuple[MeasurementSpec, ...]:
    items = scenario.get("measurements") or []
    try:
        return tuple(MeasurementSpec.from_mapping(m, f"scenario.measurements[{i}]")
                     for i, m in enumerate(items))
    except FieldError as exc:
        raise StreamError(f"{file}: {exc}") from None


def _rebuilt(run: StreamedRun, where: Path) -> RunReport:
    """The record of a run that did not finish (module docstring)."""
    file = where / STREAM_FILE
    header = run.header
    scenario = dict(header["scenario"])
    specs = _specs(scenario, file)
    try:
        expect = Expectation.from_mapping(scenario.get("expect"), "scenario.expect")
    except FieldError as exc:
        raise StreamError(f"{file}: {exc}") from None
    bus_logs = _bus_logs(where, str(header.get("log_suffix", ".blf")))
    series, load_notes = with_bus_loads(run.series, where, bus_logs, run.clock)
    events = EventLog(run.events)
    last_t = run.last_t
    cycle_log = where / str(header.get("cycle_log", ""))
    ctl = run.controller or {}
    exit_code = ctl.get("exit_code")
    seen = seen_outcome(exit_code, stopped_by_bench=bool(ctl.get("stopped_by_bench")),
                        events=events, end_t=last_t,
                        cycle_log=cycle_log if cycle_log.is_file() else None)
    if run.controller is not None and exit_code is not None:
        outcome, *measured = judge_run(expect, specs, series, events, seen)
    else:
        outcome = bench_killed(expect, seen, last_t)
        measured = evaluate_all(specs, series, events)
    measured = cut_windows(specs, measured, 0.0 if last_t is None else last_t,
                           cause="the bench's death")
    at = "no row" if last_t is None else f"its last row at t = {last_t:g} s (bench time)"
    notes = [*run.notes, *run.errors, *load_notes,
             f"rebuilt from {STREAM_FILE} (hil report): the run did not finish; {at}"
             + ("" if run.wall_s is None else
                f", last written {run.wall_s:.1f} s of wall time after the start")]
    if run.skipped:
        notes.append(f"{STREAM_FILE}: {run.skipped} unreadable line(s) skipped "
                     "(a line torn by the kill)")
    record = RunRecord(
        scenario=scenario,
        verdict="ABORTED",
        measurements=[outcome, *measured],
        events=list(run.events),
        series_path=SERIES_FILE if len(series) else None,
        bus_logs=bus_logs,
        seeds={str(k): int(v) for k, v in (header.get("seeds") or {}).items()},
        versions={str(k): str(v) for k, v in (header.get("versions") or {}).items()},
        controller=ControllerInfo(list(ctl.get("argv") or []), exit_code,
                                  _tail(where / str(header.get("controller_stderr", ""))),
                                  seen.to_dict()),
        timing=Timing(wall_s=run.wall_s, bench_s=last_t),
        notes=notes,
        started=str(header.get("started", "")),
        location=where,
    )
    return RunReport(record, series, specs, rebuilt=True)


def with_bus_loads(series: Series, where: Path, bus_logs: Mapping[str, str],
                   clock: Mapping[str, Any] | None) -> tuple[Series, list[str]]:
    """``series`` with its ``load_<bus>`` columns computed from the bus logs as the bench
    computes them when it closes (runner.Bench._add_bus_load: the frames of the window
    that ends at the row's cycle end), and notes on the logs that could not be read."""
    if clock is None or not len(series):
        return series, []
    from hil.canopen.busload import load_per_window

    period, window = clock["period_s"], clock["load_window_s"]
    starts = [clock["control_start_s"] + t + period - window for t in series.t.tolist()]
    columns: dict[str, Any] = {name: series.column(name) for name in series.names}
    notes = []
    for bus, bitrate in clock["bitrates"].items():  # the bench's order of the buses
        name, start = bus_logs.get(bus), clock["log_starts"].get(bus)
        if name is None:
            notes.append(f"no bus log of {bus}: no load_{bus} column")
            continue
        if start is None:
            notes.append(f"{name}: no load_{bus} column (the stream has no start for it)")
            continue
        try:
            times, bits = _frames(where / name, start)
        except Exception as exc:  # a log the kill left unreadable: the rest still counts
            notes.append(f"{name}: no load_{bus} column: {type(exc).__name__}: {exc}")
            continue
        columns[f"load_{bus}"] = load_per_window(times, bits, starts, window, bitrate)
    return Series.from_arrays(columns), notes


def _frames(path: Path, start: float) -> tuple[list[float], list[int]]:
    """A bus log's frames: bench times (s) and the bits each counts (as the writer counts).

    python-can's writers stamp frames relative to the log's first (a .blf stores no start
    time before 1990, and the bench clock starts at 0), so the first frame read is put at
    ``start``, its bench time; then each stamp is rounded to the µs, the bench clock's unit
    (stamps are µs / 1e6; a .blf keeps ns, truncated), so a frame at a window's edge stays
    on its side of it.
    """
    import can

    from hil.canopen.busload import logged_frame_bits

    times: list[float] = []
    bits: list[int] = []
    offset: float | None = None
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            if offset is None:
                offset = start - msg.timestamp
            times.append(round(msg.timestamp + offset, 6))
            bits.append(logged_frame_bits(msg.arbitration_id, msg.is_extended_id,
                                          msg.is_remote_frame, msg.is_fd, msg.is_error_frame,
                                          msg.dlc, bytes(msg.data)))
    return times, bits


def _bus_logs(where: Path, suffix: str) -> dict[str, str]:
    """The bus logs the bench left (``bus_<name><suffix>``), by bus name."""
    return {path.name[len("bus_"):-len(suffix)]: path.name
            for path in sorted(where.glob(f"bus_*{suffix}"))}


def _tail(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-STDERR_LINES:])
