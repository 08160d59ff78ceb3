"""Every frame of a bus into a python-can log file, written by another process.

The hub tap (loop thread) only appends a compact tuple of the frame's fields to a list
(bench-time stamped by the hub; the fields the python-can writers read, so nothing is
pickled per frame). A small flusher thread ships the list every `FLUSH_PERIOD_S` of wall
time to the writer process shared by all open logs (hil/bench/buslog_writer.py), which
hands each frame to `can.Logger` (format by suffix: .blf by default, .asc, .log, .csv,
.trc, ...) and counts its bits: in lockstep a writer thread's Python work competed for
the GIL with the loop and cost ~1 ms of a 5.8 ms cycle.

A trial `can.Logger(path)` in `__init__` raises python-can's error for a bad path (as a
BusLogError naming the file) at once; the writer process then opens the file for good,
and the bench does not wait for the writer's start.

The file is written as it goes (frames reach the writer within a flush period) and is
complete after `close`, after a failure or Ctrl-C (the bench calls `close` in a
`finally`), and even when the bench process is killed: the writer reads EOF and stops
every open logger. Frames tapped in the last flush period before a SIGKILL are lost.
"""

from __future__ import annotations

import atexit
import threading
import weakref
from pathlib import Path
from typing import Any

import can

from hil.bench import buslog_writer
from hil.bench.buslog_writer import BusLogError
from hil.canopen.busload import load_per_window
from hil.canopen.hub import Direction, FrameHub

__all__ = ["FLUSH_PERIOD_S", "BusLog", "BusLogError"]

FLUSH_PERIOD_S = 0.15  # s of wall time between two batches to the writer process
FLUSH_JOIN_S = 30.0  # s for the flusher to finish a batch at close (bounded by the pipe)

_open_logs: weakref.WeakSet[BusLog] = weakref.WeakSet()


class BusLog:
    """One bus's log: `attach` to its hub, `close` when the run ends. It also keeps each
    frame's exact bit count (stuff bits included, hil/canopen/busload.py) with its bench
    time, from which the bench derives the bus load of every cycle. `frames`, `bits` and
    `error` are filled by `close` (the writer process counts)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.frames = 0
        self.bits: list[tuple[float, int]] = []  # (bench time s, exact frame bits)
        self.error: BaseException | None = None
        # Bench time of the first frame shipped: python-can's writers stamp a log's frames
        # relative to its first (a .blf keeps no start before 1990), so a reader of the file
        # needs it to put them back on the bench clock (hil/scenario/rebuild.py).
        self.first_time: float | None = None
        self._hub: FrameHub | None = None
        self._pending: list[tuple[Any, ...]] = []
        self._append = self._pending.append
        self._flush_lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        try:  # the errors python-can gives (bad directory, unknown suffix), here and now
            can.Logger(str(path)).stop()
            self._writer = buslog_writer.acquire()
        except Exception as exc:
            raise BusLogError(f"cannot write the bus log {path}: {exc}") from exc
        try:
            self._id = self._writer.open(path)
        except BaseException:
            buslog_writer.release(self._writer)
            raise
        self._thread = threading.Thread(target=self._flush_loop, name=f"buslog-{path.name}",
                                        daemon=True)
        self._thread.start()
        _open_logs.add(self)

    @property
    def writer_pid(self) -> int:
        """The writer process's pid (shared by the bench's logs)."""
        return self._writer.pid

    def attach(self, hub: FrameHub) -> None:
        self._hub = hub
        hub.add_tap(self._tap)

    def _tap(self, msg: can.Message, _direction: Direction) -> None:
        self._append((msg.timestamp, msg.arbitration_id, msg.is_extended_id,
                      msg.is_remote_frame, msg.is_error_frame, msg.is_rx, msg.channel,
                      msg.dlc, bytes(msg.data), msg.is_fd, msg.bitrate_switch,
                      msg.error_state_indicator))

    def _flush_loop(self) -> None:
        while not self._stop.wait(FLUSH_PERIOD_S):
            self._flush()

    def _flush(self) -> None:
        """Ship what the tap queued. Slice and delete are single operations under the GIL,
        so a frame the tap appends meanwhile stays for the next batch."""
        with self._flush_lock:
            pending = self._pending
            n = len(pending)
            if not n:
                return
            batch = pending[:n]
            del pending[:n]
            if self.first_time is None:
                self.first_time = batch[0][0]
            if self.error is not None and isinstance(self.error, BusLogError):
                return  # the writer is gone: nothing more can be written
            try:
                self._writer.send_frames(self._id, batch, self.path)
            except BusLogError as exc:
                self.error = exc

    def load_per_cycle(self, starts: list[float], period: float, bitrate: int) -> list[float]:
        """Bus load in % of `bitrate` over [start, start + period) for each start (s)."""
        return load_per_window([t for t, _ in self.bits], [b for _, b in self.bits], starts,
                               period, bitrate)

    def close(self) -> None:
        """Detach, ship the last frames, stop the file; then `frames`, `bits` and `error`
        are the writer's. Raises what the logger's stop raised (as python-can would)."""
        if self._closed:
            return
        self._closed = True
        _open_logs.discard(self)
        if self._hub is not None:
            self._hub.remove_tap(self._tap)
            self._hub = None
        self._stop.set()
        self._thread.join(FLUSH_JOIN_S)
        self._flush()
        stop_error = None
        try:
            if not isinstance(self.error, BusLogError):
                frames, bits, error, stop_error = self._writer.close_log(self._id, self.path)
                self.frames, self.bits = frames, bits
                self.error = error
        except BusLogError as exc:
            self.error = exc
        finally:
            buslog_writer.release(self._writer)
        if stop_error is not None:
            raise stop_error


@atexit.register
def _flush_at_exit() -> None:
    """Frames still queued in an unclosed log reach the writer before it gets EOF (this
    handler runs before buslog_writer's, registered earlier)."""
    for log in list(_open_logs):
        log._flush()
