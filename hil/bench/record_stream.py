"""The run's record as it happens: ``record.stream.jsonl``, appended while the bench runs.

A SIGKILL of the bench (or of its whole process group) leaves record.json as its start
stub and no series.csv; the stream is what survives: a header (the scenario, seeds,
versions), the notes, the series rows, the events (faults included), the bench's errors,
the controller's exit and, for a run that finished, an end line. ``hil report RUN_DIR``
rebuilds the record, the series and the plot from it (hil/scenario/stream.py reads it,
hil/scenario/rebuild.py judges it).

Cost on the lockstep loop, which runs ~1000 rows a wall second: none per row. The bench
appends its rows to ``BenchResult.rows`` as before; a flusher thread here takes what is
new every `FLUSH_PERIOD_S` of wall time (list slices, one GIL-atomic operation each),
turns each row into its values in the first row's column order and ships the batch,
pickled, to the bus-log writer process (hil/bench/buslog_writer.py), which encodes the
JSON lines and writes them off the bench process's GIL: ~6 µs of bench CPU a row, 0.5 %
of the bench process's CPU (scripts/record_stream_cost.py), where JSON encoding in-process
would take ~27 µs (1.5 % of a 1.85 ms cycle).

Why it survives: the writer process is in its own process group and reads the pipe to
its end after the bench dies, so every batch shipped before a kill reaches the file; the
file is written with a plain ``write`` + ``flush`` per batch, which puts it in the kernel's
page cache, and that outlives any process. So a kill loses at most the last flush period
(0.25 s of wall time, well inside the 1 s the record promises; the margin is for a busy
machine delaying the flusher). No fsync while running: it guards against power loss or a
kernel crash only, not a killed process, and would put the disk's latency into every
flush; the file is fsynced once when it is closed, like record.json.

The columns are the first row's (every row has the same ones: runner.SIGNALS and the F/T
reading). The ``load_<bus>`` columns are computed from the bus logs when the bench closes;
the stream has what they are computed from (the ``clock`` line: the control start on the
bus logs' clock, the window, the bitrates), and a rebuild computes them from the logs.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hil.bench import buslog_writer
from hil.bench.buslog_writer import BusLogError
from hil.bench.runner import LOAD_WINDOW_CYCLES
from hil.scenario.stream import (
    CLOCK,
    COLUMNS,
    CONTROLLER,
    END,
    ERROR,
    EVENT,
    HEADER,
    MARK,
    NOTE,
    ROW,
    STREAM_FORMAT,
)

__all__ = ["FLUSH_PERIOD_S", "RecordStream"]

FLUSH_PERIOD_S = 0.25  # s of wall time between two batches to the writer process
JOIN_S = 30.0  # s for the flusher thread to finish its batch at close


class RecordStream:
    """One run's stream: `follow` the bench, `note`/`add` what the session knows, `close`.

    Thread safe. A writer that fails is reported in `error` (the run goes on: the stream
    is a safety net, record.json and series.csv are still written at the end).
    """

    def __init__(self, path: Path, header: Mapping[str, Any]) -> None:
        self.path = path
        self.error: str | None = None
        self._lock = threading.Lock()
        self._queue: list[dict[str, Any]] = [
            {"kind": HEADER, "format": STREAM_FORMAT, **header}]
        self._bench: Any = None
        self._rows = self._events = self._errors = 0
        self._columns: tuple[str, ...] | None = None
        self._exit_sent = False
        self._clock_sent = False
        self._t0 = time.perf_counter()
        self._closed = False
        self._writer = buslog_writer.acquire()
        try:
            self._id = self._writer.open_lines(path)
        except BaseException:
            buslog_writer.release(self._writer)
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="record-stream", daemon=True)
        self._thread.start()
        self.flush()

    def follow(self, bench: Any) -> None:
        """Stream `bench.result`'s rows, events and errors, and the controller's exit."""
        with self._lock:
            self._bench = bench

    def note(self, text: str) -> None:
        """A note of the record (the mode, the queue depth)."""
        self.add({"kind": NOTE, "text": text})

    def add(self, item: Mapping[str, Any]) -> None:
        """An item to ship with the next batch."""
        with self._lock:
            self._queue.append(dict(item))

    def controller(self, argv: list[str], exit_code: int | None,
                   stopped_by_bench: bool) -> None:
        """The controller's exit as the bench saw it when the run ended."""
        self.add({"kind": CONTROLLER, "argv": list(argv), "exit_code": exit_code,
                  "stopped_by_bench": stopped_by_bench})
        with self._lock:
            self._exit_sent = True

    # -- shipping --------------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.wait(FLUSH_PERIOD_S):
            self.flush()

    def flush(self) -> None:
        """Ship what is new (any thread; the flusher calls it every FLUSH_PERIOD_S)."""
        with self._lock:
            items, self._queue = self._queue, []
            items += self._collect()
            if self.error is not None or self._closed:
                return
            if not items or items[-1]["kind"] != END:  # the end line is the last
                items.append({"kind": MARK, "rows": self._rows,
                              "wall_s": round(time.perf_counter() - self._t0, 3)})
            try:
                self._writer.send_lines(self._id, items, self.path)
            except BusLogError as exc:
                self.error = str(exc)

    def _collect(self) -> list[dict[str, Any]]:
        """The bench's rows, events and errors since the last batch (under the lock)."""
        bench = self._bench
        if bench is None:
            return []
        result = bench.result
        out: list[dict[str, Any]] = []
        if not self._clock_sent and getattr(bench, "control_start_s", None) is not None:
            out.append(self._clock_item(bench))
        rows = result.rows[self._rows:]
        if rows:
            if self._columns is None:
                self._columns = tuple(rows[0])
                out.append({"kind": COLUMNS, "names": list(self._columns)})
            nan = float("nan")
            columns = self._columns
            out += [{"kind": ROW, "v": [row.get(name, nan) for name in columns]}
                    for row in rows]
            self._rows += len(rows)
        events = result.events[self._events:]
        self._events += len(events)
        for event in events:
            out.append({"kind": EVENT, **event.to_dict()})
            if event.name == "controller_exit" and not self._exit_sent:
                out.append(self._exit_item(bench))
        errors = result.errors[self._errors:]
        self._errors += len(errors)
        out += [{"kind": ERROR, "text": text} for text in errors]
        return out

    def _clock_item(self, bench: Any) -> dict[str, Any]:
        """What the bus load of a row is computed from (runner.Bench._add_bus_load)."""
        self._clock_sent = True
        return {"kind": CLOCK, "control_start_s": bench.control_start_s,
                "period_s": bench.period_s,
                "load_window_s": LOAD_WINDOW_CYCLES * bench.period_s,
                "bitrates": dict(bench.arm.bitrates), "log_starts": bench.bus_log_starts}

    def _exit_item(self, bench: Any) -> dict[str, Any]:
        """The controller ended on its own during the run (the bench's controller_exit)."""
        self._exit_sent = True
        process = getattr(bench, "controller", None)
        return {"kind": CONTROLLER, "argv": list(bench.result.controller_argv),
                "exit_code": None if process is None else process.returncode,
                "stopped_by_bench": False}

    # -- the end ---------------------------------------------------------------------------

    def close(self, end: Mapping[str, Any] | None = None) -> str | None:
        """Ship the rest (and the end line, for a run whose record.json is final), close
        the file; the error, if the stream could not be written."""
        if self._closed:
            return self.error
        self._stop.set()
        self._thread.join(JOIN_S)
        if end is not None:
            self.add({"kind": END, **end})
        self.flush()
        with self._lock:
            self._closed = True
        try:
            if self.error is None:
                error = self._writer.close_lines(self._id, self.path)
                if error is not None:
                    self.error = f"{self.path.name}: {error}"
        except BusLogError as exc:
            self.error = str(exc)
        finally:
            buslog_writer.release(self._writer)
        return self.error
