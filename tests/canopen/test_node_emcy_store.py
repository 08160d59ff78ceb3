"""EMCY producer (0x1001, 0x1003, 0x1014, 0x1015) and 0x1010/0x1011 with a ParameterStore."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import ClassVar

import pytest
from canopen.sdo.exceptions import SdoAbortedError
from manual_rig import ManualNodeRig
from node_rig import NODE_ID, ManualRig, MasterRig, wait_emcy, wait_for
from small_eds import write_eds

from hil.canopen.node import EmulatedNode
from hil.canopen.store import ParamArea, ParameterStore

EMCY = 0x80 + NODE_ID
SAVE = 0x65766173
LOAD = 0x64616F6C


@pytest.fixture
def rig() -> Iterator[MasterRig]:
    r = MasterRig(tag="emcy")
    r.boot()
    yield r
    r.close()


def aborted(fn: object) -> int:
    """The abort code an SDO access raised."""
    with pytest.raises(SdoAbortedError) as err:
        fn()  # type: ignore[operator]
    return err.value.code


# -- EMCY -------------------------------------------------------------------------------


def test_emcy_frame_history_and_reset(rig: MasterRig) -> None:
    rig.call(lambda: rig.node.raise_error(0x8611, 0x20, bytes((0x56, 1, 2, 3, 4))))
    first = wait_emcy(rig.remote, 0x8611)
    assert first.register == 0x21
    assert first.data == bytes((0x56, 1, 2, 3, 4))  # Elmo's error code in frame byte 3
    rig.call(lambda: rig.node.raise_error(0x4310, 0x08))
    wait_emcy(rig.remote, 0x4310)
    assert rig.remote.sdo[0x1001].raw == 0x29
    history = rig.remote.sdo[0x1003]
    assert history[0].raw == 2
    assert history[1].raw == 0x4310  # newest first
    assert history[2].raw == (0x0156 << 16) | 0x8611  # manufacturer bytes 0-1 as info
    rig.call(lambda: rig.node.raise_error(0x4310, 0x08))  # already active: no new frame
    rig.call(lambda: rig.node.clear_error(0x8611))
    rig.barrier()
    assert [m.data[0] | m.data[1] << 8 for m in rig.sent_on(EMCY)] == [0x8611, 0x4310]
    assert rig.remote.sdo[0x1001].raw == 0x09
    rig.call(lambda: rig.node.clear_error(0x4310))
    wait_for(lambda: rig.remote.emcy.log[-1].code == 0)
    assert rig.remote.emcy.log[-1].register == 0
    assert rig.remote.emcy.active == []
    assert rig.remote.sdo[0x1003][0].raw == 2  # history outlives the errors


def test_history_clear_only_by_zero(rig: MasterRig) -> None:
    for code in (0x3120, 0x3310, 0x7121):
        rig.call(lambda c=code: rig.node.force_emcy(c))
    assert rig.remote.sdo[0x1003][0].raw == 3
    assert aborted(lambda: setattr(rig.remote.sdo[0x1003][0], "raw", 1)) == 0x06090030
    assert aborted(lambda: setattr(rig.remote.sdo[0x1003][1], "raw", 0)) == 0x06010002
    rig.remote.sdo[0x1003][0].raw = 0
    assert rig.remote.sdo[0x1003][0].raw == 0
    assert rig.remote.sdo[0x1003][1].raw == 0
    assert rig.remote.sdo[0x1001].raw == 0x01  # clearing the history clears no error


def test_history_keeps_the_newest_eight(rig: MasterRig) -> None:
    for k in range(10):
        rig.call(lambda k=k: rig.node.force_emcy(0x1000 + k))
    assert rig.remote.sdo[0x1003][0].raw == 8
    assert [rig.remote.sdo[0x1003][s].raw for s in (1, 8)] == [0x1009, 0x1002]


_HISTORY_DEFAULT_3 = """\
    [1003]
    ParameterName=Pre-defined error field
    ObjectType=0x8
    SubNumber=3

    [1003sub0]
    ParameterName=Number of errors
    ObjectType=0x7
    DataType=0x0005
    AccessType=rw
    DefaultValue=3
    PDOMapping=0

    [1003sub1]
    ParameterName=Pre-defined error field_1
    ObjectType=0x7
    DataType=0x0007
    AccessType=ro
    DefaultValue=0x1234
    PDOMapping=0

    [1003sub2]
    ParameterName=Pre-defined error field_2
    ObjectType=0x7
    DataType=0x0007
    AccessType=ro
    DefaultValue=0
    PDOMapping=0
    """


def test_history_is_empty_after_power_on_and_reset_node_whatever_the_eds_default(
    tmp_path: Path,
) -> None:
    """canopen's sample.eds gives 0x1003:0 DefaultValue=3: the count still starts at 0, and
    reset node empties it again; reset communication keeps what was logged."""
    eds = write_eds(tmp_path, _HISTORY_DEFAULT_3)
    rig = ManualNodeRig(lambda hub, clock: EmulatedNode(eds, NODE_ID, hub, clock), tag="h3")
    try:
        rig.node.power_on()
        assert (rig.read(0x1003, 0), rig.read(0x1003, 1)) == (0, 0)
        rig.node.raise_error(0x8611, 0x20)
        rig.nmt(0x82)  # reset communication: the history stays
        assert (rig.read(0x1003, 0), rig.read(0x1003, 1)) == (1, 0x8611)
        rig.nmt(0x81)  # reset node: empty again
        assert (rig.read(0x1003, 0), rig.read(0x1003, 1)) == (0, 0)
        rig.node.raise_error(0x8611, 0x20)
        rig.node.power_cycle()
        assert (rig.read(0x1003, 0), rig.read(0x1003, 1)) == (0, 0)
    finally:
        rig.close()


def test_emcy_cob_id_rules(rig: MasterRig) -> None:
    cob = rig.remote.sdo[0x1014]
    assert cob.raw == EMCY
    assert aborted(lambda: setattr(cob, "raw", 0x90 + NODE_ID)) == 0x06090030
    cob.raw = 0x80000000 | EMCY  # disabled
    rig.call(lambda: rig.node.force_emcy(0x5000))
    cob.raw = 0x90 + NODE_ID  # new identifier while invalid → valid again
    rig.call(lambda: rig.node.force_emcy(0x5001))
    rig.barrier()
    assert rig.sent_on(EMCY) == []
    assert [bytes(m.data[:2]) for m in rig.sent_on(0x90 + NODE_ID)] == [b"\x01\x50"]


def test_emcy_inhibit_holds_frames_back_without_losing_them() -> None:
    rig = ManualRig(tag="emcyi")
    try:
        node = rig.node
        node.power_on()
        node.write(0x1015, 0, (100).to_bytes(2, "little"))  # 10 ms
        rig.advance(1_000)
        node.raise_error(0x2340, 0x02)
        node.raise_error(0x3310, 0x04)
        node.clear_error(0x2340)
        node.clear_error(0x3310)
        assert [m.timestamp for m in rig.sent] == [0.0, 0.001]  # boot-up, first EMCY
        out = rig.advance(30_000)
        assert [(round(m.timestamp * 1e6), m.data.hex()) for m in out] == [
            (11_000, "1033070000000000"),  # register as it was when 0x3310 was raised
            (21_000, "0000000000000000"),  # error reset, after another inhibit time
        ]
    finally:
        rig.close()


def test_no_emcy_while_stopped() -> None:
    rig = ManualRig(tag="emcys")
    try:
        rig.node.power_on()
        rig.nmt(0x02)
        rig.node.raise_error(0x8611, 0x20)
        assert [m.arbitration_id for m in rig.sent] == [0x700 + NODE_ID]
        assert rig.node.od.get(0x1001, 0) == 0x21
        assert rig.node.od.get(0x1003, 0) == 1
    finally:
        rig.close()


# -- 0x1010 / 0x1011 -----------------------------------------------------------------------


def test_store_signature_and_read_value(rig: MasterRig) -> None:
    assert rig.remote.sdo[0x1010][1].raw == 1  # device saves on command
    assert aborted(lambda: setattr(rig.remote.sdo[0x1010][1], "raw", LOAD)) == 0x08000020
    assert aborted(lambda: setattr(rig.remote.sdo[0x1011][1], "raw", SAVE)) == 0x08000020
    rig.remote.sdo[0x1010][1].raw = SAVE
    assert rig.remote.sdo[0x1010][1].raw == 1


def test_save_all_survives_reset_node_and_restore_defaults(rig: MasterRig) -> None:
    rig.remote.sdo[0x2001].raw = 0x4321
    rig.remote.sdo[0x1017].raw = 40
    rig.remote.sdo[0x1010][1].raw = SAVE
    rig.remote.sdo[0x2001].raw = 0x1111  # not saved
    rig.remote.nmt.state = "RESET"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.remote.sdo[0x2001].raw == 0x4321
    assert rig.remote.sdo[0x1017].raw == 40
    rig.remote.sdo[0x1011][1].raw = LOAD
    assert rig.remote.sdo[0x2001].raw == 0x4321  # restore acts at the next reset
    rig.remote.nmt.state = "RESET"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.remote.sdo[0x2001].raw == 0x1234
    assert rig.remote.sdo[0x1017].raw == 0


def test_save_areas_apart(rig: MasterRig) -> None:
    rig.remote.sdo[0x2001].raw = 0x4321
    rig.remote.sdo[0x1017].raw = 40
    rig.remote.sdo[0x1010][2].raw = SAVE  # communication only
    rig.remote.nmt.state = "RESET"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.remote.sdo[0x2001].raw == 0x1234
    assert rig.remote.sdo[0x1017].raw == 40
    rig.remote.sdo[0x2001].raw = 0x4321
    rig.remote.sdo[0x1010][3].raw = SAVE  # application only
    rig.remote.sdo[0x1011][2].raw = LOAD  # communication back to defaults
    rig.remote.nmt.state = "RESET"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.remote.sdo[0x2001].raw == 0x4321
    assert rig.remote.sdo[0x1017].raw == 0


def test_saved_pdo_mapping_and_reset_communication(rig: MasterRig) -> None:
    tpdo = rig.remote.tpdo[3]
    tpdo.read()
    tpdo.clear()
    tpdo.add_variable(0x2005)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    rig.remote.sdo[0x1010][2].raw = SAVE
    rig.remote.sdo[0x1A02][0].raw  # noqa: B018 - make sure the save was answered
    rig.remote.nmt.state = "RESET COMMUNICATION"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.remote.sdo[0x1802][1].raw == 0x380 + NODE_ID
    assert rig.remote.sdo[0x1A02][1].raw == 0x20050020
    assert rig.node.pdo_layout(0x380 + NODE_ID)[0].index == 0x2005  # type: ignore[index]


def test_saved_sets_outlive_power_cycle_and_the_node_object() -> None:
    store = ParameterStore()
    rig = ManualRig(store=store, tag="store")
    try:
        node = rig.node
        node.power_on()
        node.write(0x2002, 0, (0xA5A5A5A5).to_bytes(4, "little"))
        node.write(0x1010, 1, SAVE.to_bytes(4, "little"))
        node.write(0x2002, 0, (1).to_bytes(4, "little"))
        node.power_cycle()
        assert node.od.get(0x2002, 0) == 0xA5A5A5A5
        assert store.has(NODE_ID, ParamArea.APPLICATION)
        assert (0x1010, 1) not in store.load(NODE_ID, ParamArea.COMMUNICATION)
        assert (0x2007, 0) not in store.load(NODE_ID, ParamArea.APPLICATION)  # read-only
    finally:
        rig.close()
    again = ManualRig(store=store, tag="store2")
    try:
        again.node.power_on()
        assert again.node.od.get(0x2002, 0) == 0xA5A5A5A5
    finally:
        again.close()


class TypedDevice(EmulatedNode):
    device_type = 0x00020192
    identity: ClassVar[Mapping[int, int]] = {1: 0x9A, 2: 0x00030923}


def test_device_class_overrides_device_type_and_identity() -> None:
    rig = MasterRig(TypedDevice, tag="ident")
    try:
        rig.boot()
        assert rig.remote.sdo[0x1000].raw == 0x00020192
        assert rig.remote.sdo[0x1018][1].raw == 0x9A
        assert rig.remote.sdo[0x1018][2].raw == 0x00030923
        assert rig.remote.sdo[0x1018][4].raw == 1  # the EDS's serial number
        rig.remote.nmt.state = "RESET"
        rig.remote.nmt.wait_for_bootup(2)
        assert rig.remote.sdo[0x1000].raw == 0x00020192
    finally:
        rig.close()
