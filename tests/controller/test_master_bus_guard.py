"""GuardedBus (controller/master/bus_guard.py): a failing bus becomes state, never a crash.

A stand-in python-can bus fails the way interfaces do (its own exception class from
`recv`, an OSError from `send` and `shutdown`); the guard must turn that into `lost`, a
silent bus, python-can's `CanOperationError`, and a shutdown that never raises, and the
run loop's wait (`BusPump.wait_for`) must end with `BusLostError` instead of hanging.
"""

from __future__ import annotations

import time

import can
import canopen
import pytest

from controller.master.bus_guard import BusLostError, GuardedBus
from controller.master.bus_pump import BusPump


class TransportGoneError(Exception):
    """What a network interface raises of its own when its peer goes away."""


class _DyingBus(can.BusABC):
    """Delivers `frames` frames, then every recv raises; send and shutdown raise OSError."""

    def __init__(self, frames: int = 1) -> None:
        super().__init__(channel="dying")
        self.frames = frames
        self.recv_calls = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.recv_calls += 1
        if self.frames > 0:
            self.frames -= 1
            return can.Message(arbitration_id=0x80, data=b"", is_extended_id=False), True
        raise TransportGoneError("Status: 1006, reason: Socket closed unexpectedly")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def shutdown(self) -> None:
        raise OSError(107, "Transport endpoint is not connected")


def test_the_first_failed_receive_marks_the_bus_lost_and_it_reads_as_silent() -> None:
    inner = _DyingBus(frames=1)
    bus = GuardedBus(inner)
    assert bus.recv(0.1) is not None and bus.lost is None
    assert bus.recv(0.1) is None  # the failure: no exception
    assert bus.lost == ("receive failed: TransportGoneError: Status: 1006, reason: Socket closed "
                        "unexpectedly") and bus.lost_event.is_set()
    calls = inner.recv_calls
    start = time.monotonic()
    assert bus.recv(0.05) is None and bus.recv(0.05) is None
    assert inner.recv_calls == calls  # a lost bus is not read again (no spinning on it)
    assert time.monotonic() - start >= 0.09  # each recv waits its time-out, as a silent bus
    bus.shutdown()


def test_a_failed_send_is_python_cans_operation_error_and_shutdown_never_raises() -> None:
    inner = _DyingBus()
    bus = GuardedBus(inner)
    with pytest.raises(can.CanOperationError, match="send failed: BrokenPipeError"):
        bus.send(can.Message(arbitration_id=0x201, data=b"\x02", is_extended_id=False))
    assert bus.send_failures == 1 and bus.lost is None  # one refused frame is no lost bus
    bus.shutdown()
    assert bus._is_shutdown and inner._is_shutdown  # no retry from python-can's __del__


def test_the_run_loops_wait_ends_with_bus_lost() -> None:
    bus = GuardedBus(_DyingBus(frames=0))
    pump = BusPump(canopen.Network(bus))
    pump.pumping = True  # no notifier was ever started on this network
    start = time.monotonic()
    with pytest.raises(BusLostError, match="receive failed: TransportGoneError"):
        pump.wait_for(lambda: False, 10.0)
    assert time.monotonic() - start < 5.0  # the loss, not the 10 s time-out, ended it
    bus.shutdown()
