"""The Maestro end to end: host master across the bridge, drives on its own drive bus.

What is checked (brief and SPEC §5 "Maestro"): the EDS loads cleanly and lays the axes out
at 0x800 strides; a host puts axis 1 into operation enabled and IP mode *through* the
Maestro and streams one set-point per SYNC; the drive gets each set-point exactly
depth × SYNC period after it took effect at the Maestro and follows it; the host reads the
drive's state back from the Maestro's own objects; drive faults and lost drives become
Maestro EMCYs naming the axis; lockstep runs repeat frame for frame; ``hil device
maestro`` brings up a complete Maestro with drives.

The bench-time bookkeeping: the host sends the RPDO for cycle n right after host SYNC n;
it takes effect (synchronous RPDO) at SYNC n + 1, enters the queue there and reaches the
drive at SYNC n + 1 + depth; the drive interpolates to it over the next period.
"""

from __future__ import annotations

import argparse
import logging
import struct
import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from maestro_rig import EMCY_ID, PERIOD_US, RPDO1, TPDO1, MaestroRig

from drives.maestro import (
    AXIS_STRIDE,
    EDS_PATH,
    EMCY_AXIS_FAULT,
    EMCY_NO_BOOTUP,
    AxisLink,
    BusState,
    Maestro,
    default_drive_ids,
    ip_period_fields,
)
from drives.maestro_queue import CSP, IP, Setpoint, SetpointQueue
from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.loop import EmulationLoop
from hil.commands import device as device_cmd

V = 9_102  # counts per 50 ms cycle at full speed: 1 °/s of the joint (182 044 counts/°)
ENABLE = (0x06, 0x07, 0x0F)  # shutdown, switch on, enable operation (host cycles 1–3)
STREAM_FROM = 4  # from host cycle 4: controlword 0x1F (IP bit 4) and the streamed points


def trajectory(n: int) -> int:
    """Set-point of host cycle n: at rest before STREAM_FROM, then a speed ramp to V."""
    m = n - STREAM_FROM
    if m < 0:
        return 0
    return sum(int(V * min(1.0, (j + 1) / 20)) for j in range(m + 1))


def ip_script(n: int) -> tuple[int, int]:
    """(controlword, IP position) of the RPDO the host sends after host SYNC n."""
    if n < STREAM_FROM:
        return ENABLE[n - 1], 0
    return 0x1F, trajectory(n)


def setup_ip(rig: MaestroRig) -> dict[str, int]:
    """Host side SDO work: IP mode on axis 1, Maestro OPERATIONAL; a few reads back."""
    remote = rig.remote
    remote.sdo[0x6060].raw = 7
    remote.nmt.state = "OPERATIONAL"
    return {
        "state": remote.sdo[0x2002][2].raw,
        "axes": remote.sdo[0x2002][1].raw,
        "drive1": remote.sdo[0x2001][1].raw,
        "links": [remote.sdo[0x2003][k].raw for k in range(1, 5)],
        "period": remote.sdo[0x60C2][1].raw,
        "period_index": remote.sdo[0x60C2][2].raw,
        "depth": remote.sdo[0x2000].raw,
    }


@pytest.fixture
def rig4() -> Iterator[MaestroRig]:
    rig = MaestroRig(depth=10)
    yield rig
    rig.close()


# ====================================================================== bus-free parts


def test_queue_is_a_delay_line_of_depth_slots() -> None:
    q = SetpointQueue(3)
    points = [Setpoint(IP, 10 * k, 0, k) for k in range(6)]
    out = [q.step(p) for p in points] + [q.step(None) for _ in range(3)]
    assert out[:3] == [None, None, None]
    assert out[3:] == points
    q = SetpointQueue(2)
    assert [q.step(x) for x in (points[0], None, points[1], None, None)] == [
        None, None, points[0], None, points[1]]  # a gap stays a gap
    q = SetpointQueue(0)
    assert q.step(points[2]) is points[2]  # depth 0: through in the same cycle
    q = SetpointQueue(4)
    for p in points[:3]:
        q.step(p)
    assert q.fill == 3
    q.enabled = False
    assert q.step(Setpoint(CSP, 1, 0, 9)) is None and q.fill == 3  # dropped on entry
    q.resize(1)
    assert q.fill == 0 and q.depth == 1
    with pytest.raises(ValueError):
        SetpointQueue(1001)


def test_ip_period_fields_and_default_drive_ids() -> None:
    assert ip_period_fields(50_000) == (50, -3)
    assert ip_period_fields(2_500) == (25, -4)
    assert ip_period_fields(1_000_000) == (100, -2)
    assert ip_period_fields(0) is None
    assert default_drive_ids(1) == (11, 12, 13, 14)
    assert default_drive_ids(2) == (15, 16, 17)
    with pytest.raises(ValueError):
        default_drive_ids(40)


def test_eds_loads_without_warnings_and_lays_out_four_axes(
    caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level(logging.WARNING, logger="canopen"):
        od = canopen.import_od(str(EDS_PATH), 2)
    assert not caplog.records, [r.getMessage() for r in caplog.records]
    assert od[0x1000].default == 0xFFFF0192  # CiA 301: several logical devices, CiA 402
    assert od[0x1018][1].default == 0x9A
    for k in range(4):
        off = k * AXIS_STRIDE
        assert od[0x67FF + off].default == 0x00020192
        for base in (0x603F, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x607A,
                     0x60C0, 0x60C1, 0x60C2, 0x60C4, 0x60F4, 0x6502):
            assert base + off in od, hex(base + off)
        # PDO n belongs to axis n: RPDO [controlword, IP position], TPDO [sw, pos, mode].
        assert od[0x1400 + k][1].default == (0x200, 0x300, 0x400, 0x500)[k] + 2
        assert od[0x1600 + k][1].default == (0x6040 + off) << 16 | 0x10
        assert od[0x1600 + k][2].default == (0x60C1 + off) << 16 | 0x0120
        assert od[0x1A00 + k][2].default == (0x6064 + off) << 16 | 0x20
        assert od[0x1404 + k][1].default & 0x80000000  # CSP variants: invalid by default
    assert od[0x6840].name == "Controlword axis 2"
    assert od[0x687A].index == 0x687A and od[0x68C1].index == 0x68C1
    assert od[0x2000].default == 40 and od[0x2000].max == 1000


# ====================================================================== end to end


def test_ip_stream_through_the_maestro_across_the_bridge(rig4: MaestroRig) -> None:
    rig = rig4
    depth, period = 10, PERIOD_US
    rig.boot()
    info = rig.host_do(lambda: setup_ip(rig))
    assert info == {"state": BusState.RUNNING, "axes": 4, "drive1": 11,
                    "links": [AxisLink.OPERATIONAL] * 4, "period": 50, "period_index": -3,
                    "depth": depth}
    cycles = 60
    rig.run(cycles, ip_script)

    syncs = rig.host_syncs()
    assert syncs[:3] == [period, 2 * period, 3 * period]  # Maestro A produces the host SYNC
    # 1. The queue delay is depth × period exactly, for every streamed set-point.
    drive_ip = {struct.unpack("<ii", f.data)[1]: f.t_us for f in rig.on_drive_bus(0x30B)}
    host_rpdo = [(f.t_us, *struct.unpack("<Hi", f.data)) for f in rig.on_host_bus(RPDO1)]
    checked = 0
    for t_sent, cw, position in host_rpdo:
        if cw != 0x1F:
            continue
        effect = min(t for t in syncs if t > t_sent)  # the SYNC that applies the RPDO
        if effect + depth * period > syncs[-1]:
            break  # still in the queue at the end of the run
        assert drive_ip[position] - effect == depth * period
        assert drive_ip[position] - t_sent == (depth + 1) * period
        checked += 1
    assert checked >= cycles - STREAM_FROM - depth - 2
    first_record = min(drive_ip.values())
    assert first_record == (STREAM_FROM + 1 + depth) * period
    # Only streamed records reach the drive: none while the host was enabling.
    assert set(drive_ip) == {trajectory(n) for n in range(STREAM_FROM, cycles - depth)}

    # 2. The drive follows: moving within 3 periods of its first record, then on the
    #    trajectory (a record is reached one period after it arrives).
    drive_tp = [(f.t_us, *struct.unpack("<Hib", f.data)) for f in rig.on_drive_bus(0x18B)]
    moving = [t for t, _sw, pos, _mode in drive_tp if pos != 0]
    assert moving and moving[0] - first_record <= 3 * period
    for t, sw, pos, mode in drive_tp:
        n = t // period  # host SYNC number of this drive cycle
        if n >= STREAM_FROM + depth + 4:
            assert sw & 0x106F == 0x1027, hex(sw)  # operation enabled, IP active
            assert mode == 7
            assert abs(pos - trajectory(n - depth - 2)) <= V // 4, (n, pos)

    # 3. The host reads the drive's state back from the Maestro: TPDO1 of each SYNC
    #    carries exactly what the drive's TPDO of that SYNC said.
    host_tp = {f.t_us: f.data for f in rig.on_host_bus(TPDO1)}
    assert len(host_tp) == cycles
    for t, sw, pos, mode in drive_tp:
        assert host_tp[t] == struct.pack("<Hib", sw, pos, mode)
    actual = rig.host_do(lambda: rig.remote.sdo[0x6064].raw)
    assert actual == drive_tp[-1][2]
    assert not rig.on_host_bus(EMCY_ID)  # no underflow, no fault on the way


@pytest.mark.parametrize("depth", [0, 40])
def test_queue_delay_is_depth_times_period(depth: int) -> None:
    """Depth 40 at 50 ms is the paper's 2 s; depth 0 passes set-points straight through."""
    rig = MaestroRig(drive_ids=(11,), depth=depth)
    try:
        rig.boot()
        rig.host_do(lambda: setup_ip(rig))
        cycles = STREAM_FROM + depth + 6
        rig.run(cycles, ip_script)
        syncs = rig.host_syncs()
        drive_ip = [(f.t_us, struct.unpack("<ii", f.data)[1]) for f in rig.on_drive_bus(0x30B)]
        assert drive_ip
        for t_drive, position in drive_ip:
            n = next(n for n in range(STREAM_FROM, cycles + 1) if trajectory(n) == position)
            effect = syncs[n]  # host SYNC n + 1 (list index n)
            assert t_drive - effect == depth * PERIOD_US
        assert drive_ip[0][0] == (STREAM_FROM + 1 + depth) * PERIOD_US
    finally:
        rig.close()


def emcys_of(rig: MaestroRig, code: int) -> list[bytes]:
    return [f.data for f in rig.on_host_bus(EMCY_ID) if f.data[0] | f.data[1] << 8 == code]


def fault_scenario(rig: MaestroRig) -> None:
    """Axis 1 enabled in IP; drive 11 over-current at 1.0 s; drive 12 goes silent at 1.5 s;
    the host resets axis 1's fault at cycle 40."""
    rig.boot()
    rig.host_do(lambda: setup_ip(rig))
    over_current = lambda: rig.drives[0].inject_fault("over_current")  # noqa: E731
    silent = lambda: rig.drives[1].silence_heartbeat(True)  # noqa: E731
    rig.call_at(1_000_000, over_current)
    rig.call_at(1_500_000, silent)

    def script(n: int) -> tuple[int, int]:
        if n < STREAM_FROM:
            return ENABLE[n - 1], 0
        if n == 40:
            return 0x0080, 0  # fault reset (rising edge of bit 7)
        if n > 40:
            return 0x0000, 0
        return 0x1F, trajectory(n)

    rig.run(50, script)


def test_drive_faults_become_maestro_emcys_naming_the_axis() -> None:
    rig = MaestroRig(drive_ids=(11, 12), depth=2)
    try:
        fault_scenario(rig)
        # Over-current of drive 11 → Maestro EMCY 0x8311, [axis 1, drive 11, code, Elmo].
        (frame,) = emcys_of(rig, 0x8311)
        assert frame[3:7] == bytes((1, 11, 0x11, 0x83))
        assert frame[2] & 0x03 == 0x03  # generic + current, from the drive's register
        drive_emcy = [f for f in rig.on_drive_bus(0x8B) if f.data[:2] == b"\x11\x83"]
        assert frame[7] == drive_emcy[0].data[3]  # the drive's Elmo error code
        assert rig.on_host_bus(EMCY_ID)[0].t_us == drive_emcy[0].t_us == 1_000_000
        # The host sees the fault in axis 1's statusword from the next SYNC on.
        tp1 = [(f.t_us, struct.unpack("<H", f.data[:2])[0]) for f in rig.on_host_bus(TPDO1)]
        assert any(t > 1_000_000 and sw & 0x4F == 0x08 for t, sw in tp1)
        # Drive 12's heartbeat lost → 0x8130 [axis 2, drive 12], axis 2 latched in fault.
        (lost,) = emcys_of(rig, 0x8130)
        assert lost[3:8] == bytes((2, 12, 0x30, 0x81, 0))
        t_lost = next(f.t_us for f in rig.on_host_bus(EMCY_ID) if f.data[:2] == b"\x30\x81")
        assert 1_500_000 < t_lost <= 1_500_000 + 300_000 + 100_000  # 0x2002:5, :4
        tp2 = [struct.unpack("<H", f.data[:2])[0] for f in rig.on_host_bus(0x281)]
        assert tp2[-1] & 0x4F == 0x08
        links = rig.host_do(lambda: [rig.remote.sdo[0x2003][k].raw for k in (1, 2)])
        assert links == [AxisLink.OPERATIONAL, AxisLink.HEARTBEAT_LOST]
        # The host's fault reset of axis 1 reached the drive: its error reset (0x0000) is
        # forwarded; the Maestro keeps 0x8130 (axis 2), so no error reset of its own yet.
        assert rig.drives[0].cia402_state.name == "SWITCH_ON_DISABLED"
        last = rig.host_do(lambda: rig.remote.sdo[0x2005][1].raw)
        assert last & 0xFFFF == 0x0000
        assert not emcys_of(rig, 0x0000)
        assert not emcys_of(rig, EMCY_AXIS_FAULT)  # every fault had the drive's own EMCY
    finally:
        rig.close()


def test_lockstep_runs_repeat_frame_for_frame() -> None:
    runs = []
    for _ in range(2):
        rig = MaestroRig(drive_ids=(11, 12), depth=2)
        try:
            fault_scenario(rig)
            runs.append((list(rig.host_frames), list(rig.drive_frames)))
        finally:
            rig.close()
    (host_a, drive_a), (host_b, drive_b) = runs
    assert len(drive_a) > 800 and len(host_a) > 150
    assert host_a == host_b  # boot, SDO, lockstep, faults: same frames, same bench times
    assert drive_a == drive_b


def test_missing_drive_is_reported_and_the_others_run() -> None:
    od = canopen.import_od(str(EDS_PATH), 1)
    od[0x2002][8].default = 200  # boot-up time-out per drive, ms (wall clock)
    loop = EmulationLoop()
    host = loop.add_hub("host", can.Bus(interface="virtual",
                                        channel=unique_virtual_channel("mh")), own_bus=True)
    drives = loop.add_hub("drives", can.Bus(interface="virtual",
                                            channel=unique_virtual_channel("md")), own_bus=True)
    from drives.elmo import ElmoDrive

    drive = ElmoDrive(None, 11, drives, loop.clock)
    maestro = Maestro(od, 1, host, loop.clock, drive_hub=drives, drive_ids=(11, 12))
    sent: list[can.Message] = []
    host.add_tap(lambda msg, d: sent.append(msg) if d == "tx" else None)
    try:
        loop.call_soon(lambda: (drive.power_on(), maestro.power_on()))
        assert loop.run_until(lambda: maestro.boot_complete, 10)
        assert maestro.link(1) is AxisLink.OPERATIONAL
        assert maestro.link(2) is AxisLink.NO_BOOTUP
        assert maestro.link(3) is AxisLink.NOT_FITTED
        emcy = [m.data for m in sent if m.arbitration_id == 0x81]
        assert emcy and emcy[0][:2] == EMCY_NO_BOOTUP.to_bytes(2, "little")
        assert emcy[0][3:8] == bytes((2, 12, 0, 0, 0))
        assert maestro.od.get(0x6841) & 0x4F == 0x08  # axis 2: fault
        assert maestro.od.get(0x6FFF) == 0x00020192 and maestro.od.get(0x77FF) == 0
        assert maestro.od.get(0x1403, 1) & 0x80000000  # axis 4 not fitted: its PDOs off
        loop.advance_to(200_000)  # no host SYNC producer here: the drive bus idles
        assert maestro.master is not None and maestro.master.cycles == 0
    finally:
        loop.close()
    assert not loop.errors, [str(e) for e in loop.errors]


def test_hil_device_maestro_standalone() -> None:
    """`hil device maestro` brings its own drives: a master finds a complete Maestro B."""
    channel = unique_virtual_channel("hil-maestro")
    parser = argparse.ArgumentParser()
    device_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["device", "maestro", "--node-id", "2", "--queue-depth", "4",
                              "-i", "virtual", "-c", channel])
    stop = threading.Event()
    codes: list[int] = []
    out = _Sink()
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05
    network.connect(interface="virtual", channel=channel)
    node = canopen.RemoteNode(2, str(EDS_PATH))
    network.add_node(node)
    thread = threading.Thread(target=lambda: codes.append(device_cmd.run(args, stop=stop,
                                                                         out=out)))
    thread.start()
    try:
        deadline = time.monotonic() + 20
        state = None
        while time.monotonic() < deadline:
            try:
                state = node.sdo[0x2002][2].raw
            except canopen.SdoCommunicationError:
                state = None
            if state == BusState.RUNNING:
                break
            time.sleep(0.05)
        assert state == BusState.RUNNING, out.text
        assert node.sdo[0x2002][1].raw == 3
        assert [node.sdo[0x2001][k].raw for k in (1, 2, 3, 4)] == [15, 16, 17, 0]
        assert [node.sdo[0x2003][k].raw for k in (1, 2, 3, 4)] == [3, 3, 3, 0]
        assert node.sdo[0x2000].raw == 4
        assert node.sdo[0x7FFF].raw == 0  # axis 4 not fitted
        assert node.sdo[0x1803][1].raw & 0x80000000
    finally:
        stop.set()
        thread.join(10)
        network.disconnect()
    assert codes == [0], out.text


def test_hil_device_maestro_rejects_bad_drive_ids() -> None:
    parser = argparse.ArgumentParser()
    device_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["device", "maestro", "--node-id", "1", "--drive-ids", "11,x",
                              "-i", "virtual", "-c", unique_virtual_channel("bad")])
    assert device_cmd.run(args, stop=threading.Event(), out=_Sink()) == device_cmd.EXIT_USAGE


class _Sink:
    """A text stream for the command's output (kept for assertion messages)."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return len(text)

    def flush(self) -> None:
        pass

    @property
    def text(self) -> str:
        return "".join(self.parts)
