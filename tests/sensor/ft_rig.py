"""Rigs for FtSensorNode tests: manual bench time, or a canopen master in real time.

``ManualFtRig``: no threads; the test injects frames (SYNC, NMT, RPDO) with ``hub.receive``
and moves bench time itself, so every sample time is exact. ``MasterFtRig``: the node in
the emulation loop's real-time thread, canopen's ``Network``/``RemoteNode`` as the master
on another instance of the same (unique) python-can virtual channel.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can
import canopen
from manual_rig import SYNC_ID as SYNC_ID  # re-exported for the sensor tests
from manual_rig import ManualNodeRig, unique_channel
from manual_rig import wait_for as wait_for  # re-exported

from hil.canopen.loop import EmulationLoop
from sensor.ft_model import FtSensorParameters
from sensor.ft_sensor import EDS_PATH, FtSensorNode

NODE_ID = 20
TPDO_IDS = tuple(base + NODE_ID for base in (0x180, 0x280, 0x380, 0x480))
EMCY_ID = 0x80 + NODE_ID



def raw(node: FtSensorNode, index: int, sub: int, value: int) -> bytes:
    """``value`` encoded for the entry's size (an SDO download's data)."""
    size = node.od.size_of(index, sub)
    assert size is not None
    return value.to_bytes(size, "little", signed=value < 0)


class ManualFtRig(ManualNodeRig):
    """A sensor node on a hub without reader thread; the test drives time and frames."""

    def __init__(
        self, ft_params: FtSensorParameters | None = None, *, tag: str = "x", boot: bool = True
    ) -> None:
        super().__init__(
            lambda hub, clock: FtSensorNode(None, NODE_ID, hub, clock, ft_params=ft_params),
            tag=tag,
        )
        if boot:
            self.node.power_on()
            self.nmt(0x01)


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
