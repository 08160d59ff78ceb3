"""Rigs for FtSensorNode tests: manual bench time, or a canopen master in real time.

``ManualFtRig``: no threads; the test injects frames (SYNC, NMT, RPDO) with ``hub.receive``
and moves bench time itself, so every sample time is exact. ``MasterFtRig``: the node in
the emulation loop's real-time thread, canopen's ``Network``/``RemoteNode`` as the master
on another instance of the same (unique) python-can virtual channel.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from typing import Any

import can
import canopen

from hil.canopen.loop import EmulationLoop
from sensor.ft_model import FtSensorParameters
from sensor.ft_sensor import EDS_PATH, FtSensorNode

NODE_ID = 20
SYNC_ID = 0x80
TPDO_IDS = tuple(base + NODE_ID for base in (0x180, 0x280, 0x380, 0x480))
EMCY_ID = 0x80 + NODE_ID

_seq = itertools.count()


def unique_channel(tag: str) -> str:
    """A virtual channel name no other test (or xdist worker) uses."""
    return f"ft-{tag}-{os.getpid()}-{next(_seq)}"


def raw(node: FtSensorNode, index: int, sub: int, value: int) -> bytes:
    """``value`` encoded for the entry's size (an SDO download's data)."""
    size = node.od.size_of(index, sub)
    assert size is not None
    return value.to_bytes(size, "little", signed=value < 0)


class ManualFtRig:
    """A sensor node on a hub without reader thread; the test drives time and frames."""

    def __init__(
        self, ft_params: FtSensorParameters | None = None, *, tag: str = "x", boot: bool = True
    ) -> None:
        self.loop = EmulationLoop()
        bus = can.Bus(interface="virtual", channel=unique_channel(tag))
        self.hub = self.loop.add_hub("bus", bus, own_bus=True, reader=False)
        self.node = FtSensorNode(None, NODE_ID, self.hub, self.loop.clock, ft_params=ft_params)
        self.sent: list[can.Message] = []
        self.hub.add_tap(lambda msg, d: self.sent.append(msg) if d == "tx" else None)
        if boot:
            self.node.power_on()
            self.nmt(0x01)

    def inject(self, cob_id: int, data: bytes = b"") -> list[can.Message]:
        """Dispatch one frame as if read from the bus; return what the node sent meanwhile."""
        before = len(self.sent)
        self.hub.receive(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        return self.sent[before:]

    def nmt(self, cs: int) -> list[can.Message]:
        """An NMT command to the sensor."""
        return self.inject(0x000, bytes((cs, NODE_ID)))

    def advance(self, delta_us: int) -> list[can.Message]:
        """Move bench time on; return what the node sent meanwhile."""
        before = len(self.sent)
        self.loop.advance_by(delta_us)
        return self.sent[before:]

    def sync(self, period_us: int = 10_000) -> list[can.Message]:
        """Advance one SYNC period, then send a SYNC; return the node's frames."""
        out = self.advance(period_us)
        return out + self.inject(SYNC_ID)

    def write(self, index: int, sub: int, value: int) -> None:
        """An SDO download through the node's ObjectAccess (raises SdoAbort)."""
        self.node.write(index, sub, raw(self.node, index, sub, value))

    def read(self, index: int, sub: int = 0) -> Any:
        """An SDO upload through the node's ObjectAccess, decoded."""
        data = self.node.read(index, sub)
        var = self.node.od.entry(index, sub)
        return var.decode_raw(data)

    def close(self) -> None:
        """Shut down; raise if node code raised in the loop."""
        self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]


class MasterFtRig:
    """Sensor node in a real-time loop + canopen master on the same virtual channel."""

    def __init__(self, ft_params: FtSensorParameters | None = None, *, tag: str = "m") -> None:
        channel = unique_channel(tag)
        self.loop = EmulationLoop()
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.hub = self.loop.add_hub("bus", bus, own_bus=True)
        self.node = FtSensorNode(None, NODE_ID, self.hub, self.loop.clock, ft_params=ft_params)
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05  # a quick teardown
        self.net.connect(interface="virtual", channel=channel)
        self.remote = canopen.RemoteNode(NODE_ID, str(EDS_PATH))
        self.net.add_node(self.remote)
        self.loop.start_realtime()

    def boot(self) -> None:
        """Power the node on a little later, so the master is already waiting."""
        self.call(lambda: self.loop.clock.call_later(20_000, self.node.power_on))
        self.remote.nmt.wait_for_bootup(2)

    def call(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` in the loop thread."""
        return self.loop.call(fn)

    def close(self) -> None:
        """Stop everything; raise if node code raised in the loop thread."""
        try:
            self.net.disconnect()
        finally:
            self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]


def wait_for(pred: Callable[[], bool], timeout: float = 2.0, interval: float = 0.002) -> None:
    """Poll ``pred`` until true (AssertionError after ``timeout`` seconds)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(interval)
