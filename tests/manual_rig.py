"""What every device test rig shares: unique channels, polling, and the manual-time rig.

``ManualNodeRig``: one emulated node on a hub without reader thread; the test injects
frames with ``hub.receive``, reads and writes objects through the node's SDO access (the SDO
server's path without the protocol) and moves bench time itself, so every time is exact and
a run repeats frame for frame. Device rigs subclass it with their node factory.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from typing import Any

import can

from hil.canopen.clock import BenchClock
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop
from hil.canopen.node import EmulatedNode

SYNC_ID = 0x080

_seq = itertools.count()


def unique_channel(tag: str) -> str:
    """A virtual channel name no other test (or xdist worker) uses."""
    return f"rig-{tag}-{os.getpid()}-{next(_seq)}"


def wait_for(pred: Callable[[], bool], timeout: float = 2.0, interval: float = 0.002) -> bool:
    """Poll ``pred`` until true (AssertionError after ``timeout`` seconds)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(interval)
    return True


class ManualNodeRig:
    """A node built by ``make_node(hub, clock)`` on a private hub; time moves only on request."""

    def __init__(
        self, make_node: Callable[[FrameHub, BenchClock], EmulatedNode], *, tag: str = "x"
    ) -> None:
        self.loop = EmulationLoop()
        bus = can.Bus(interface="virtual", channel=unique_channel(tag))
        self.hub = self.loop.add_hub("bus", bus, own_bus=True, reader=False)
        self.node: Any = make_node(self.hub, self.loop.clock)
        self.sent: list[can.Message] = []
        self.hub.add_tap(lambda msg, d: self.sent.append(msg) if d == "tx" else None)

    def inject(self, cob_id: int, data: bytes = b"") -> list[can.Message]:
        """Dispatch one frame as if read from the bus; return what the node sent meanwhile."""
        before = len(self.sent)
        self.hub.receive(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        return self.sent[before:]

    def nmt(self, cs: int, node_id: int | None = None) -> list[can.Message]:
        """An NMT command to this node (``node_id`` 0 = broadcast)."""
        target = self.node.node_id if node_id is None else node_id
        return self.inject(0x000, bytes((cs, target)))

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
        size = self.node.od.size_of(index, sub)
        assert size is not None
        self.node.write(index, sub, value.to_bytes(size, "little", signed=value < 0))

    def read(self, index: int, sub: int = 0) -> Any:
        """An SDO upload through the node's ObjectAccess, decoded."""
        data = self.node.read(index, sub)
        return self.node.od.entry(index, sub).decode_raw(data)

    def close(self) -> None:
        """Shut down; raise if node code raised in the loop."""
        self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]
