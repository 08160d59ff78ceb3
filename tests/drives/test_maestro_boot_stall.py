"""Issue 19: the Maestro's boot must not blame a drive for the emulator's own stall.

Why: the boot task's SDO time-out was wall clock, so a stall of the emulation loop longer
than 0.5 s while the drives were being configured (a busy PC) made the Maestro latch
"configuration failed" (0x2003:k = 5) on a healthy drive, and the controller's boot then
failed with "statusword 0x0008 still shows fault 2 s after fault reset". The time-out now
counts bench time after the drive got the request (drives/maestro_sdo_watch.py); a drive
that really stays silent is still reported.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import pytest

from drives.elmo import ElmoDrive
from drives.maestro import EDS_PATH, EMCY_CONFIG_FAILED, AxisLink, Maestro
from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.loop import EmulationLoop

pytestmark = pytest.mark.xdist_group("bench")

DRIVE_IDS = (11, 12, 13)
STALL_S = 0.8  # > the 0.5 s SDO time-out: with a wall-clock time-out this fails a drive


class Rig:
    """A Maestro (node 1) and its drives, real time; the test thread only watches."""

    def __init__(self) -> None:
        self.loop = EmulationLoop()
        self.host = self.loop.add_hub(
            "host", can.Bus(interface="virtual", channel=unique_virtual_channel("sh")),
            own_bus=True)
        self.drive_hub = self.loop.add_hub(
            "drives", can.Bus(interface="virtual", channel=unique_virtual_channel("sd")),
            own_bus=True)
        clock = self.loop.clock
        self.drives = [ElmoDrive(None, i, self.drive_hub, clock, name=f"elmo{i}")
                       for i in DRIVE_IDS]
        self.maestro = Maestro(EDS_PATH, 1, self.host, clock, name="maestro",
                               drive_hub=self.drive_hub, drive_ids=DRIVE_IDS)
        self.emcy: list[bytes] = []
        self.host.add_tap(lambda m, d: self.emcy.append(bytes(m.data))
                          if d == "tx" and m.arbitration_id == 0x81 else None)

    def power_on(self) -> None:
        self.loop.start_realtime(tick_us=100)
        self.loop.call(lambda: [n.power_on() for n in (*self.drives, self.maestro)])

    def links(self) -> list[AxisLink]:
        return self.loop.call(lambda: [self.maestro.link(k) for k in (1, 2, 3)])

    def wait_booted(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.loop.call(lambda: self.maestro.boot_complete):
            assert time.monotonic() < deadline, "boot did not complete"
            time.sleep(0.02)


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.loop.close()
    assert not r.loop.errors, [str(e) for e in r.loop.errors]


def test_a_loop_stall_during_configuration_fails_no_drive(rig: Rig) -> None:
    rig.power_on()
    deadline = time.monotonic() + 10
    while AxisLink.CONFIGURING not in rig.links():  # the worker is in its SDO steps
        assert time.monotonic() < deadline
        time.sleep(0.001)
    rig.loop.call(lambda: time.sleep(STALL_S))  # the emulation loop stalls (busy PC)
    rig.wait_booted()
    assert rig.links() == [AxisLink.OPERATIONAL] * 3
    assert rig.loop.call(lambda: rig.maestro.master.boot_log) == []
    assert not [d for d in rig.emcy if d[:2] == EMCY_CONFIG_FAILED.to_bytes(2, "little")]


def test_a_drive_that_never_answers_sdo_still_fails_its_configuration(rig: Rig) -> None:
    silent = 0x580 + DRIVE_IDS[1]  # drive 12's SDO answers are lost on the drive bus
    rig.drive_hub.add_outbound_filter(
        lambda msg, _sender: None if msg.arbitration_id == silent else msg)
    rig.power_on()
    rig.wait_booted()
    assert rig.links() == [AxisLink.OPERATIONAL, AxisLink.CONFIG_FAILED, AxisLink.OPERATIONAL]
    log = rig.loop.call(lambda: list(rig.maestro.master.boot_log))
    assert log == ["axis 2: configuring drive 12 failed at 0x1017:00: No SDO response received"]
    # Within the bench-time time-out, not the wall-clock backstop (10 s).
    assert rig.loop.clock.now_us < 5_000_000
