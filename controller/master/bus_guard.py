"""The controller's bus, guarded: a bus that fails is a fact the run loop reads, not a crash.

python-can's contract: `recv` returns None on a time-out and raises only when the
interface can no longer deliver frames; `send` raises `CanError` for a frame it could not
send. In practice an interface raises what its transport raises (an OSError, or an
exception class of its own when the peer of a network bus goes away), in whichever thread
reads the bus: canopen's notifier thread during the boot, the run loop (bus_pump.py) in
the cyclic phase. `GuardedBus` wraps the python-can bus the configuration opened and keeps
the rest of the controller from having to know any of that, without naming a transport:

* the first exception from `recv` marks the bus *lost* (`lost` says how, `lost_event` is
  set); from then on `recv` behaves as a silent bus (waits its time-out, returns None),
  so a notifier thread neither dies with a traceback nor spins, and the waits of the run
  loop raise `BusLostError` (bus_pump.py);
* any exception from `send` reaches the caller as python-can's `CanOperationError`, the
  one type canopen and the heartbeat already handle; the bus is not marked lost by it (a
  full transmit queue is not a lost bus), the run loop decides (controller/runtime/run.py);
* `shutdown` never raises: a bus whose peer has gone cannot close politely, and python-can
  must not retry it from a finaliser.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import can

log = logging.getLogger(__name__)

IDLE_S = 0.1  # s: the longest a recv on a lost bus waits (a reader's stop stays prompt)


class BusLostError(Exception):
    """The bus stopped delivering frames under the controller; the message says how."""


def describe(exc: BaseException) -> str:
    """One line for an interface's exception: its class and its text."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class GuardedBus(can.BusABC):
    """A python-can bus whose failures become state (module docstring)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.wrapped = bus
        self.lost: str | None = None
        self.lost_event = threading.Event()
        self.send_failures = 0
        self._closed = threading.Event()
        super().__init__(channel=bus.channel_info)
        self.channel_info = bus.channel_info

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.lost is None:
            try:
                return self.wrapped.recv(timeout)
            except Exception as exc:
                self.lose(f"receive failed: {describe(exc)}")
        # A lost bus is a silent one; the wait keeps a reader thread from spinning.
        self._closed.wait(IDLE_S if timeout is None else min(timeout, IDLE_S))
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True  # not used: recv is overridden

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self.wrapped.send(msg, timeout)
        except Exception as exc:
            self.send_failures += 1
            if isinstance(exc, can.CanOperationError):
                raise
            raise can.CanOperationError(f"send failed: {describe(exc)}") from exc

    def lose(self, how: str) -> None:
        """Mark the bus lost (the first reason is kept)."""
        if self.lost is None:
            self.lost = how
            self.lost_event.set()
            log.debug("bus %s lost: %s", self.channel_info, how)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._closed.set()
        try:
            self.wrapped.shutdown()
        except Exception as exc:
            log.debug("shutdown of %s failed: %s", self.channel_info, describe(exc))
            can.BusABC.shutdown(self.wrapped)  # marked shut down: no retry from __del__

    @property
    def state(self) -> can.BusState:
        return self.wrapped.state

    def fileno(self) -> int:
        return self.wrapped.fileno()

    def __getattr__(self, name: str) -> Any:
        # Only for attributes this class lacks (e.g. a transport's socket, which
        # pdo_io.tcp_burst looks for); `wrapped` itself is set first in __init__.
        if name == "wrapped":
            raise AttributeError(name)
        return getattr(self.wrapped, name)
