"""TPDO/RPDO engines of EmulatedNode: remapping, SYNC patterns, events, RPDO length, SYNC."""

from __future__ import annotations

import itertools
import struct
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from canopen.sdo.exceptions import SdoAbortedError
from manual_rig import ManualNodeRig
from node_rig import NODE_ID, ManualRig, MasterRig, wait_emcy, wait_for
from small_eds import write_eds

from hil.canopen.decode import decode_frame
from hil.canopen.loop import ExpectedResponses
from hil.canopen.node import EmulatedNode
from hil.canopen.sdo_abort import SdoAbort

TPDO1, TPDO2, TPDO3 = (0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID)
RPDO1 = 0x200 + NODE_ID
EMCY = 0x80 + NODE_ID
INVALID = 0x80000000


@pytest.fixture
def rig() -> Iterator[MasterRig]:
    r = MasterRig(tag="pdo")
    r.boot()
    yield r
    r.close()


def aborted(fn: Callable[[], object]) -> int:
    with pytest.raises(SdoAbortedError) as err:
        fn()
    return err.value.code


def sdo_set(rig: MasterRig, index: int, sub: int, value: int) -> None:
    rig.remote.sdo[index][sub].raw = value


def write(node: EmulatedNode, index: int, sub: int, value: int) -> None:
    """SDO-style write through the node's ObjectAccess (manual rigs)."""
    size = node.od.size_of(index, sub)
    assert size is not None
    node.write(index, sub, value.to_bytes(size, "little", signed=value < 0))


def manual_operational(tag: str) -> ManualRig:
    rig = ManualRig(tag=tag)
    rig.node.power_on()
    rig.nmt(0x01)
    return rig


# -- remapping through canopen's master -------------------------------------------------------


def test_remap_with_canopen_and_the_frames_on_sync(rig: MasterRig) -> None:
    rig.remote.tpdo.read()
    tpdo = rig.remote.tpdo[1]
    assert [v.index for v in tpdo.map] == [0x2007, 0x2001]
    tpdo.clear()
    tpdo.add_variable(0x2005)
    tpdo.add_variable(0x2004)
    tpdo.add_variable(0x2000)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    assert [(f.index, f.bit_length) for f in rig.node.pdo_layout(TPDO1) or []] == [
        (0x2005, 32),
        (0x2004, 16),
        (0x2000, 8),
    ]
    rig.remote.sdo[0x2005].raw = -123456
    rig.remote.nmt.state = "OPERATIONAL"
    rig.barrier()
    since = len(rig.sent)
    rig.net.sync.transmit()
    wait_for(lambda: tpdo["Test INTEGER32"].raw == -123456)
    assert tpdo["Test INTEGER16"].raw == -1000
    assert tpdo["Test UNSIGNED8"].raw == 0x12
    frames = rig.sent_on(TPDO1, since)
    assert [bytes(m.data) for m in frames] == [struct.pack("<ihB", -123456, -1000, 0x12)]


def test_every_remap_abort_code(rig: MasterRig) -> None:
    assert aborted(lambda: sdo_set(rig, 0x1A00, 0, 0)) == 0x06040043  # PDO still valid
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x20000008)) == 0x06040043
    assert aborted(lambda: sdo_set(rig, 0x1800, 1, 0x190 + NODE_ID)) == 0x06090030
    assert aborted(lambda: sdo_set(rig, 0x1800, 3, 10)) == 0x06090030  # inhibit while valid
    assert aborted(lambda: sdo_set(rig, 0x1800, 6, 2)) == 0x06090030  # start value too
    sdo_set(rig, 0x1800, 2, 5)  # transmission type may change while valid
    for bad_type in (241, 251, 252, 253):
        assert aborted(lambda t=bad_type: sdo_set(rig, 0x1800, 2, t)) == 0x06090030
    sdo_set(rig, 0x1800, 1, INVALID | TPDO1)
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x20000008)) == 0x08000022  # count ≠ 0
    sdo_set(rig, 0x1A00, 0, 0)
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x200F0020)) == 0x06040041  # PDOMapping=0
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x30000020)) == 0x06020000  # no object
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x200E0520)) == 0x06090011  # no sub-index
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x20080020)) == 0x06040041  # write-only
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x00050008)) == 0x06040041  # dummy in TPDO
    assert aborted(lambda: sdo_set(rig, 0x1A00, 1, 0x200C0008)) == 0x06040041  # VISIBLE_STRING
    sdo_set(rig, 0x1A00, 1, 0x20010020)  # wrong length: found when the count is written
    assert aborted(lambda: sdo_set(rig, 0x1A00, 0, 1)) == 0x06040043
    sdo_set(rig, 0x1A00, 1, 0x20120040)  # UNSIGNED64
    sdo_set(rig, 0x1A00, 2, 0x20000008)
    assert aborted(lambda: sdo_set(rig, 0x1A00, 0, 2)) == 0x06040042  # 72 bits
    assert aborted(lambda: sdo_set(rig, 0x1800, 1, 0x705)) == 0x06090030  # restricted id
    assert aborted(lambda: sdo_set(rig, 0x1800, 1, 0x20000000 | TPDO1)) == 0x06090030  # 29-bit
    sdo_set(rig, 0x1A00, 0, 1)
    sdo_set(rig, 0x1800, 1, 0x190 + NODE_ID)  # new CAN-ID, valid again
    assert rig.node.pdo_layout(0x190 + NODE_ID)[0].index == 0x2012  # type: ignore[index]
    assert rig.node.pdo_layout(TPDO1) is None
    # RPDO side: read-only objects cannot be received, dummies can
    sdo_set(rig, 0x1400, 1, INVALID | RPDO1)
    sdo_set(rig, 0x1600, 0, 0)
    assert aborted(lambda: sdo_set(rig, 0x1600, 1, 0x20070020)) == 0x06040041
    sdo_set(rig, 0x1600, 1, 0x00050008)
    sdo_set(rig, 0x1600, 2, 0x20020020)
    sdo_set(rig, 0x1600, 0, 2)
    sdo_set(rig, 0x1400, 1, RPDO1)
    assert [f.index for f in rig.node.pdo_layout(RPDO1) or []] == [0x0005, 0x2002]


# -- SYNC-driven TPDOs -----------------------------------------------------------------------


def test_sync_types_1_and_3_frames_per_sync(rig: MasterRig) -> None:
    sdo_set(rig, 0x1801, 2, 3)  # TPDO2: every 3rd SYNC (TPDO1 is type 1 in the EDS)
    rig.remote.nmt.state = "OPERATIONAL"
    rig.barrier()
    pattern = []
    for _ in range(9):
        since = len(rig.sent)
        rig.net.sync.transmit()
        rig.barrier()
        pattern.append(tuple(m.arbitration_id for m in rig.sent[since:]))
    assert pattern == [(TPDO1,), (TPDO1,), (TPDO1, TPDO2)] * 3


def test_no_pdo_outside_operational(rig: MasterRig) -> None:
    since = len(rig.sent)
    rig.net.sync.transmit()
    rig.net.send_message(RPDO1, struct.pack("<HL", 0x5555, 0x66666666))
    rig.barrier()
    assert rig.sent[since:] == []
    assert rig.remote.sdo[0x2001].raw == 0x1234
    rig.remote.nmt.state = "STOPPED"
    rig.barrier()
    since = len(rig.sent)
    rig.net.sync.transmit()
    rig.barrier()
    assert rig.sent[since:] == []


def test_node_as_sync_producer_with_counter_and_start_value() -> None:
    rig = manual_operational("sync")
    try:
        node = rig.node
        write(node, 0x1800, 1, INVALID | TPDO1)
        write(node, 0x1800, 2, 2)
        write(node, 0x1800, 6, 3)  # first at counter 3, then every 2nd SYNC
        write(node, 0x1800, 1, TPDO1)
        write(node, 0x1019, 0, 5)
        write(node, 0x1006, 0, 10_000)
        write(node, 0x1005, 0, 0x40000080)
        out = rig.advance(100_000)
        syncs = [m for m in out if m.arbitration_id == 0x80]
        assert [round(m.timestamp * 1e6) for m in syncs] == list(range(10_000, 100_001, 10_000))
        assert [m.data[0] for m in syncs] == [1, 2, 3, 4, 5, 1, 2, 3, 4, 5]
        counters_with_tpdo = [
            out[i - 1].data[0] for i, m in enumerate(out) if m.arbitration_id == TPDO1
        ]
        assert counters_with_tpdo == [3, 5, 2, 4]
        with pytest.raises(SdoAbort) as err:
            write(node, 0x1019, 0, 7)  # period set: counter may not change
        assert err.value.code == 0x08000022
        with pytest.raises(SdoAbort) as err:
            write(node, 0x1005, 0, 0x40000081)  # CAN-ID change while producing
        assert err.value.code == 0x06090030
        write(node, 0x1006, 0, 0)  # stops the producer
        assert [m for m in rig.advance(50_000) if m.arbitration_id == 0x80] == []
    finally:
        rig.close()


def test_acyclic_synchronous_type_0() -> None:
    rig = manual_operational("type0")
    try:
        node = rig.node
        write(node, 0x1800, 2, 0)
        ids = lambda frames: [m.arbitration_id for m in frames]  # noqa: E731
        assert ids(rig.inject(0x80)) == [TPDO1]  # first SYNC after start
        assert ids(rig.inject(0x80)) == []  # nothing changed
        node.od_set_by_device(0x2001, 0, 0x0BAD)
        assert rig.advance(5_000) == []  # not before the SYNC
        assert [bytes(m.data)[4:] for m in rig.inject(0x80)] == [b"\xad\x0b"]
        node.tpdo_event(1)
        assert ids(rig.inject(0x80)) == [TPDO1]  # an event counts too
        assert ids(rig.inject(0x80)) == []
    finally:
        rig.close()


# -- event-driven TPDOs ----------------------------------------------------------------------


def test_event_tpdo_inhibit_and_event_timer() -> None:
    rig = ManualRig(tag="event")
    try:
        node = rig.node
        node.power_on()
        write(node, 0x1801, 1, INVALID | TPDO2)  # TPDO2: 0x2005, 0x2006, type 255
        write(node, 0x1801, 3, 50)  # inhibit 5 ms
        write(node, 0x1801, 5, 20)  # event timer 20 ms
        write(node, 0x1801, 1, TPDO2)
        rig.advance(1_000)
        times = lambda frames: [  # noqa: E731
            round(m.timestamp * 1e6) for m in frames if m.arbitration_id == TPDO2
        ]
        assert times(rig.nmt(0x01)) == [1_000]  # sent on entering OPERATIONAL
        rig.advance(1_000)
        node.od_set_by_device(0x2005, 0, 7)  # during inhibit: held back until 6 ms
        node.od_set_by_device(0x2005, 0, 8)  # merged with the one held back
        node.od_set_by_device(0x2001, 0, 9)  # not mapped in TPDO2: no event
        out = rig.advance(60_000)
        assert times(out) == [6_000, 26_000, 46_000]  # event timer restarts at each send
        assert struct.unpack("<if", out[0].data)[0] == 8
        node.od_set_by_device(0x2005, 0, 8)  # unchanged value: no event
        before = len(rig.sent)
        node.tpdo_event(2)  # explicit event at 62 ms
        rig.advance(30_000)
        out = rig.sent[before:]
        assert times(out) == [62_000, 82_000]
        write(node, 0x1801, 5, 0)  # live: event timer off
        assert times(rig.advance(100_000)) == []
    finally:
        rig.close()


def test_event_timer_through_canopen(rig: MasterRig) -> None:
    tpdo = rig.remote.tpdo[2]
    tpdo.read()
    tpdo.event_timer = 15
    tpdo.inhibit_time = 20  # 2 ms
    tpdo.save()
    rig.remote.nmt.state = "OPERATIONAL"
    wait_for(lambda: len(rig.sent_on(TPDO2)) >= 5)
    stamps = [m.timestamp for m in rig.sent_on(TPDO2)][:5]
    assert {round((b - a) * 1e6) for a, b in itertools.pairwise(stamps)} == {15_000}
    wait_for(lambda: tpdo["Test REAL32"].raw == 1.5)


def test_freeze_tpdos_repeats_old_data_or_silences() -> None:
    rig = manual_operational("freeze")
    try:
        node = rig.node
        node.freeze_tpdos(True)
        node.od_set_by_device(0x2001, 0, 0x0101)
        assert [bytes(m.data)[4:] for m in rig.inject(0x80)] == [b"\x34\x12"]
        node.freeze_tpdos(True, silent=True)
        assert rig.inject(0x80) == []
        node.freeze_tpdos(False)
        assert [bytes(m.data)[4:] for m in rig.inject(0x80)] == [b"\x01\x01"]
    finally:
        rig.close()


# -- RPDOs -------------------------------------------------------------------------------------


class RpdoLog(EmulatedNode):
    """Records RPDO arrivals; refuses 0x2002 = 0xDEADBEEF like a device would."""

    rpdo_log: list[int]

    def on_rpdo(self, number: int) -> None:
        self.rpdo_log = [*getattr(self, "rpdo_log", []), number]

    def on_od_write(self, index: int, sub: int, value: object) -> None:
        if (index, sub, value) == (0x2002, 0, 0xDEADBEEF):
            raise SdoAbort(0x08000020)


def test_rpdo_short_frame_gives_emcy_8210_and_leaves_the_od() -> None:
    rig = MasterRig(RpdoLog, tag="rpdo")
    try:
        rig.boot()
        rig.remote.nmt.state = "OPERATIONAL"
        rig.net.send_message(RPDO1, struct.pack("<HH", 0x5555, 0x6666))  # 4 of 6 bytes
        emcy = wait_emcy(rig.remote, 0x8210)
        assert emcy.register == 0x11
        assert rig.remote.sdo[0x2001].raw == 0x1234
        assert rig.remote.sdo[0x2002].raw == 0x12345678
        assert getattr(rig.node, "rpdo_log", []) == []
        rig.net.send_message(RPDO1, struct.pack("<HLH", 0x5555, 0x66666666, 0x7777))  # longer
        wait_for(lambda: rig.remote.emcy.log[-1].code == 0)  # a good frame resets 0x8210
        assert rig.remote.sdo[0x2001].raw == 0x5555
        assert rig.remote.sdo[0x2002].raw == 0x66666666
        rig.net.send_message(RPDO1, struct.pack("<HL", 0x7777, 0xDEADBEEF))
        rig.barrier()
        assert rig.remote.sdo[0x2001].raw == 0x7777  # the refused field alone is skipped
        assert rig.remote.sdo[0x2002].raw == 0x66666666
        assert rig.node.rpdo_log == [1, 1]  # type: ignore[attr-defined]
    finally:
        rig.close()


def test_synchronous_rpdo_applies_at_the_next_sync_before_tpdos() -> None:
    rig = manual_operational("rsync")
    try:
        node = rig.node
        write(node, 0x1400, 2, 1)
        write(node, 0x1800, 1, INVALID | TPDO1)
        write(node, 0x1A00, 0, 0)
        write(node, 0x1A00, 1, 0x20010010)
        write(node, 0x1A00, 0, 1)
        write(node, 0x1800, 1, TPDO1)
        rig.inject(RPDO1, struct.pack("<HL", 0x1111, 1))
        rig.inject(RPDO1, struct.pack("<HL", 0x2222, 2))  # latest frame wins
        assert node.od.get(0x2001, 0) == 0x1234
        out = rig.inject(0x80)
        assert node.od.get(0x2001, 0) == 0x2222
        assert [bytes(m.data) for m in out] == [b"\x22\x22"]  # TPDO sampled after the RPDO
    finally:
        rig.close()


def test_rpdo_subscription_follows_cob_id_changes() -> None:
    rig = manual_operational("rcob")
    try:
        node = rig.node
        write(node, 0x1400, 1, INVALID | RPDO1)
        write(node, 0x1400, 1, 0x222)
        rig.inject(RPDO1, struct.pack("<HL", 0x1111, 1))
        assert node.od.get(0x2001, 0) == 0x1234
        rig.inject(0x222, struct.pack("<HL", 0x3333, 3))
        assert node.od.get(0x2001, 0) == 0x3333
        assert node.pdo_layout(0x222) is not None and node.pdo_layout(RPDO1) is None
    finally:
        rig.close()


def test_rpdo_range_limits_hold() -> None:
    rig = manual_operational("rrange")
    try:
        node = rig.node
        write(node, 0x1401, 1, INVALID | (0x300 + NODE_ID))
        write(node, 0x1601, 0, 0)
        write(node, 0x1601, 1, 0x200A0010)  # range 10..1000
        write(node, 0x1601, 0, 1)
        write(node, 0x1401, 1, 0x300 + NODE_ID)
        rig.inject(0x300 + NODE_ID, struct.pack("<H", 5000))
        assert node.od.get(0x200A, 0) == 100
        rig.inject(0x300 + NODE_ID, struct.pack("<H", 999))
        assert node.od.get(0x200A, 0) == 999
    finally:
        rig.close()


def test_lockstep_with_the_node_as_sync_producer() -> None:
    rig = manual_operational("lock")
    try:
        node = rig.node
        write(node, 0x1801, 2, 1)  # TPDO2 synchronous as well
        write(node, 0x1006, 0, 4_000)
        write(node, 0x1005, 0, 0x40000080)
        expected = ExpectedResponses({TPDO1, TPDO2})
        result = rig.loop.run_lockstep(rig.hub, expected, cycles=200, timeout_s=0.5)
        assert (result.cycles, result.timeouts) == (200, 0)
        assert result.bench_time_us == 200 * 4_000
        assert node.tpdos[1].sent == node.tpdos[2].sent - 1 == 200  # TPDO2 also sent at start
    finally:
        rig.close()


def test_pdo_layout_feeds_the_decoder() -> None:
    rig = manual_operational("decode")
    try:
        (frame,) = rig.inject(0x80)
        decoded = decode_frame(frame, rig.node.pdo_layout)
        assert decoded.kind == "TPDO1"
        assert decoded.fields["values"] == {
            "Test read-only UNSIGNED32": 0xCAFEF00D,
            "Test UNSIGNED16": 0x1234,
        }
    finally:
        rig.close()


# -- a default mapping naming objects the EDS lacks -------------------------------------


def _pdo_sections(comm: int, mapping: int, cob: str) -> str:
    """One PDO (comm record with COB-ID and type 1, one mapping entry 0x6040:00 16 bits,
    an object the EDS does not define: canopen's sample.eds maps it so)."""
    return textwrap.dedent(f"""
        [{comm:04X}]
        ParameterName=PDO communication parameter
        ObjectType=0x9
        SubNumber=3

        [{comm:04X}sub0]
        ParameterName=Highest sub-index supported
        ObjectType=0x7
        DataType=0x0005
        AccessType=ro
        DefaultValue=2
        PDOMapping=0

        [{comm:04X}sub1]
        ParameterName=COB-ID
        ObjectType=0x7
        DataType=0x0007
        AccessType=rw
        DefaultValue={cob}
        PDOMapping=0

        [{comm:04X}sub2]
        ParameterName=Transmission type
        ObjectType=0x7
        DataType=0x0005
        AccessType=rw
        DefaultValue=1
        PDOMapping=0

        [{mapping:04X}]
        ParameterName=PDO mapping parameter
        ObjectType=0x9
        SubNumber=2

        [{mapping:04X}sub0]
        ParameterName=Number of mapped objects
        ObjectType=0x7
        DataType=0x0005
        AccessType=rw
        DefaultValue=1
        PDOMapping=0

        [{mapping:04X}sub1]
        ParameterName=Mapping entry 1
        ObjectType=0x7
        DataType=0x0007
        AccessType=rw
        DefaultValue=0x60400010
        PDOMapping=0
        """)


def test_default_mapping_of_missing_objects_marks_the_pdo_invalid(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Not 0-byte frames: COB-ID bit 31 set at load, the warning says so, and the PDO
    stays invalid until remapped (setting it valid first is refused)."""
    eds = write_eds(tmp_path, _pdo_sections(0x1800, 0x1A00, "$NODEID+0x180")
                    + _pdo_sections(0x1400, 0x1600, "$NODEID+0x200"))
    rig = ManualNodeRig(lambda hub, clock: EmulatedNode(eds, NODE_ID, hub, clock), tag="pm")
    try:
        with caplog.at_level("WARNING"):
            rig.node.power_on()
        for comm, cob, kind in ((0x1800, TPDO1, "TPDO"), (0x1400, RPDO1, "RPDO")):
            assert rig.read(comm, 1) == INVALID | cob
            assert any(f"{kind} 1 marked invalid (0x{comm:04X}:01 bit 31 set)" in r.message
                       for r in caplog.records), caplog.text
        rig.nmt(0x01)  # OPERATIONAL
        sent = rig.sync() + rig.sync()
        assert [m for m in sent if m.arbitration_id == TPDO1] == []
        with pytest.raises(SdoAbort) as info:
            rig.write(0x1800, 1, TPDO1)
        assert info.value.code == 0x06040043
        rig.write(0x1A00, 0, 0)  # remap to nothing mapped, then it may be valid again
        rig.write(0x1800, 1, TPDO1)
        frames = [m for m in rig.sync() if m.arbitration_id == TPDO1]
        assert [bytes(m.data) for m in frames] == [b""]
    finally:
        rig.close()
