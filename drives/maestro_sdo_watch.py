"""SDO time-outs of the Maestro's boot task, counted in bench time (issue 19).

Why: the boot task (drives/maestro_master.py) configures the drives with canopen's SDO
client in a worker thread, whose time-out is wall clock. The drives answer in the
emulation loop's thread, so a wall-clock time-out measures the *emulator's* lateness: a
loop stalled for more than the time-out (a busy PC, the loop catching up a burst) made the
Maestro report a healthy drive as "configuration failed" (link 0x2003:k = 5, EMCY 0xFF12),
a fault no host fault reset clears. Reproduced by stalling the loop for 0.8 s while the
drives were being configured: exactly the boot error of the issue.

The rule now: a drive has timed out when it has not answered within the time-out *of bench
time after the loop dispatched the request* — as a drive would see it. The loop-thread
side (:class:`SdoWatch`) watches the drive bus: a request (0x600 + id) arms a bench-clock
timer, the drive's answer (0x580 + id) cancels it, the timer firing sets the node's
``expired`` event. Hub subscribers see a frame before it goes out on the bus, so the
worker never receives an answer whose timer is still armed. The worker side
(:func:`wait_in_bench_time`) keeps waiting for the answer until that event is set.

A wall-clock cap (``cap_s``) stays as a backstop for a loop that no longer runs (or a
lockstep boot, where bench time stands still until the boot is over): then a silent drive
is reported after the cap instead of after the time-out.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING

import canopen
from canopen.sdo.exceptions import SdoCommunicationError

if TYPE_CHECKING:
    from hil.canopen.clock import BenchClock, Timer
    from hil.canopen.hub import FrameHub, Subscription

__all__ = ["WAIT_SLICE_S", "SdoWatch", "wait_in_bench_time"]

SDO_REQUEST_BASE = 0x600
SDO_RESPONSE_BASE = 0x580
#: How often the worker looks at the ``expired`` event while it waits (wall clock).
WAIT_SLICE_S = 0.02


class SdoWatch:
    """Bench-time SDO time-outs for the drives of one boot task (loop thread only)."""

    def __init__(self, hub: FrameHub, clock: BenchClock, timeout_s: float, owner: str) -> None:
        self._hub = hub
        self._clock = clock
        self._timeout_us = max(1, round(timeout_s * 1e6))
        self._owner = owner
        self._timers: dict[int, Timer] = {}
        self._subs: list[Subscription] = []
        self.expired: dict[int, threading.Event] = {}

    def watch(self, node_ids: Iterable[int]) -> dict[int, threading.Event]:
        """Start watching ``node_ids``; returns their ``expired`` events (for the worker)."""
        for node_id in node_ids:
            if node_id in self.expired:
                continue
            self.expired[node_id] = threading.Event()
            self._subs += [
                self._hub.subscribe(SDO_REQUEST_BASE + node_id,
                                    lambda _msg, n=node_id: self._request(n), self._owner),
                self._hub.subscribe(SDO_RESPONSE_BASE + node_id,
                                    lambda _msg, n=node_id: self._answer(n), self._owner),
            ]
        return dict(self.expired)

    def close(self) -> None:
        """Stop watching: handlers and timers go (the events stay as they are)."""
        for sub in self._subs:
            self._hub.unsubscribe(sub)
        self._subs = []
        for timer in self._timers.values():
            timer.cancel()
        self._timers = {}
        self.expired = {}

    def _request(self, node_id: int) -> None:
        timer = self._timers.get(node_id)
        if timer is None:
            event = self.expired[node_id]
            self._timers[node_id] = self._clock.call_later(
                self._timeout_us, event.set, name=f"{self._owner} SDO time-out {node_id}")
        else:
            self._clock.reschedule(timer, self._clock.now_us + self._timeout_us)

    def _answer(self, node_id: int) -> None:
        timer = self._timers.get(node_id)
        if timer is not None:
            timer.cancel()


def wait_in_bench_time(node: canopen.RemoteNode, expired: threading.Event,
                       cancel: threading.Event, cap_s: float) -> None:
    """Make ``node``'s SDO client wait for each answer until ``expired`` is set (the drive
    was silent for the time-out in bench time), the task is cancelled, or ``cap_s`` of
    wall time passed."""
    client = node.sdo
    read_slice = client.read_response  # canopen's: one wait of RESPONSE_TIMEOUT
    client.RESPONSE_TIMEOUT = WAIT_SLICE_S

    def read_response() -> bytes:
        cap = time.monotonic() + cap_s
        while True:
            try:
                return read_slice()
            except SdoCommunicationError:
                if expired.is_set() or cancel.is_set():
                    raise SdoCommunicationError("No SDO response received") from None
                if time.monotonic() >= cap:
                    raise SdoCommunicationError(
                        f"No SDO response received within {cap_s:g} s of wall time "
                        "(the emulation loop did not run)") from None

    client.read_response = read_response  # type: ignore[method-assign]
