"""hil/canopen/eds.py: what the loader repairs in canopen's EDS parsing (CiA 306)."""

from __future__ import annotations

from pathlib import Path

import pytest
from manual_rig import ManualNodeRig
from small_eds import write_eds

from hil.canopen import sdo_abort as ab
from hil.canopen.eds import load_od
from hil.canopen.node import EmulatedNode
from hil.canopen.od import ObjectStore, SdoAbort

NODE_ID = 5

# As canopen's sample.eds 0x3004 / 0x3006: one compact array with a [Name] section, one without.
_COMPACT = """\
    [3004]
    CompactSubObj=3
    ParameterName=Sensor Status
    ObjectType=8
    DataType=0x0006
    AccessType=ro
    DefaultValue=3
    PDOMapping=0

    [3004Name]
    NrOfEntries=3
    1=Sensor Status 1
    2=Sensor Status 2
    3=Sensor Status 3

    [3006]
    CompactSubObj=4
    ParameterName=Valve % Open
    ObjectType=8
    DataType=0x0007
    AccessType=rw
    DefaultValue=$NODEID+0x100
    PDOMapping=0
    """


def test_compact_sub_objects_read_their_count_at_sub_index_0(tmp_path: Path) -> None:
    """CiA 306: sub 0 is UNSIGNED8, read-only, = CompactSubObj; subs 1..N have the object's
    type, access and default (canopen reads sub 0 as 0 and drops 2..N without [Name])."""
    eds = write_eds(tmp_path, _COMPACT)
    rig = ManualNodeRig(lambda hub, clock: EmulatedNode(eds, NODE_ID, hub, clock), tag="cs")
    try:
        rig.node.power_on()
        assert rig.read(0x3004, 0) == 3 and rig.read(0x3006, 0) == 4
        assert [rig.read(0x3004, k) for k in (1, 2, 3)] == [3, 3, 3]
        assert [rig.read(0x3006, k) for k in (1, 2, 3, 4)] == [NODE_ID + 0x100] * 4
        with pytest.raises(SdoAbort) as info:
            rig.write(0x3006, 0, 2)
        assert info.value.code == ab.READ_ONLY
        with pytest.raises(SdoAbort) as info:
            rig.read(0x3006, 5)
        assert info.value.code == ab.NO_SUBINDEX
        rig.write(0x3006, 4, 77)
        assert rig.read(0x3006, 4) == 77 and rig.read(0x3006, 3) == NODE_ID + 0x100
    finally:
        rig.close()


def test_the_loader_leaves_ordinary_arrays_alone(tmp_path: Path) -> None:
    eds = write_eds(tmp_path, """\
        [2100]
        ParameterName=Plain array
        ObjectType=0x8
        SubNumber=2

        [2100sub0]
        ParameterName=Highest sub-index supported
        ObjectType=0x7
        DataType=0x0005
        AccessType=rw
        DefaultValue=1
        PDOMapping=0

        [2100sub1]
        ParameterName=Entry 1
        ObjectType=0x7
        DataType=0x0007
        AccessType=rw
        DefaultValue=9
        PDOMapping=0
        """)
    store = ObjectStore(load_od(eds, NODE_ID))
    assert store.keys()[-2:] == [(0x2100, 0), (0x2100, 1)]
    assert store.get(0x2100, 0) == 1 and store.entry(0x2100, 0).access_type == "rw"
