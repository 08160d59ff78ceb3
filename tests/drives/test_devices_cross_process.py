"""`hil device elmo | ft-sensor | maestro` in a subprocess, driven by canopen's master.

Each device runs as ``python -m hil.cli device KIND ...`` on a LoopbackBridge of its own
(tests/device_process.py, shared with tests/canopen/test_cross_process.py): the way a
controller process meets an emulated device on hosts without SocketCAN. The master is
canopen's own ``Network`` with ``BaseNode402`` (the drive) or ``RemoteNode`` (the sensor,
the Maestro) on ``interface="remote"``; it sees the device only through frames.

Not here: injected faults (over-current, feedback loss, a sensor dropout). A standalone
``hil device`` has no command channel to reach its fault hooks from another process; the
hooks are covered in-process by tests/drives/test_elmo_node.py and
tests/sensor/test_ft_sensor_node.py. The faults a master can cause by itself are here: a
lost heartbeat.

Ordering: one ordered path carries the device's frames to the master, and canopen's
notifier hands each frame to every listener before the next, so once an SDO answer has
arrived every frame the device sent before it is in the recorder (``barrier``).
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from device_process import ProcessDevice, Recorder, wait_banner
from drive_rig import wait_for

from drives.elmo import EDS_PATH as ELMO_EDS
from drives.maestro import EDS_PATH as MAESTRO_EDS
from drives.maestro_master import AxisLink, BusState
from sensor.ft_sensor import EDS_PATH as FT_EDS

pytestmark = [pytest.mark.xdist_group("devices-cross-process"), pytest.mark.timeout(120)]

DRIVE_ID = 11
SENSOR_ID = 20
MAESTRO_ID = 1
MASTER_ID = 1  # the heartbeat the drive's consumer watches in the loss test
HEARTBEAT_MS = 50
SYNC_S = 0.02


class Rig:
    """A canopen master on a `hil device` subprocess's bridge; the device starts after it."""

    def __init__(self, args: list[str], node: canopen.RemoteNode | BaseNode402) -> None:
        self.device = ProcessDevice(args)
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05  # quick teardown
        self.rec = Recorder()
        self.node = node
        self._sync_stop: threading.Event | None = None
        self._sync_thread: threading.Thread | None = None
        try:
            self.net.connect(ignore_config=True, **self.device.bus_kwargs)
            self.net.notifier.add_listener(self.rec)
            self.net.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 2.0  # a loaded CI machine, not a protocol check
            self.device.start()
            self.banner = wait_banner(self.device)
            self.wait_bootup(0)
        except BaseException:
            self.close()
            raise

    @property
    def hb_id(self) -> int:
        return 0x700 + self.node.id

    def wait_bootup(self, since: int, timeout: float = 5.0) -> None:
        try:
            wait_for(lambda: any(bytes(m.data) == b"\x00" for m in self.rec.on(self.hb_id, since)),
                     timeout)
        except AssertionError:
            raise AssertionError("no boot-up frame\n" + self.device.diagnostics()) from None

    def reset(self) -> None:
        """NMT reset node; back once the boot-up frame is in."""
        mark = len(self.rec)
        self.node.nmt.state = "RESET"
        self.wait_bootup(mark)
        self.node.emcy.reset()

    def barrier(self) -> None:
        """Return once every frame the device sent before now has been recorded."""
        self.node.sdo.upload(0x1000, 0)

    def start_sync(self, period_s: float = SYNC_S) -> None:
        """SYNC from the master's side every ``period_s`` (its own thread; no send_periodic:
        python-can-remote's periodic tasks are not to be trusted, DESIGN "Time is SYNC")."""
        stop = threading.Event()

        def body() -> None:
            while not stop.wait(period_s):
                self.net.sync.transmit()

        self._sync_stop = stop
        self._sync_thread = threading.Thread(target=body, name="test-sync-producer")
        self._sync_thread.start()

    def stop_sync(self) -> None:
        if self._sync_stop is not None and self._sync_thread is not None:
            self._sync_stop.set()
            self._sync_thread.join(5)
        self._sync_stop = self._sync_thread = None

    def close(self) -> None:
        try:
            self.stop_sync()
            if self.net.bus is not None:
                self.net.disconnect()
        finally:
            self.device.close()


def emcy_with(node: Any, code: int, timeout: float = 3.0) -> Any:
    """The first EMCY with ``code`` in canopen's EMCY log (polls: it may already be there)."""
    found: list[Any] = []

    def seen() -> bool:
        found[:] = [e for e in node.emcy.log if e.code == code]
        return bool(found)

    wait_for(seen, timeout)
    return found[0]


# ====================================================================== Elmo drive


@pytest.fixture(scope="module")
def elmo_rig() -> Iterator[Rig]:
    rig = Rig(["device", "elmo", "--node-id", str(DRIVE_ID), "--heartbeat", str(HEARTBEAT_MS)],
              BaseNode402(DRIVE_ID, str(ELMO_EDS)))
    try:
        rig.start_sync()
        yield rig
    finally:
        rig.close()


@pytest.fixture
def drive(elmo_rig: Rig) -> Iterator[BaseNode402]:
    """A just-reset drive, OPERATIONAL, its PDOs known to the master (EDS defaults:
    RPDO1 controlword on change, TPDO1 statusword every SYNC)."""
    r = elmo_rig
    assert r.device.running(), r.device.diagnostics()
    r.reset()
    m: BaseNode402 = r.node  # type: ignore[assignment]
    m.setup_402_state_machine()
    assert 0x6040 in m.rpdo_pointers and 0x6041 in m.tpdo_values
    m.nmt.state = "OPERATIONAL"
    m.check_statusword(1.0)
    m.check_statusword(1.0)
    yield m
    # pytest shows teardown output only for a failing test: the device's side of it.
    print(r.device.diagnostics())


def test_elmo_boots_and_the_state_setter_reaches_operation_enabled(
    elmo_rig: Rig, drive: BaseNode402
) -> None:
    assert f"elmo node {DRIVE_ID}" in elmo_rig.banner and "elmo_gold.eds" in elmo_rig.banner
    first = next(m for m in elmo_rig.rec.frames if m.arbitration_id == elmo_rig.hb_id)
    assert bytes(first.data) == b"\x00"  # the first frame the device sent: boot-up
    assert drive.sdo[0x1018][1].raw == 0x9A and drive.sdo[0x1018][2].raw == 0x00030923
    assert drive.state == "SWITCH ON DISABLED"
    drive.state = "OPERATION ENABLED"
    assert drive.state == "OPERATION ENABLED"
    assert drive.sdo[0x6041].raw & 0x6F == 0x27  # the drive's own word agrees
    drive.state = "SWITCH ON DISABLED"
    assert drive.state == "SWITCH ON DISABLED"


def test_elmo_profile_position_move_reaches_its_target(drive: BaseNode402) -> None:
    drive.state = "OPERATION ENABLED"
    drive.op_mode = "PROFILED POSITION"
    assert drive.op_mode == "PROFILED POSITION"
    start = drive.sdo[0x6064].raw
    target = start + 40_960  # 10 motor revolutions: ~0.45 s at the default profile
    drive.sdo[0x607A].raw = target
    drive.controlword = 0x0F
    drive.controlword = 0x1F  # new set-point (bit 4 edge)
    wait_for(lambda: drive.check_statusword() & (1 << 12), 2.0)  # set-point acknowledge
    drive.controlword = 0x0F
    wait_for(lambda: drive.check_statusword() & (1 << 10), 5.0)  # target reached
    assert abs(drive.sdo[0x6064].raw - target) <= drive.sdo[0x6067].raw  # position window
    assert drive.state == "OPERATION ENABLED"


def test_elmo_emcy_on_heartbeat_consumer_loss(elmo_rig: Rig, drive: BaseNode402) -> None:
    r = elmo_rig
    drive.state = "OPERATION ENABLED"
    drive.sdo[0x1016][1].raw = (MASTER_ID << 16) | 150  # watch node 1, 150 ms
    for _ in range(4):
        r.net.send_message(0x700 + MASTER_ID, b"\x05")
        time.sleep(0.05)
    emcy = emcy_with(drive, 0x8130)  # the master went silent
    assert emcy.register & 0x10  # communication error
    assert emcy.data == bytes((0, MASTER_ID, 0, 0, 0))  # Elmo byte 0, data = the lost peer
    # 0x6007 = 1 (EDS default): the CiA 402 reaction is a fault; 0x1029:1 = 0 (EDS
    # default): OPERATIONAL → PRE-OPERATIONAL, so no TPDO: the master asks by SDO.
    wait_for(lambda: drive.sdo[0x6041].raw & 0x4F == 0x08, 3.0)
    assert drive.nmt.wait_for_heartbeat(2) == "PRE-OPERATIONAL"
    mark = len(drive.emcy.log)
    r.net.send_message(0x700 + MASTER_ID, b"\x05")  # heard again
    drive.sdo[0x1016][1].raw = 0  # and no longer watched, for the fault reset below
    drive.nmt.state = "OPERATIONAL"
    drive.check_statusword(1.0)
    assert drive.state == "FAULT"
    drive.reset_from_fault()
    assert drive.state == "OPERATION ENABLED"
    wait_for(lambda: any(e.code == 0x0000 for e in drive.emcy.log[mark:]), 3.0)
    assert drive.sdo[0x603F].raw == 0


# ====================================================================== F/T sensor


@pytest.fixture(scope="module")
def ft_rig() -> Iterator[Rig]:
    rig = Rig(["device", "ft-sensor", "--node-id", str(SENSOR_ID)],
              canopen.RemoteNode(SENSOR_ID, str(FT_EDS)))
    try:
        yield rig
    finally:
        rig.close()


def _samples(r: Rig, n: int) -> list[tuple[int, ...]]:
    """``n`` SYNCs from the master, one at a time; per SYNC (Fx..Tz counts, status, counter)."""
    out = []
    tpdos = [0x180 + SENSOR_ID, 0x280 + SENSOR_ID, 0x380 + SENSOR_ID, 0x480 + SENSOR_ID]
    for _ in range(n):
        mark = len(r.rec)
        r.net.sync.transmit()
        r.barrier()
        frames = {cob: r.rec.on(cob, mark) for cob in tpdos}
        assert [len(f) for f in frames.values()] == [1, 1, 1, 1], frames
        fx, fy = struct.unpack("<ii", frames[tpdos[0]][0].data)
        fz, tx = struct.unpack("<ii", frames[tpdos[1]][0].data)
        ty, tz = struct.unpack("<ii", frames[tpdos[2]][0].data)
        status, counter = struct.unpack("<II", frames[tpdos[3]][0].data)
        out.append((fx, fy, fz, tx, ty, tz, status, counter))
    return out


def test_ft_sensor_tpdos_on_sync_counter_and_tare(ft_rig: Rig) -> None:
    r = ft_rig
    node = r.node
    assert f"ft-sensor node {SENSOR_ID}" in r.banner
    r.reset()
    node.nmt.state = "OPERATIONAL"
    r.barrier()
    time.sleep(0.2)
    mark = len(r.rec)
    time.sleep(0.3)
    r.barrier()
    assert all(m.arbitration_id in (0x80 + SENSOR_ID, 0x580 + SENSOR_ID, r.hb_id)
               for m in r.rec.frames[mark:]), "no PDO without SYNC"
    before = _samples(r, 10)
    counters = [s[7] for s in before]
    assert counters == list(range(counters[0], counters[0] + 10))  # +1 per SYNC
    assert all(s[6] & 0x8000_0000 == 0 for s in before)  # no error bit
    cpf = node.sdo[0x2021][0x37].raw  # counts per N
    fz_before = sum(s[2] for s in before) / len(before) / cpf
    assert abs(fz_before) > 5.0  # the default sensor's 8 N bias, untared

    node.sdo[0x7010][1].raw = 0x1  # tare at the next sample
    assert node.sdo[0x7010][1].raw & 0x1  # pending until then (a handshake)
    after = _samples(r, 10)
    assert node.sdo[0x7010][1].raw & 0x1 == 0  # done by the first sample
    assert after[0][7] == counters[-1] + 1
    assert all(s[6] & (1 << 29) for s in after)  # status bit 29: tare active
    fz_after = sum(s[2] for s in after) / len(after) / cpf
    assert abs(fz_after) < 2.0, (fz_before, fz_after)  # bias gone; noise (0.6 N σ) left
    node.sdo[0x7010][1].raw = 0x2  # clear the tare again
    assert abs(_samples(r, 5)[-1][2] / cpf) > 5.0


# ====================================================================== Maestro


def test_maestro_standalone_boots_its_drives_and_enables_an_axis() -> None:
    """`hil device maestro`: host SYNC every 50 ms, drive bus running, axis 1 enabled
    through the Maestro (each controlword goes to the drive at the next host SYNC)."""
    rig = Rig(["device", "maestro", "--node-id", str(MAESTRO_ID), "--sync-period-us", "50000",
               "--queue-depth", "4"], canopen.RemoteNode(MAESTRO_ID, str(MAESTRO_EDS)))
    try:
        node = rig.node
        assert f"maestro node {MAESTRO_ID}" in rig.banner

        def running() -> bool:
            return node.sdo[0x2002][2].raw == BusState.RUNNING

        wait_for(running, 20.0, interval=0.05)
        assert [node.sdo[0x2001][k].raw for k in (1, 2, 3, 4)] == [11, 12, 13, 14]
        assert [node.sdo[0x2003][k].raw for k in (1, 2, 3, 4)] == [AxisLink.OPERATIONAL] * 4
        assert node.sdo[0x2000].raw == 4
        mark = len(rig.rec)
        time.sleep(0.55)
        stamps = [m.timestamp for m in rig.rec.on(0x080, mark)]
        assert 9 <= len(stamps) <= 12, stamps  # the Maestro produces the host SYNC
        node.nmt.state = "OPERATIONAL"
        rig.barrier()
        mark = len(rig.rec)
        wait_for(lambda: len(rig.rec.on(0x180 + MAESTRO_ID, mark)) >= 2, 2.0)
        assert all(len(rig.rec.on(base + MAESTRO_ID, mark)) >= 1
                   for base in (0x180, 0x280, 0x380, 0x480))  # one TPDO per axis
        assert node.sdo[0x6041].raw & 0x4F == 0x40  # axis 1: the drive's SWITCH ON DISABLED
        # shutdown, switch on, enable operation: the next host SYNC carries each to the
        # drive, the drive's TPDO of that SYNC brings its state back to the axis objects
        for cw, state in ((0x06, 0x21), (0x07, 0x23), (0x0F, 0x27)):
            node.sdo[0x6040].raw = cw
            wait_for(lambda state=state: node.sdo[0x6041].raw & 0x6F == state, 2.0,
                     interval=0.01)
        last = rig.rec.on(0x180 + MAESTRO_ID)[-1]
        assert struct.unpack_from("<H", last.data)[0] & 0x6F == 0x27  # and in its TPDO1
        assert node.sdo[0x6841].raw & 0x4F == 0x40  # axis 2 untouched
    finally:
        rig.close()
    assert rig.device.proc is not None and rig.device.proc.returncode == 0, \
        rig.device.diagnostics()
