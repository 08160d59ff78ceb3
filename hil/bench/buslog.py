"""Every frame of a bus into a python-can log file, written off the loop thread.

The hub tap only queues the frame (bench-time stamped by the hub); a writer thread hands
it to `can.Logger` (format by suffix: .blf by default, .asc, .log, .csv, .trc, ...). In
lockstep the writer runs while the bench waits for the controller, so logging costs the
cycle nothing. `close` drains the queue and stops the logger: the file is complete after a
failure or Ctrl-C as long as `close` runs (the bench calls it in a `finally`).
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import can

from hil.canopen.busload import frame_bits
from hil.canopen.hub import Direction, FrameHub

_STOP = object()


class BusLog:
    """One bus's log: `attach` to its hub, `close` when the run ends. It also keeps each
    frame's exact bit count (stuff bits included, hil/canopen/busload.py) with its bench
    time, from which the bench derives the bus load of every cycle."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.frames = 0
        self.bits: list[tuple[float, int]] = []  # (bench time s, exact frame bits)
        self._logger = can.Logger(str(path))
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._write, name=f"buslog-{path.name}",
                                        daemon=True)
        self._thread.start()
        self._hub: FrameHub | None = None
        self.error: BaseException | None = None

    def attach(self, hub: FrameHub) -> None:
        self._hub = hub
        hub.add_tap(self._tap)

    def _tap(self, msg: can.Message, _direction: Direction) -> None:
        self._queue.put(msg)

    def _write(self) -> None:
        get, logger = self._queue.get, self._logger
        while True:
            msg = get()
            if msg is _STOP:
                return
            try:
                logger.on_message_received(msg)  # type: ignore[arg-type]
                self.frames += 1
                self.bits.append((msg.timestamp, frame_bits(msg)))  # type: ignore[attr-defined]
            except Exception as exc:  # a full disk: keep the first error, stop writing
                self.error = exc
                return

    def load_per_cycle(self, starts: list[float], period: float, bitrate: int) -> list[float]:
        """Bus load in % of `bitrate` over [start, start + period) for each start (s)."""
        import bisect

        times = [t for t, _ in self.bits]
        cumulative = [0]
        for _, b in self.bits:
            cumulative.append(cumulative[-1] + b)
        out = []
        for start in starts:
            i = bisect.bisect_left(times, start - 1e-9)
            j = bisect.bisect_left(times, start + period - 1e-9)
            out.append(100.0 * (cumulative[j] - cumulative[i]) / (period * bitrate))
        return out

    def close(self) -> None:
        if self._hub is not None:
            self._hub.remove_tap(self._tap)
            self._hub = None
        self._queue.put(_STOP)
        self._thread.join(30.0)
        self._logger.stop()
