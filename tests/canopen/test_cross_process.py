"""`hil device` driven by a third-party master (canopen), in one process and across processes.

The same checks run twice (fixture param): "in-process" runs the command's `run()` in a
thread on a python-can virtual channel; "bridge" starts `python -m hil.cli device ...` as a
subprocess on a `LoopbackBridge` (python-can-remote), the way a controller process meets
an emulated device on hosts without SocketCAN. The master is canopen's own `Network` and
`RemoteNode`; it sees the device only through frames.

Ordering trick used throughout: every frame the device sends travels one ordered path to
the master, and canopen's notifier hands each frame to every listener before the next
one, so once an SDO answer has arrived, every frame the device sent before it is in the
recorder. An SDO upload is therefore the barrier after a SYNC or an NMT command.
"""

from __future__ import annotations

import itertools
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import canopen
import pytest
from device_process import ProcessDevice as _ProcessDevice
from device_process import Recorder, wait_banner
from device_process import ThreadDevice as _ThreadDevice
from node_rig import EDS, wait_emcy, wait_for

from hil.cli import build_parser
from hil.commands import device as device_command

pytestmark = [pytest.mark.xdist_group("canopen-cross-process"), pytest.mark.timeout(120)]

NODE_ID = 5
HEARTBEAT_MS = 50
HB, SDO_TX, EMCY = 0x700 + NODE_ID, 0x580 + NODE_ID, 0x80 + NODE_ID
TPDO1, TPDO2, TPDO3 = 0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID
MODES = ["in-process", "bridge"]


def device_argv(channel_args: list[str], *extra: str) -> list[str]:
    return ["device", "generic", "--node-id", str(NODE_ID), "--heartbeat", str(HEARTBEAT_MS),
            *channel_args, *extra]


# -- the device under test, two ways (tests/device_process.py) -----------------------------------


class ThreadDevice(_ThreadDevice):
    """The generic node by `device.run(args)` in a thread, on a fresh virtual channel."""

    def __init__(self, *extra: str) -> None:
        super().__init__(device_argv([], *extra))


class ProcessDevice(_ProcessDevice):
    """The generic node by `python -m hil.cli device ...` on a LoopbackBridge of this test."""

    def __init__(self, *extra: str) -> None:
        super().__init__(device_argv([], *extra))


Device = ThreadDevice | ProcessDevice


def make_device(mode: str, *extra: str) -> Device:
    return ThreadDevice(*extra) if mode == "in-process" else ProcessDevice(*extra)


# -- the master ----------------------------------------------------------------------------------


class Rig:
    """A canopen master on the device's bus; the device starts after the master."""

    def __init__(self, device: Device) -> None:
        self.device = device
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05  # quick teardown
        self.net.connect(ignore_config=True, **device.bus_kwargs)
        self.rec = Recorder()
        self.net.notifier.add_listener(self.rec)
        self.node = canopen.RemoteNode(NODE_ID, str(EDS))
        self.net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = 2.0  # a loaded CI machine, not a protocol check
        device.start()
        self.banner = wait_banner(device)
        self.wait_bootup(0)

    def wait_bootup(self, since: int) -> None:
        try:
            wait_for(lambda: any(bytes(m.data) == b"\x00" for m in self.rec.on(HB, since)), 5.0)
        except AssertionError:
            raise AssertionError("no boot-up frame\n" + self.device.diagnostics()) from None

    def barrier(self) -> None:
        """Return once every frame the device sent before now has been recorded."""
        self.node.sdo.upload(0x1000, 0)

    def state_in_heartbeat(self, want: int, since: int, timeout: float = 3.0) -> None:
        wait_for(lambda: any(bytes(m.data) == bytes((want,)) for m in self.rec.on(HB, since)),
                 timeout)

    def nmt(self, state: str) -> None:
        self.node.nmt.state = state

    def close(self) -> None:
        try:
            self.net.disconnect()
        finally:
            self.device.close()


@pytest.fixture(scope="module", params=MODES)
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    device = make_device(request.param)
    try:
        r = Rig(device)
    except BaseException:
        device.close()
        raise
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(autouse=True)
def fresh(request: pytest.FixtureRequest) -> Iterator[None]:
    """Every test starts from a just-reset node; device output is shown if it fails."""
    if "rig" not in request.fixturenames:
        yield
        return
    r: Rig = request.getfixturevalue("rig")
    assert r.device.running(), r.device.diagnostics()
    mark = len(r.rec)
    r.nmt("RESET")
    r.wait_bootup(mark)
    r.node.emcy.reset()
    yield
    # pytest shows teardown output only for a failing test: the device's side of it.
    sys.stderr.write(r.device.diagnostics() + "\n")


def sdo_frames(r: Rig, since: int) -> list[bytes]:
    return [bytes(m.data) for m in r.rec.on(SDO_TX, since)]


# -- boot-up, NMT, heartbeat ---------------------------------------------------------------------


def test_banner_and_first_frame_is_bootup(rig: Rig) -> None:
    assert f"generic node {NODE_ID}" in rig.banner
    assert "generic_301.eds" in rig.banner
    assert f"heartbeat {HEARTBEAT_MS} ms" in rig.banner
    first = next(m for m in rig.rec.frames if m.arbitration_id == HB)
    assert bytes(first.data) == b"\x00"


def test_nmt_states_seen_in_heartbeats_and_what_they_allow(rig: Rig) -> None:
    since = len(rig.rec)
    rig.state_in_heartbeat(0x7F, since)  # pre-operational after boot
    rig.nmt("OPERATIONAL")
    rig.state_in_heartbeat(0x05, since)
    mark = len(rig.rec)
    rig.net.sync.transmit()
    rig.barrier()
    assert len(rig.rec.on(TPDO1, mark)) == 1  # TPDO1 is type 1 in the EDS

    rig.nmt("STOPPED")
    rig.state_in_heartbeat(0x04, mark)
    mark = len(rig.rec)
    rig.net.send_message(0x600 + NODE_ID, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    rig.net.sync.transmit()
    rig.nmt("PRE-OPERATIONAL")
    rig.barrier()  # answered: SDO is back
    rig.barrier()  # ... and the first barrier's answer is recorded now
    time.sleep(0.1)
    assert len(sdo_frames(rig, mark)) in (1, 2)  # the barriers' answers only
    assert rig.rec.on(TPDO1, mark) == []  # no PDO while STOPPED
    rig.state_in_heartbeat(0x7F, mark)

    mark = len(rig.rec)
    rig.nmt("RESET COMMUNICATION")
    rig.wait_bootup(mark)
    assert rig.node.nmt.wait_for_heartbeat(2) == "PRE-OPERATIONAL"


def test_heartbeat_period_without_sync(rig: Rig) -> None:
    mark = len(rig.rec)
    time.sleep(1.2)
    stamps = [m.timestamp for m in rig.rec.on(HB, mark)]
    assert len(stamps) >= 15, stamps
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    mean = (stamps[-1] - stamps[0]) / len(gaps)
    assert abs(mean - HEARTBEAT_MS / 1e3) < 0.1 * HEARTBEAT_MS / 1e3, gaps
    assert abs(statistics.median(gaps) - HEARTBEAT_MS / 1e3) < 0.3 * HEARTBEAT_MS / 1e3, gaps


def test_event_timer_tpdo_keeps_its_period_without_sync(rig: Rig) -> None:
    rig.node.sdo[0x1801][5].raw = 100  # TPDO2 (type 255): every 100 ms
    rig.nmt("OPERATIONAL")
    rig.barrier()
    mark = len(rig.rec)
    time.sleep(1.05)
    stamps = [m.timestamp for m in rig.rec.on(TPDO2, mark)]
    assert 8 <= len(stamps) <= 12, stamps
    mean = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
    assert abs(mean - 0.100) < 0.015, stamps


# -- SDO -----------------------------------------------------------------------------------------


def test_sdo_expedited(rig: Rig) -> None:
    sdo = rig.node.sdo
    assert sdo[0x1018][2].raw == 0x00000301
    assert sdo.upload(0x1000, 0) == bytes(4)
    sdo[0x2001].raw = 0xBEEF
    assert sdo[0x2001].raw == 0xBEEF
    sdo[0x2006].raw = -2.25
    assert sdo[0x2006].raw == -2.25


def test_sdo_segmented(rig: Rig) -> None:
    sdo = rig.node.sdo
    mark = len(rig.rec)
    assert sdo.upload(0x200C, 0) == b"hello HIL"
    text = b"segmented through the emulated node"
    sdo.download(0x200C, 0, text)
    assert sdo.upload(0x200C, 0) == text
    blob = bytes(range(256)) * 3
    sdo.download(0x200D, 0, blob)
    assert sdo.upload(0x200D, 0) == blob
    commands = {data[0] >> 5 for data in sdo_frames(rig, mark)}
    assert 0 in commands and 1 in commands  # upload and download segment responses
    assert 5 not in commands and 6 not in commands  # no block transfer


def test_sdo_block_transfer(rig: Rig) -> None:
    sdo = rig.node.sdo
    mark = len(rig.rec)
    with sdo[0x200D].open("rb", block_transfer=True) as f:
        default = f.read()
    assert len(default) == 1200
    payload = bytes((i * 7 + 3) & 0xFF for i in range(2000))
    with sdo[0x200D].open("wb", size=len(payload), block_transfer=True) as f:
        f.write(payload)
    with sdo[0x200D].open("rb", block_transfer=True) as f:
        assert f.read() == payload
    answers = sdo_frames(rig, mark)
    assert any(d[0] >> 5 == 6 for d in answers)  # block upload responses
    assert any(d[0] >> 5 == 5 for d in answers)  # block download responses
    assert len(answers) >= 1200 // 7 * 2  # two uploads' worth of segments


@pytest.mark.parametrize(
    ("action", "code"),
    [
        pytest.param(lambda s: s.upload(0x3000, 0), 0x06020000, id="no-object"),
        pytest.param(lambda s: s.upload(0x1018, 9), 0x06090011, id="no-sub-index"),
        pytest.param(lambda s: s.download(0x2007, 0, bytes(4)), 0x06010002, id="read-only"),
        pytest.param(lambda s: s.download(0x2009, 0, bytes(4)), 0x06010002, id="const"),
        pytest.param(lambda s: s.upload(0x2008, 0), 0x06010001, id="write-only"),
        pytest.param(lambda s: s.download(0x200A, 0, struct.pack("<H", 5)), 0x06090032,
                     id="value-too-low"),
        pytest.param(lambda s: s.download(0x200A, 0, struct.pack("<H", 2000)), 0x06090031,
                     id="value-too-high"),
        pytest.param(lambda s: s.download(0x2014, 0, b"\x02"), 0x06090030, id="value-range"),
        pytest.param(lambda s: s.download(0x2001, 0, bytes(4)), 0x06070010, id="length"),
    ],
)
def test_sdo_aborts(rig: Rig, action: Callable[[Any], Any], code: int) -> None:
    before = rig.node.sdo.upload(0x200A, 0)
    with pytest.raises(canopen.SdoAbortedError) as err:
        action(rig.node.sdo)
    assert err.value.code == code
    assert rig.node.sdo.upload(0x200A, 0) == before  # nothing was stored


# -- PDOs ----------------------------------------------------------------------------------------


def test_tpdo_remap_with_canopen_and_frames_on_sync(rig: Rig) -> None:
    rig.node.tpdo.read()
    tpdo = rig.node.tpdo[3]
    assert not tpdo.enabled and tpdo.map == []
    tpdo.clear()
    tpdo.add_variable(0x2001)
    tpdo.add_variable(0x2005)
    tpdo.add_variable(0x2000)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    rig.node.tpdo.read()  # read back what the device now holds
    assert [(v.index, v.length) for v in rig.node.tpdo[3].map] == [
        (0x2001, 16), (0x2005, 32), (0x2000, 8)]
    assert rig.node.tpdo[3].enabled and rig.node.tpdo[3].cob_id == TPDO3
    rig.node.sdo[0x2005].raw = -123456
    rig.nmt("OPERATIONAL")
    rig.barrier()
    mark = len(rig.rec)
    rig.net.sync.transmit()
    rig.barrier()
    frames = rig.rec.on(TPDO3, mark)
    assert [bytes(m.data) for m in frames] == [struct.pack("<HiB", 0x1234, -123456, 0x12)]
    wait_for(lambda: rig.node.tpdo[3]["Test INTEGER32"].raw == -123456)


def test_sync_types_1_and_3(rig: Rig) -> None:
    rig.node.sdo[0x1801][2].raw = 3  # TPDO2 every 3rd SYNC; TPDO1 is type 1
    rig.nmt("OPERATIONAL")
    rig.barrier()
    pattern = []
    for _ in range(9):
        mark = len(rig.rec)
        rig.net.sync.transmit()
        rig.barrier()
        pattern.append(tuple(m.arbitration_id for m in rig.rec.frames[mark:]
                             if m.arbitration_id in (TPDO1, TPDO2)))
    assert pattern == [(TPDO1,), (TPDO1,), (TPDO1, TPDO2)] * 3


def test_rpdo_written_by_canopen(rig: Rig) -> None:
    rig.node.rpdo.read()
    rpdo = rig.node.rpdo[1]
    rig.nmt("OPERATIONAL")
    rig.barrier()
    rpdo["Test UNSIGNED16"].raw = 0x5555
    rpdo["Test UNSIGNED32"].raw = 0x66666666
    rpdo.transmit()
    assert rig.node.sdo[0x2001].raw == 0x5555
    assert rig.node.sdo[0x2002].raw == 0x66666666


# -- EMCY ----------------------------------------------------------------------------------------


def test_emcy_on_heartbeat_consumer_loss_and_reset(rig: Rig) -> None:
    peer = 9
    rig.node.sdo[0x1016][1].raw = (peer << 16) | 150  # watch node 9, 150 ms
    rig.nmt("OPERATIONAL")
    for _ in range(4):
        rig.net.send_message(0x700 + peer, b"\x05")
        time.sleep(0.05)
    mark = len(rig.rec)
    emcy = wait_emcy(rig.node, 0x8130, timeout=3.0)  # the peer went silent
    assert emcy.register & 0x10  # communication error
    assert emcy.data[0] == peer
    rig.state_in_heartbeat(0x7F, mark)  # 0x1029:1 = 0: OPERATIONAL → PRE-OPERATIONAL
    assert rig.node.sdo[0x1001].raw & 0x10
    rig.net.send_message(0x700 + peer, b"\x05")  # heard again: error reset
    wait_for(lambda: rig.node.emcy.log[-1].code == 0x0000, 3.0)
    assert rig.node.emcy.active == []


# -- shutdown and bad input ----------------------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
def test_shutdown_is_clean_and_verbose_log(mode: str, tmp_path: Any) -> None:
    log = tmp_path / "frames.log"
    before = set(threading.enumerate())
    device = make_device(mode, "-v", "--log", str(log))
    try:
        device.start()
        wait_banner(device)
        wait_for(lambda: any("boot-up" in ln for ln in device.lines), 5.0)
        rc = device.stop("SIGINT")
        assert rc == 0, device.diagnostics()
        assert any(ln.startswith("hil device: stopped") for ln in device.lines)
        assert "HB node 5: boot-up" in log.read_text()
    finally:
        device.close()
    if mode == "in-process":
        wait_for(lambda: set(threading.enumerate()) <= before, 3.0)


def test_sigterm_ends_the_process_with_0() -> None:
    device = ProcessDevice()
    try:
        device.start()
        wait_banner(device)
        assert device.stop("SIGTERM") == 0, device.diagnostics()
    finally:
        device.close()


@pytest.mark.parametrize(
    ("extra", "expect"),
    [
        (["--node-id", "0"], "--node-id: expected a node id 1..127, got 0"),
        (["--node-id", "128"], "--node-id: expected a node id 1..127, got 128"),
        (["--node-id", "5", "--eds", "/no/such.eds"], "--eds /no/such.eds: does not exist"),
        (["--node-id", "5", "--heartbeat", "70000"], "--heartbeat: expected 0..65535"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    extra: list[str], expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = build_parser().parse_args(["device", "generic", *extra, "-i", "virtual", "-c", "x"])
    assert device_command.run(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil device: error: ") and expect in err[0], err


def test_bad_eds_through_the_command_line(tmp_path: Any) -> None:
    bad = tmp_path / "bad.eds"
    bad.write_text("not an EDS\n")
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "device", "generic", "--node-id", "5", "--eds",
         str(bad), "-i", "virtual", "-c", "x"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--eds {bad}: not a readable CiA 306 EDS file" in lines[0], lines
    assert proc.stdout == ""


def test_node_code_exception_is_exit_1(monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Node code that raises (here its NMT hook) does not stop the device; it is named when
    the device stops, and the exit code is 1 (docs/cli.md "Exit codes")."""
    import can

    from hil.canopen.nmt import NmtState
    from hil.canopen.node import EmulatedNode

    def broken(self: EmulatedNode, old: Any, new: Any) -> None:
        if new is NmtState.OPERATIONAL:  # not at the power-on boot: at the NMT start
            raise RuntimeError("node bug")

    monkeypatch.setattr(EmulatedNode, "on_nmt_state", broken)
    device = _ThreadDevice(["device", "generic", "--node-id", "5", "--heartbeat", "20"])
    device.start()
    try:
        wait_banner(device)
        with can.Bus(**device.bus_kwargs) as bus:
            bus.send(can.Message(arbitration_id=0x000, data=b"\x01\x05", is_extended_id=False))
            # the state is set before the hook runs: an operational heartbeat means it ran
            wait_for(lambda: (m := bus.recv(0.5)) is not None and m.arbitration_id == 0x705
                     and bytes(m.data) == b"\x05", 10.0)
        assert device.stop() == 1
        assert "exception(s) in node code; first:" in capsys.readouterr().err
    finally:
        device.close()
