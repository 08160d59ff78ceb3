"""The control phase reads the bus in the run loop's own thread: `BusPump`.

During boot, canopen's notifier thread reads the bus and calls the subscribers (SDO
answers must arrive while the boot waits on them). In the cyclic phase the run loop only
ever waits for two things, the next SYNC and that SYNC's TPDOs, so it reads the frames
itself while it waits and hands each to the same listeners the notifier would: no thread
hop between a frame's arrival and the loop, no lock hand-off, no wake-up of a sleeping
thread per cycle (0.1–0.3 ms each on a small virtual machine; docs/benchmarks.md). Every
subscriber (BusWatch, CyclicIo, canopen's own) still gets every frame, in bus order.

A bus that fails (master/bus_guard.py) ends every wait with `BusLostError`: the guard's
`lost`, or an exception of an unguarded bus's `recv`, so no wait outlasts the bus.

Where the loop does SDO work mid-run (a node reconfigured after a reboot), `threaded()`
gives the notifier thread back for its duration. `wait_until` is the one wait both
BusWatch and CyclicIo use: pumping when a pump is set, else on their condition.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator

import can
import canopen

from controller.master.bus_guard import BusLostError, GuardedBus, describe

log = logging.getLogger(__name__)


class BusPump:
    """Stops the network's notifier on `start`, reads frames in `wait_for`, restores the
    notifier on `stop` (or for the duration of `threaded()`)."""

    def __init__(self, network: canopen.Network) -> None:
        self.network = network
        self.pumping = False

    def start(self) -> None:
        """From now on frames are read by `wait_for`, in the calling thread."""
        if self.pumping:
            return
        notifier = self.network.notifier
        if notifier is not None:
            notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
        self.pumping = True

    def stop(self) -> None:
        """Back to a notifier thread (what the network's shutdown expects)."""
        if not self.pumping:
            return
        self.pumping = False
        network = self.network
        if network.bus is not None:
            network.notifier = can.Notifier(network.bus, network.listeners,
                                            network.NOTIFIER_CYCLE)

    @contextlib.contextmanager
    def threaded(self) -> Iterator[None]:
        """The notifier thread for a block that waits on SDO answers, then pumping again."""
        was = self.pumping
        self.stop()
        try:
            yield
        finally:
            if was:
                self.start()

    def wait_for(self, done: Callable[[], bool], timeout: float) -> bool:
        """Read and dispatch frames until `done()` or `timeout` s of wall clock; raises
        `BusLostError` when the bus fails."""
        if not self.pumping:
            raise RuntimeError("BusPump.wait_for while the notifier thread reads the bus")
        bus = self.network.bus
        listeners = self.network.listeners
        deadline = time.monotonic() + timeout
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                msg = bus.recv(remaining)
            except Exception as exc:  # an unguarded bus (a test's): the same loss
                raise BusLostError(f"receive failed: {describe(exc)}") from exc
            if msg is None:
                if isinstance(bus, GuardedBus) and bus.lost is not None:
                    raise BusLostError(bus.lost)
                continue
            for listener in listeners:
                try:
                    listener(msg)
                except Exception:  # as canopen's listener does: a callback never stops I/O
                    log.exception("frame 0x%03X: a subscriber failed", msg.arbitration_id)
        return True


def wait_until(pump: BusPump | None, arrived: threading.Condition, done: Callable[[], bool],
               timeout: float) -> bool:
    """Until `done()` or `timeout` s: reading the bus with `pump` (never under `arrived`,
    whose lock the frame callbacks take), or else waiting for the notifier thread to
    notify `arrived`."""
    if pump is not None:
        return pump.wait_for(done, timeout)
    with arrived:
        return arrived.wait_for(done, timeout)
