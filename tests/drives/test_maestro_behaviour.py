"""Maestro rules on manual bench time: CSP streaming, lost host, drive resets, forwarding,
two Maestros on one host SYNC.

The host is the test itself (frames injected, SDO writes through the Maestro's own entry
point), so every bench time can be pinned down; the drives are real ElmoDrives.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can
import pytest
from maestro_rig import EMCY_ID, PERIOD_US, ManualMaestroRig

from drives.elmo import ElmoDrive
from drives.maestro import (
    EDS_PATH,
    EMCY_AXIS_FAULT,
    EMCY_DRIVE_RESET,
    EMCY_NO_BOOTUP,
    AxisLink,
    Maestro,
)
from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop
from hil.canopen.nmt import NmtState
from hil.canopen.sdo_abort import DEVICE_STATE, VALUE_RANGE, SdoAbort

HOST_ID = 0x7F


@pytest.fixture
def rig() -> Iterator[ManualMaestroRig]:
    r = ManualMaestroRig()
    yield r
    r.close()


def emcys(rig: ManualMaestroRig) -> list[tuple[int, int, bytes]]:
    """Maestro EMCYs: (bench µs, code, manufacturer bytes)."""
    return [(f.t_us, f.data[0] | f.data[1] << 8, f.data[3:8]) for f in rig.on_host_bus(EMCY_ID)]


def enable(rig: ManualMaestroRig, index: int = 0x6040) -> None:
    """Shutdown, switch on, enable operation: one per SYNC."""
    for cw in (0x06, 0x07, 0x0F):
        rig.sdo_write(index, 0, cw)
        rig.advance_cycles(1)


def test_csp_targets_are_delayed_and_the_stream_is_held(rig: ManualMaestroRig) -> None:
    depth = 2
    rig.boot()
    rig.sdo_write(0x6060, 0, 8)
    enable(rig)
    assert rig.drives[0].cia402_state.name == "OPERATION_ENABLED"
    start = len(rig.on_drive_bus(0x40B))
    targets = [1_000 * k for k in range(1, 7)]
    for x in targets:
        rig.sdo_write(0x607A, 0, x)  # enters the queue at the next SYNC
        rig.advance_cycles(1)
    rig.advance_cycles(3)  # no more targets: the last one is held
    sent = [(f.t_us, struct.unpack("<i", f.data)[0]) for f in rig.on_drive_bus(0x40B)[start:]]
    # Held at the drive's own position until the first target is due, then the queue's
    # targets, then the last one again: a CSP target every cycle.
    assert [x for _, x in sent] == [0, 0, *targets, targets[-1]]
    t_first = 4 * PERIOD_US  # the first target entered at SYNC 4
    assert sent[2] == (t_first + depth * PERIOD_US, targets[0])
    assert rig.drives[0].od.get(0x607A) == targets[-1]


def test_bad_mode_and_depth_change_while_enabled_are_refused(rig: ManualMaestroRig) -> None:
    rig.boot()
    with pytest.raises(SdoAbort) as bad_mode:
        rig.sdo_write(0x6860, 0, 3)  # axis 2: profile velocity is not offered
    assert bad_mode.value.code == VALUE_RANGE
    rig.sdo_write(0x2000, 0, 5)
    assert rig.maestro.queue(1).depth == 5 and rig.maestro.od.get(0x60C4, 2) == 5
    rig.sdo_write(0x6060, 0, 7)
    enable(rig)
    with pytest.raises(SdoAbort) as busy:
        rig.sdo_write(0x2000, 0, 8)
    assert busy.value.code == DEVICE_STATE


def test_period_and_sub_mode_writes_reach_the_drives(rig: ManualMaestroRig) -> None:
    rig.boot()
    assert [d.od.get(0x60C2, 1) for d in rig.drives] == [50, 50]  # from 0x1006 at boot
    rig.sdo_write(0x1006, 0, 20_000)
    rig.sdo_write(0x60C0, 0, -1)
    rig.settle()
    assert [(d.od.get(0x60C2, 1), d.od.get(0x60C2, 2)) for d in rig.drives] == [(20, -3)] * 2
    assert (rig.maestro.od.get(0x68C2, 1), rig.maestro.od.get(0x68C2, 2)) == (20, -3)
    assert rig.drives[0].od.get(0x60C0) == -1 and rig.drives[1].od.get(0x60C0) == 0


def test_lost_host_quick_stops_every_axis(rig: ManualMaestroRig) -> None:
    rig.boot()
    rig.sdo_write(0x1016, 1, HOST_ID << 16 | 200)
    rig.inject(0x700 + HOST_ID, b"\x05")
    rig.sdo_write(0x6060, 0, 8)
    enable(rig)
    rig.sdo_write(0x6040 + 0x800, 0, 0x06)  # axis 2 only to ready to switch on
    rig.advance_cycles(1)
    assert rig.drives[0].cia402_state.name == "OPERATION_ENABLED"
    rig.advance_cycles(4)  # 200 ms without the host's heartbeat
    lost = [e for e in emcys(rig) if e[1] == 0x8130]
    assert lost and lost[0][2] == bytes((0, HOST_ID, 0x30, 0x81, 0))
    assert rig.maestro.state is NmtState.PRE_OPERATIONAL  # 0x1029:1 = 0
    rig.advance_cycles(1)
    cws = {f.cob_id: struct.unpack("<H", f.data[:2])[0]
           for f in rig.drive_frames[-12:] if f.cob_id in (0x20B, 0x20C)}
    assert cws == {0x20B: 0x0002, 0x20C: 0x0002}  # quick stop on every axis
    assert rig.drives[0].cia402_state.name in ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")
    rig.inject(0x700 + HOST_ID, b"\x7f")  # the host is back
    assert emcys(rig)[-1][1] == 0x0000  # error reset: nothing else was active
    rig.advance_cycles(1)
    assert struct.unpack("<H", rig.on_drive_bus(0x20B)[-1].data[:2])[0] == 0x0002  # kept
    rig.sdo_write(0x6040, 0, 0x06)
    rig.advance_cycles(1)
    assert struct.unpack("<H", rig.on_drive_bus(0x20B)[-1].data[:2])[0] == 0x06


def test_drive_power_cycle_is_reported_and_reconfigured(rig: ManualMaestroRig) -> None:
    rig.boot()
    rig.advance_cycles(2)
    rig.drives[1].power_cycle()
    assert rig.maestro.link(2) is AxisLink.DRIVE_RESET
    reset = [e for e in emcys(rig) if e[1] == EMCY_DRIVE_RESET]
    assert reset and reset[0][2] == bytes((2, 12, 0, 0, 0))
    rig.settle()
    assert rig.maestro.link(2) is AxisLink.OPERATIONAL
    assert rig.drives[1].state is NmtState.OPERATIONAL
    before = len(rig.on_drive_bus(0x28C))
    rig.advance_cycles(2)
    assert len(rig.on_drive_bus(0x28C)) == before + 2  # its TPDO2 mapping is back
    assert rig.maestro.od.get(0x6841) & 0x4F == 0x08  # latched until the host resets it
    rig.sdo_write(0x6840, 0, 0x80)
    rig.advance_cycles(1)
    assert rig.maestro.od.get(0x6841) & 0x4F == 0x40  # switch on disabled
    assert emcys(rig)[-1][1] == 0x0000


def test_statusword_fault_without_a_drive_emcy(rig: ManualMaestroRig) -> None:
    """A fault whose EMCY was lost on the drive bus is still reported: 0xFF10."""
    rig.boot()
    rig.drive_hub.add_outbound_filter(
        lambda msg, sender: None if msg.arbitration_id == 0x8B else msg)
    rig.sdo_write(0x6060, 0, 7)
    enable(rig)
    rig.drives[0].inject_fault("over_current")
    rig.advance_cycles(1)
    fault = [e for e in emcys(rig) if e[1] == EMCY_AXIS_FAULT]
    assert fault and fault[0][2][:2] == bytes((1, 11))
    sw = struct.unpack("<H", fault[0][2][2:4])[0]
    assert sw & 0x4F == 0x08
    rig.sdo_write(0x6040, 0, 0x80)
    rig.advance_cycles(1)
    assert emcys(rig)[-1][1] == 0x0000  # the drive left fault: 0xFF10 cleared


def test_drive_booting_late_is_configured_then() -> None:
    rig = ManualMaestroRig(defaults={(0x2002, 8): 100})  # boot-up time-out 100 ms
    try:
        rig.boot(absent=(12,))
        assert rig.maestro.link(2) is AxisLink.NO_BOOTUP
        assert [e[2][:2] for e in emcys(rig) if e[1] == EMCY_NO_BOOTUP] == [bytes((2, 12))]
        rig.advance_cycles(2)
        assert len(rig.on_drive_bus(0x20C)) == 0  # nothing for an axis without a drive
        rig.drives[1].power_on()
        rig.settle()
        assert rig.maestro.link(2) is AxisLink.OPERATIONAL
        rig.advance_cycles(1)
        assert len(rig.on_drive_bus(0x20C)) == 1
        rig.sdo_write(0x6840, 0, 0x80)  # the host acknowledges: fault reset on axis 2
        rig.advance_cycles(1)
        assert rig.maestro.od.get(0x6841) & 0x4F == 0x40
        assert emcys(rig)[-1][1] == 0x0000
    finally:
        rig.close()


def test_maestro_b_follows_the_host_sync_of_maestro_a() -> None:
    """sra7: Maestro A produces the host SYNC, Maestro B (0x1006 = 0) follows it."""
    loop = EmulationLoop()

    def hub(name: str, reader: bool = True) -> FrameHub:
        bus = can.Bus(interface="virtual", channel=unique_virtual_channel(name))
        return loop.add_hub(name, bus, own_bus=True, reader=reader)

    host, bus_a, bus_b = hub("host", reader=False), hub("a"), hub("b")
    drives = [ElmoDrive(None, 11, bus_a, loop.clock), ElmoDrive(None, 15, bus_b, loop.clock)]
    a = Maestro(EDS_PATH, 1, host, loop.clock, drive_hub=bus_a, drive_ids=(11,),
                sync_producer=True, sync_period_us=PERIOD_US)
    b = Maestro(EDS_PATH, 2, host, loop.clock, drive_hub=bus_b, drive_ids=(15,))
    syncs: dict[str, list[int]] = {"a": [], "b": []}
    bus_a.add_tap(lambda m, d: syncs["a"].append(loop.clock.now_us) if m.arbitration_id == 0x80
                  else None)
    bus_b.add_tap(lambda m, d: syncs["b"].append(loop.clock.now_us) if m.arbitration_id == 0x80
                  else None)
    try:
        loop.call_soon(lambda: [n.power_on() for n in (*drives, a, b)])
        assert loop.run_until(lambda: a.boot_complete and b.boot_complete, 20)
        assert drives[0].od.get(0x60C2, 1) == 50 and drives[1].od.get(0x60C2, 1) == 0
        loop.advance_to(5 * PERIOD_US)
        assert syncs["a"] == syncs["b"] == [PERIOD_US * k for k in range(1, 6)]
        assert a.host_syncs == b.host_syncs == 5
    finally:
        loop.close()
    assert not loop.errors, [str(e) for e in loop.errors]
