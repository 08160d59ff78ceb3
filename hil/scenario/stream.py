"""The record stream, ``record.stream.jsonl``: a run's record as it happened, one JSON
object a line, appended while the bench runs (hil/bench/record_stream.py writes it).

Lines, each with its ``kind``:

* ``header`` (first): ``format``, ``scenario`` (the complete mapping, as in record.json),
  ``seeds``, ``versions``, ``started``, ``log_suffix`` (the bus logs' format), and the
  names of the controller's ``cycle_log`` and ``controller_stderr`` in the directory;
* ``note``: ``text``, a note of the record (mode, queue depth);
* ``clock`` (once the control phase has started): ``control_start_s``, the bench-clock
  time of t = 0, ``period_s``, ``load_window_s``, the buses' ``bitrates`` and
  ``log_starts`` (per bus, the bench time of its log's first frame: python-can's writers
  stamp frames relative to it): what the ``load_<bus>`` columns are computed from;
* ``columns``: ``names``, the series' columns, before the first row;
* ``row``: ``v``, one row's values in that order (one row a host SYNC of the control phase);
* ``event``: ``name``, ``t``, ``cycle``, ``detail`` (faults are the events called ``fault``);
* ``error``: ``text``, an error of the bench (a timeline action that raised, ...);
* ``controller``: ``argv``, ``exit_code``, ``stopped_by_bench``: the controller's exit,
  written when the bench sees it end on its own, and again when the run ends;
* ``mark``: ``wall_s`` since the stream opened and ``rows`` so far, one a batch (every
  0.25 s of wall time): the bench was alive then;
* ``end``: ``verdict``, ``bench_s``, ``wall_s``: the run finished and record.json and
  series.csv are final.

Numbers are strict JSON; non-finite floats are the strings ``nan``, ``inf``, ``-inf`` (as in
record.json). A line that does not read as a JSON object (the last one, torn by a kill of
the writer) is skipped and counted, never fatal.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .events import Event
from .series import Series

__all__ = ["STREAM_FILE", "STREAM_FORMAT", "StreamError", "StreamedRun", "read_stream"]

STREAM_FILE = "record.stream.jsonl"
STREAM_FORMAT = 1
HEADER, NOTE, COLUMNS, ROW, EVENT = "header", "note", "columns", "row", "event"
ERROR, CONTROLLER, MARK, END = "error", "controller", "mark", "end"
CLOCK = "clock"


class StreamError(ValueError):
    """The file is not a record stream (the message names it)."""


@dataclass
class StreamedRun:
    """What a stream holds; ``skipped``: lines that could not be read."""

    header: dict[str, Any]
    series: Series
    events: list[Event] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    controller: dict[str, Any] | None = None
    clock: dict[str, Any] | None = None
    end: dict[str, Any] | None = None
    wall_s: float | None = None
    skipped: int = 0

    @property
    def finished(self) -> bool:
        """The run ended and wrote its final record.json."""
        return self.end is not None

    @property
    def last_t(self) -> float | None:
        """Bench time of the last row (s), None without rows."""
        return float(self.series.t[-1]) if len(self.series) else None


def read_stream(path: str | os.PathLike[str]) -> StreamedRun:
    """Read a stream (or the run directory holding one); StreamError if it is none."""
    file = Path(path)
    if file.is_dir():
        file = file / STREAM_FILE
    try:
        text = file.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise StreamError(f"{file}: cannot read the record stream: {exc.strerror or exc}"
                          ) from None
    items, skipped = _objects(text)
    if not items or items[0].get("kind") != HEADER:
        raise StreamError(f"{file}: expected a record stream (its first line the header), "
                          f"got {'nothing' if not items else repr(items[0].get('kind'))}")
    header = items[0]
    if header.get("format") != STREAM_FORMAT or not isinstance(header.get("scenario"),
                                                                Mapping):
        raise StreamError(f"{file}: header: expected format {STREAM_FORMAT} with a scenario "
                          f"mapping, got format {header.get('format')!r}")
    run = StreamedRun(header=dict(header), series=Series(), skipped=skipped)
    names: list[str] = []
    values: list[list[float]] = []
    for item in items[1:]:
        kind = item.get("kind")
        try:
            if kind == ROW:
                row = item["v"]
                if len(row) != len(names):
                    raise ValueError("row length")
                values.append([float(v) for v in row])
            elif kind == COLUMNS and not names:
                names = [str(n) for n in item["names"]]
            elif kind == EVENT:
                run.events.append(Event.from_dict(item))
            elif kind == NOTE:
                run.notes.append(str(item["text"]))
            elif kind == ERROR:
                run.errors.append(str(item["text"]))
            elif kind == CONTROLLER:
                run.controller = dict(item)
            elif kind == CLOCK:
                run.clock = {"control_start_s": float(item["control_start_s"]),
                             "period_s": float(item["period_s"]),
                             "load_window_s": float(item["load_window_s"]),
                             "bitrates": {str(k): int(v)
                                          for k, v in item["bitrates"].items()},
                             "log_starts": {str(k): None if v is None else float(v)
                                            for k, v in item["log_starts"].items()}}
            elif kind == MARK:
                run.wall_s = float(item["wall_s"])
            elif kind == END:
                run.end = dict(item)
        except (KeyError, TypeError, ValueError):
            run.skipped += 1
    if names and values:
        columns: dict[str, Any] = {name: [row[i] for row in values]
                                   for i, name in enumerate(names)}
        try:
            columns["cycle"] = [int(c) for c in columns["cycle"]]
            run.series = Series.from_arrays(columns)
        except (KeyError, ValueError) as exc:
            raise StreamError(f"{file}: the rows: {exc}") from None
    return run


def _objects(text: str) -> tuple[list[dict[str, Any]], int]:
    """The JSON objects of the lines, and how many lines were not one."""
    items: list[dict[str, Any]] = []
    skipped = 0
    for line in text.splitlines():
        if not line.strip():
            continue
        try:
            item = json.loads(line)
        except ValueError:
            skipped += 1
            continue
        if isinstance(item, dict):
            items.append(item)
        else:
            skipped += 1
    return items, skipped
