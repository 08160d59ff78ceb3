"""Test rig: a Maestro with its drives in this process, the host master across the bridge.

Why this shape: it is the bench's shape. The Maestro and its drive bus (an in-process
virtual bus) live in one emulation loop on the local side of a
:class:`~hil.canopen.bridge.LoopbackBridge`; the host master is canopen's own
``Network``/``RemoteNode`` on ``interface="remote"``, so every host frame crosses the
websocket as the controller's would.

Phases:

* :meth:`MaestroRig.boot` and :meth:`MaestroRig.host_do` run with bench time standing
  still (``loop.run_until``): the test thread acts as the loop while the Maestro's boot
  task (its worker) or a helper thread doing the master's SDO work talks to the nodes.
  Nothing timed happens, so those frames come in a fixed order.
* :meth:`MaestroRig.run` is lockstep: after every host SYNC the loop waits for the
  master's RPDO1 (0x201), which the master sends from canopen's notifier thread when it
  sees the SYNC. ``script(n)`` gives the (controlword, IP position) of the RPDO sent after
  host SYNC n, so the master's frames depend on the cycle number only.

Frames are recorded by hub taps in the loop thread as ``Frame`` tuples with bench time.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable
from typing import Any, NamedTuple

import can
import canopen

from drives.elmo import ElmoDrive
from drives.maestro import EDS_PATH, Maestro
from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.loop import EmulationLoop, ExpectedResponses, LockstepResult

PERIOD_US = 50_000
MAESTRO_ID = 1
RPDO1 = 0x200 + MAESTRO_ID
TPDO1 = 0x180 + MAESTRO_ID
EMCY_ID = 0x80 + MAESTRO_ID

Script = Callable[[int], tuple[int, int]]


class Frame(NamedTuple):
    """One frame as a hub saw it: bench time (µs), direction, COB-ID, data."""

    t_us: int
    direction: str
    cob_id: int
    data: bytes


class MaestroRig:
    """Maestro A (node 1) with ElmoDrives on its drive bus; host master over the bridge."""

    def __init__(
        self,
        *,
        drive_ids: tuple[int, ...] = (11, 12, 13, 14),
        depth: int = 10,
        period_us: int = PERIOD_US,
    ) -> None:
        self.period_us = period_us
        self.bridge = LoopbackBridge().start()
        self.loop = EmulationLoop()
        self.host = self.loop.add_hub("host", self.bridge.open_local_bus(), own_bus=True)
        channel = unique_virtual_channel("maestro-drives")
        self.drive_hub = self.loop.add_hub(
            "drives", can.Bus(interface="virtual", channel=channel), own_bus=True
        )
        clock = self.loop.clock
        self.drives = [ElmoDrive(None, i, self.drive_hub, clock, name=f"elmo{i}")
                       for i in drive_ids]
        self.maestro = Maestro(
            EDS_PATH, MAESTRO_ID, self.host, clock, name="maestroA",
            drive_hub=self.drive_hub, drive_ids=drive_ids,
            sync_producer=True, sync_period_us=period_us, queue_depth=depth,
        )
        self.host_frames: list[Frame] = []
        self.drive_frames: list[Frame] = []
        self.host.add_tap(self._tap(self.host_frames))
        self.drive_hub.add_tap(self._tap(self.drive_frames))
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05
        self.net.connect(interface="remote", channel=self.bridge.url)
        self.remote = canopen.RemoteNode(MAESTRO_ID, str(EDS_PATH))
        self.net.add_node(self.remote)

    @staticmethod
    def _tap(into: list[Frame]) -> Callable[[can.Message, str], None]:
        def tap(msg: can.Message, direction: str) -> None:
            into.append(Frame(round(msg.timestamp * 1e6), direction, msg.arbitration_id,
                              bytes(msg.data)))
        return tap

    # -- phases -----------------------------------------------------------------------------

    def boot(self, timeout_s: float = 20.0) -> None:
        """Power on drives and Maestro; return once the drive bus runs (bench time frozen)."""
        def power() -> None:
            for drive in self.drives:
                drive.power_on()
            self.maestro.power_on()

        self.loop.call_soon(power)
        assert self.loop.run_until(lambda: self.maestro.boot_complete, timeout_s), \
            self.maestro.master.boot_log if self.maestro.master else "no master"

    def host_do(self, fn: Callable[[], Any], timeout_s: float = 20.0) -> Any:
        """Run ``fn`` (the master's SDO/NMT work) in a helper thread while this thread pumps
        the loop with bench time standing still; return its result."""
        done = threading.Event()
        result: dict[str, Any] = {}

        def body() -> None:
            try:
                result["value"] = fn()
            except BaseException as exc:  # re-raised in the test thread
                result["error"] = exc
            finally:
                done.set()
                self.loop.call_soon(lambda: None)  # wake run_until to look at ``done``

        threading.Thread(target=body, name="host-master", daemon=True).start()
        assert self.loop.run_until(done.is_set, timeout_s), "host master work timed out"
        self.loop.run_until(lambda: not self.maestro.master.busy, timeout_s)
        if "error" in result:
            raise result["error"]
        return result.get("value")

    def run(self, cycles: int, script: Script, timeout_s: float = 5.0) -> LockstepResult:
        """Lockstep for ``cycles`` host SYNCs; the master answers each with RPDO1."""
        count = [self.maestro.host_syncs]

        def on_sync(can_id: int, data: bytearray, timestamp: float) -> None:
            count[0] += 1
            cw, position = script(count[0])
            self.net.send_message(RPDO1, struct.pack("<Hi", cw, position))

        self.net.subscribe(0x080, on_sync)
        try:
            result = self.loop.run_lockstep(
                self.host, ExpectedResponses({RPDO1}), cycles=cycles, timeout_s=timeout_s
            )
        finally:
            self.net.unsubscribe(0x080, on_sync)
        assert result.timeouts == 0, result.missing
        return result

    def call_at(self, t_us: int, fn: Callable[[], Any]) -> None:
        """Schedule ``fn`` on the bench clock (a fault script), from the test thread."""
        self.loop.call_soon(lambda: self.loop.clock.call_at(t_us, fn))
        self.loop.poll()

    def close(self) -> None:
        """Stop everything; raise if node code raised in the loop thread."""
        try:
            self.net.disconnect()
        finally:
            if self.maestro.master is not None:
                self.maestro.master.join_worker(5.0)
            self.loop.close()
            self.bridge.stop()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]

    # -- frame helpers ----------------------------------------------------------------------

    def host_syncs(self) -> list[int]:
        """Bench times of the host SYNCs (µs)."""
        return [f.t_us for f in self.host_frames if f.cob_id == 0x080]

    def on_drive_bus(self, cob_id: int) -> list[Frame]:
        return [f for f in self.drive_frames if f.cob_id == cob_id]

    def on_host_bus(self, cob_id: int) -> list[Frame]:
        return [f for f in self.host_frames if f.cob_id == cob_id]


class ManualMaestroRig:
    """Maestro and drives on manual bench time; the test is the host (no bridge, no master).

    Host frames are injected with :meth:`inject` (dispatched at once, as if read from the
    bus); host writes go through the Maestro's SDO entry point :meth:`sdo_write`; bench
    time moves with :meth:`advance`. The drive hub keeps its reader thread: the Maestro's
    boot task needs it.
    """

    def __init__(self, *, drive_ids: tuple[int, ...] = (11, 12), depth: int = 2,
                 period_us: int = PERIOD_US, sync_producer: bool = True,
                 defaults: dict[tuple[int, int], int] | None = None) -> None:
        self.period_us = period_us
        self.loop = EmulationLoop()
        self.host = self.loop.add_hub(
            "host", can.Bus(interface="virtual", channel=unique_virtual_channel("mm-host")),
            own_bus=True, reader=False,
        )
        self.drive_hub = self.loop.add_hub(
            "drives", can.Bus(interface="virtual", channel=unique_virtual_channel("mm-drv")),
            own_bus=True,
        )
        clock = self.loop.clock
        self.drives = [ElmoDrive(None, i, self.drive_hub, clock, name=f"elmo{i}")
                       for i in drive_ids]
        od = canopen.import_od(str(EDS_PATH), MAESTRO_ID)
        for (index, sub), value in (defaults or {}).items():
            (od[index] if sub == 0 else od[index][sub]).default = value
        self.maestro = Maestro(
            od, MAESTRO_ID, self.host, clock, name="maestroA",
            drive_hub=self.drive_hub, drive_ids=drive_ids,
            sync_producer=sync_producer, sync_period_us=period_us, queue_depth=depth,
        )
        self.host_frames: list[Frame] = []
        self.drive_frames: list[Frame] = []
        self.host.add_tap(MaestroRig._tap(self.host_frames))
        self.drive_hub.add_tap(MaestroRig._tap(self.drive_frames))

    def boot(self, timeout_s: float = 20.0, *, absent: tuple[int, ...] = ()) -> None:
        """Power everything on (but the drives ``absent``) and wait, bench time frozen,
        for the drive bus to run."""
        def power() -> None:
            for drive in self.drives:
                if drive.node_id not in absent:
                    drive.power_on()
            self.maestro.power_on()

        self.loop.call_soon(power)
        self.settle(timeout_s)

    def settle(self, timeout_s: float = 20.0) -> None:
        """Pump the loop (bench time frozen) until no configuration task is left."""
        assert self.loop.run_until(lambda: self.maestro.boot_complete, timeout_s), \
            self.maestro.master.boot_log if self.maestro.master else "no master"

    def inject(self, cob_id: int, data: bytes = b"") -> None:
        """A host frame, as if read from the host bus (manual mode: this thread is the
        loop's while nothing else runs it)."""
        self.loop.poll()
        self.host.receive(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def sdo_write(self, index: int, sub: int, value: int) -> None:
        """A host SDO download through the Maestro's checks and hooks (SdoAbort raised)."""
        self.loop.poll()
        data = self.maestro.od.entry(index, sub).encode_raw(value)
        self.maestro.write(index, sub, bytes(data))
        self.loop.poll()

    def advance_cycles(self, n: int) -> None:
        """Move bench time on by ``n`` SYNC periods."""
        self.loop.advance_by(n * self.period_us)

    def close(self) -> None:
        if self.maestro.master is not None:
            self.maestro.master.join_worker(5.0)
        self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]

    def on_drive_bus(self, cob_id: int) -> list[Frame]:
        return [f for f in self.drive_frames if f.cob_id == cob_id]

    def on_host_bus(self, cob_id: int) -> list[Frame]:
        return [f for f in self.host_frames if f.cob_id == cob_id]
