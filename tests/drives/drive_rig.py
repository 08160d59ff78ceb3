"""Rigs for ElmoDrive tests: manual bench time, or a canopen CiA 402 master in real time.

``ManualDriveRig``: no threads; the test injects frames (NMT, SYNC, RPDO) with
``hub.receive``, writes and reads objects through the drive's SDO access (``node.write`` /
``node.read``: the SDO server's path without the protocol) and moves bench time itself, so
every time is exact and a run can be repeated frame for frame.

``MasterDriveRig``: the drive in the emulation loop's real-time thread, a SYNC producer on
the bench clock (a timer sending 0x080 through the hub, as a Maestro would), and canopen's
``BaseNode402`` as a third-party CiA 402 master on another instance of the same (unique)
python-can virtual channel.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Any

import can
from canopen import Network
from canopen.profiles.p402 import BaseNode402
from manual_rig import SYNC_ID, ManualNodeRig, unique_channel
from manual_rig import wait_for as wait_for  # re-exported for the drive tests

from drives.elmo import EDS_PATH, ElmoDrive
from hil.canopen.loop import EmulationLoop

NODE_ID = 11
MASTER_ID = 1
EMCY_ID = 0x80 + NODE_ID
TPDO_IDS = tuple(base + NODE_ID for base in (0x180, 0x280, 0x380, 0x480))
RPDO_IDS = tuple(base + NODE_ID for base in (0x200, 0x300, 0x400, 0x500))



def mapping(index: int, sub: int, bits: int) -> int:
    """A PDO mapping entry 0xIIIISSLL."""
    return (index << 16) | (sub << 8) | bits


def emcys(frames: Iterable[can.Message]) -> list[tuple[int, int, bytes]]:
    """(code, error register, manufacturer bytes) of the drive's EMCY frames."""
    return [
        (m.data[0] | m.data[1] << 8, m.data[2], bytes(m.data[3:8]))
        for m in frames
        if m.arbitration_id == EMCY_ID
    ]


class ManualDriveRig(ManualNodeRig):
    """A drive on a hub without reader thread; the test drives time and frames."""

    def __init__(self, *, tag: str = "x", boot: bool = True, **drive_kwargs: Any) -> None:
        super().__init__(
            lambda hub, clock: ElmoDrive(None, NODE_ID, hub, clock, **drive_kwargs), tag=tag
        )
        if boot:
            self.node.power_on()
            self.nmt(0x01)

    def syncs(self, n: int, period_us: int = 10_000) -> list[can.Message]:
        """``n`` SYNC periods."""
        out: list[can.Message] = []
        for _ in range(n):
            out += self.sync(period_us)
        return out

    def rpdo(self, number: int, data: bytes) -> list[can.Message]:
        """A frame on RPDO ``number``'s default COB-ID."""
        return self.inject(RPDO_IDS[number - 1], data)

    # -- object access (the SDO server's path: write/read of ManualNodeRig) ------------------

    def map_pdo(self, comm: int, entries: list[int], trans_type: int | None = None,
                cob_id: int | None = None) -> None:
        """Remap a PDO by the CiA 301 procedure and make it valid (``comm`` 0x1400/0x1800+n)."""
        cob = self.read(comm, 1) if cob_id is None else cob_id
        self.write(comm, 1, (cob & 0x7FF) | 0x80000000)
        if trans_type is not None:
            self.write(comm, 2, trans_type)
        mapping_index = comm + 0x200
        self.write(mapping_index, 0, 0)
        for k, entry in enumerate(entries, start=1):
            self.write(mapping_index, k, entry)
        self.write(mapping_index, 0, len(entries))
        self.write(comm, 1, cob & 0x7FF)

    def enable(self) -> None:
        """Shutdown, switch on + enable operation, by SDO (no SYNC needed). The brake is
        set to open at once (0x2F11 = 0) so the mode runs from the enabling write; the
        brake's own timing is tested with its defaults (test_elmo_brake.py)."""
        self.write(0x2F11, 0, 0)
        for cw in (0x06, 0x0F):
            self.write(0x6040, 0, cw)


class MasterDriveRig:
    """Drive in a real-time loop + SYNC producer + canopen BaseNode402 master."""

    def __init__(self, *, sync_us: int = 10_000, tag: str = "m", **drive_kwargs: Any) -> None:
        channel = unique_channel(tag)
        self.loop = EmulationLoop()
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.hub = self.loop.add_hub("bus", bus, own_bus=True)
        self.node = ElmoDrive(None, NODE_ID, self.hub, self.loop.clock, **drive_kwargs)
        self.sent: list[can.Message] = []
        self._lock = threading.Lock()
        self.hub.add_tap(self._tap)
        self.net = Network()
        self.net.NOTIFIER_CYCLE = 0.05  # a quick teardown
        self.net.connect(interface="virtual", channel=channel)
        self.master = BaseNode402(NODE_ID, str(EDS_PATH))
        self.net.add_node(self.master)
        self._sync_us = sync_us
        self.loop.start_realtime()

    def _tap(self, msg: can.Message, direction: str) -> None:
        if direction == "tx":
            with self._lock:
                self.sent.append(msg)

    def _sync(self) -> None:
        self.hub.send(can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False),
                      "sync-producer")

    def boot(self) -> None:
        """Power on (a little later, so the master is waiting), start the SYNC producer."""
        def start() -> None:
            clock = self.loop.clock
            clock.call_later(20_000, self.node.power_on)
            clock.call_every(self._sync_us, self._sync, name="sync-producer")

        self.call(start)
        self.master.nmt.wait_for_bootup(2)

    def call(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` in the loop thread."""
        return self.loop.call(fn)

    def frames(self) -> list[can.Message]:
        with self._lock:
            return list(self.sent)

    def close(self) -> None:
        """Stop everything; raise if node code raised in the loop thread."""
        try:
            self.net.disconnect()
        finally:
            self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]
