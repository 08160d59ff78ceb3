"""The cyclic PDO exchange of the run loop: this SYNC's TPDOs in, the set-point RPDOs out.

The layout is the one `Master.configure` writes at boot (controller/master/boot.py):
Maestro TPDO k = axis k's statusword, position actual (counts), mode display; RPDO k =
axis k's controlword and IP record 0x60C1:1 (counts); the F/T sensor's TPDO1–3 the six
INT32 counts, TPDO4 status and sample counter. Frames are decoded here with `struct`
instead of canopen's PDO objects: one unpack per frame, nothing else on the hot path.

Which cycle a frame belongs to: canopen's notifier delivers frames in bus order, so a TPDO
is tagged with the SYNC count `BusWatch` has when the frame arrives; `collect` waits until
every expected TPDO of a cycle is in, or `timeouts.pdo` of wall clock has passed (a silent
peer: the one use of the wall clock here). Missing ones are named, and the cycle runs with
what it has: the F/T sample then counts as stale, the axis feedback is the last known.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import canopen

from controller.config import AxisMapping, ControllerConfig
from controller.master.boot import Master
from controller.master.bus_pump import BusPump, wait_until
from controller.master.watch import BusWatch

AXIS_TPDO = struct.Struct("<HiB")  # statusword, position actual, mode display (7 bytes)
AXIS_RPDO = struct.Struct("<Hi")  # controlword, IP record position (6 bytes)
FT_PAIR = struct.Struct("<ii")  # two INT32 counts
FT_STATUS = struct.Struct("<II")  # 0x6010 status, 0x6020 sample counter
FT_PDOS = 4


@contextlib.contextmanager
def tcp_burst(bus: object) -> Iterator[None]:
    """On a bus carried by a TCP socket (python-can-remote's websocket bridge), hold the
    frames sent in the block back and send them as one segment at its end (TCP_CORK):
    the cycle's set-points reach the other end in one read instead of seven. Frames,
    order and content are unchanged; any other bus (SocketCAN, virtual) is left alone."""
    sock = getattr(bus, "socket", None)
    corkable = (isinstance(sock, socket.socket) and sock.type == socket.SOCK_STREAM
                and sock.family in (socket.AF_INET, socket.AF_INET6)
                and hasattr(socket, "TCP_CORK"))
    if corkable:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 1)
    try:
        yield
    finally:
        if corkable:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 0)


@dataclass(frozen=True)
class AxisFeedback:
    statusword: int
    position: int  # counts
    mode: int


@dataclass(frozen=True)
class CycleFrames:
    """What one SYNC cycle brought: None where the frame did not come this cycle."""

    cycle: int
    axes: tuple[AxisFeedback | None, ...]  # joint order 1–7
    ft_counts: tuple[int, ...] | None  # Fx Fy Fz Tx Ty Tz counts, all three pairs in
    ft_status: int | None
    ft_counter: int | None
    missing: tuple[str, ...]  # names of the TPDOs that did not come in time


class CyclicIo:
    """Subscribes to the cycle's TPDOs; `collect` one cycle, `send` the set-points."""

    def __init__(self, master: Master, watch: BusWatch, config: ControllerConfig) -> None:
        self.network: canopen.Network = master.network
        self.watch = watch
        self.config = config
        self.axes: tuple[AxisMapping, ...] = config.axes
        sensor = config.ft.sensor
        self._names: dict[int, str] = {}
        self._axis_of: dict[int, int] = {}  # TPDO COB-ID → joint index 0–6
        self._ft_of: dict[int, int] = {}  # TPDO COB-ID → F/T PDO number 1–4
        self.rpdo_cob_ids: list[int] = []
        for i, axis in enumerate(self.axes):
            cob = master.pdo_cob_id(axis.node, "tpdo", axis.axis)
            self._axis_of[cob] = i
            self._names[cob] = f"{axis.node} TPDO{axis.axis} (joint {axis.joint})"
            self.rpdo_cob_ids.append(master.pdo_cob_id(axis.node, "rpdo", axis.axis))
        for number in range(1, FT_PDOS + 1):
            cob = master.pdo_cob_id(sensor, "tpdo", number)
            self._ft_of[cob] = number
            self._names[cob] = f"{sensor} TPDO{number}"
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._frames: dict[int, tuple[int, bytes]] = {}  # COB-ID → (cycle, data)
        self._subscribed = False
        self.pump: BusPump | None = None  # set: `collect` reads the bus itself (bus_pump.py)

    # -- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        for cob_id in self._names:
            # canopen's own PdoMap subscribed at boot and would decode every frame again
            for callback in list(self.network.subscribers.get(cob_id, [])):
                self.network.unsubscribe(cob_id, callback)
            self.network.subscribe(cob_id, self._on_tpdo)
        self._subscribed = True

    def stop(self) -> None:
        if self._subscribed:
            for cob_id in self._names:
                self.network.unsubscribe(cob_id, self._on_tpdo)
            self._subscribed = False

    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        cycle = self.watch.cycle
        with self._arrived:
            self._frames[can_id] = (cycle, bytes(data))
            if self._complete(cycle):  # wake the loop once per cycle, not once per frame
                self._arrived.notify_all()

    # -- one cycle ---------------------------------------------------------------------------

    def _complete(self, cycle: int) -> bool:
        frames = self._frames
        return all(frames.get(cob, (-1,))[0] == cycle for cob in self._names)

    def collect(self, cycle: int, timeout: float | None = None) -> CycleFrames:
        """The TPDOs of SYNC `cycle`, waiting up to `timeout` (default timeouts.pdo)."""
        wait = self.config.timeouts.pdo if timeout is None else timeout
        wait_until(self.pump, self._arrived,
                   lambda: self._complete(cycle) or self.watch.cycle > cycle, wait)
        with self._lock:
            current = {cob: data for cob, (c, data) in self._frames.items() if c == cycle}
        return self._decode(cycle, current)

    def _decode(self, cycle: int, frames: dict[int, bytes]) -> CycleFrames:
        axes: list[AxisFeedback | None] = [None] * len(self.axes)
        pairs: dict[int, tuple[int, int]] = {}
        status: int | None = None
        counter: int | None = None
        bad: list[str] = []
        for cob, data in frames.items():
            try:
                if cob in self._axis_of:
                    sw, pos, mode = AXIS_TPDO.unpack_from(data)
                    axes[self._axis_of[cob]] = AxisFeedback(sw, pos, mode)
                elif self._ft_of[cob] == FT_PDOS:
                    status, counter = FT_STATUS.unpack_from(data)
                else:
                    pairs[self._ft_of[cob]] = FT_PAIR.unpack_from(data)
            except struct.error:
                bad.append(f"{self._names[cob]} ({len(data)} bytes)")
        counts = None
        if len(pairs) == FT_PDOS - 1:
            counts = pairs[1] + pairs[2] + pairs[3]
        missing = [name for cob, name in self._names.items() if cob not in frames] + bad
        return CycleFrames(cycle, tuple(axes), counts, status, counter, tuple(missing))

    def send(self, controlwords: Sequence[int], positions: Sequence[int]) -> None:
        """One RPDO per axis: its controlword and IP position (counts), joint order."""
        with tcp_burst(self.network.bus):
            for cob, cw, pos in zip(self.rpdo_cob_ids, controlwords, positions, strict=True):
                self.network.send_message(cob, AXIS_RPDO.pack(cw & 0xFFFF, pos))
