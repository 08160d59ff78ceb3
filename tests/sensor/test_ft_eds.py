"""sensor/data/ft_sensor.eds: loads cleanly, is consistent DS306, matches the behaviour."""

from __future__ import annotations

import configparser
import re

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from eds_check import import_od_strictly

from sensor.ft_model import FtSensorParameters
from sensor.ft_sensor import (
    CALIBRATION_INDEX,
    CONTROL_INDEX,
    DEVICE_OBJECTS,
    EDS_PATH,
    READING_INDEX,
)

TYPE_BITS = {0x01: 1, 0x02: 8, 0x03: 16, 0x04: 32, 0x05: 8, 0x06: 16, 0x07: 32, 0x08: 32}
ACCESS = {"ro", "wo", "rw", "rwr", "rww", "const"}


def load(node_id: int | None, caplog: pytest.LogCaptureFixture) -> canopen.ObjectDictionary:
    return import_od_strictly(EDS_PATH, node_id, caplog)


def entries(od: canopen.ObjectDictionary) -> dict[tuple[int, int], ODVariable]:
    out: dict[tuple[int, int], ODVariable] = {}
    for index, obj in od.items():
        if not isinstance(index, int) or index < 0x1000:
            continue
        if isinstance(obj, ODVariable):
            out[(index, 0)] = obj
        else:
            for sub, var in obj.subindices.items():
                out[(index, sub)] = var
    return out


@pytest.fixture(scope="module")
def parser() -> configparser.RawConfigParser:
    cp = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read(EDS_PATH, encoding="ascii")
    return cp


@pytest.mark.parametrize("node_id", [20, 21])
def test_loads_without_warnings_and_every_value_parses(
    node_id: int, caplog: pytest.LogCaptureFixture
) -> None:
    od = load(node_id, caplog)
    for key, var in entries(od).items():
        # canopen drops an unparsable DefaultValue/limit silently: catch that here.
        assert var.default is not None, f"0x{key[0]:04X}:{key[1]:02X} has no default"
        assert var.access_type in ACCESS
    assert od[0x1014].default == 0x80 + node_id
    assert od[0x1800][1].default == 0x180 + node_id
    assert od[0x1018][4].default == 0x00010000 + node_id  # serial differs per sensor
    assert od[0x1003][0].max == 8 and od[0x1019].max == 0xF0


def test_ds306_sections_are_complete_and_consistent(parser: configparser.RawConfigParser) -> None:
    objects = {int(s, 16) for s in parser.sections() if re.fullmatch(r"[0-9A-F]{4}", s)}
    listed: dict[str, set[int]] = {}
    for section in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        count = int(parser.get(section, "SupportedObjects"))
        listed[section] = {int(parser.get(section, str(k)), 0) for k in range(1, count + 1)}
        assert len(listed[section]) == count
    assert listed["MandatoryObjects"] == {0x1000, 0x1001, 0x1018}
    assert all(0x2000 <= i < 0x6000 for i in listed["ManufacturerObjects"])
    assert not any(0x2000 <= i < 0x6000 for i in listed["OptionalObjects"])
    assert set().union(*listed.values()) == objects
    for index in objects:
        section = f"{index:04X}"
        kind = int(parser.get(section, "ObjectType"), 0)
        subs = sorted(
            int(m.group(1), 16)
            for s in parser.sections()
            if (m := re.fullmatch(rf"{section}sub([0-9A-F]+)", s))
        )
        if kind == 0x7:
            assert subs == []
            continue
        assert kind in (0x8, 0x9)
        assert int(parser.get(section, "SubNumber"), 0) == len(subs), section
        assert subs[0] == 0
        if parser.get(f"{section}sub0", "AccessType") == "const":  # "highest sub-index"
            assert int(parser.get(f"{section}sub0", "DefaultValue"), 0) == subs[-1], section
    info = parser["DeviceInfo"]
    assert int(info["NrOfRXPDO"]) == sum(0x1400 <= i < 0x1600 for i in objects) == 4
    assert int(info["NrOfTXPDO"]) == sum(0x1800 <= i < 0x1A00 for i in objects) == 4
    assert int(info["VendorNumber"], 0) == int(parser.get("1018sub1", "DefaultValue"), 0)
    assert int(info["ProductNumber"], 0) == int(parser.get("1018sub2", "DefaultValue"), 0)
    assert int(info["RevisionNumber"], 0) == int(parser.get("1018sub3", "DefaultValue"), 0)


def test_the_communication_objects_of_the_brief_are_there(caplog: pytest.LogCaptureFixture) -> None:
    od = load(20, caplog)
    wanted = {0x1000, 0x1001, 0x1003, 0x1005, 0x1006, 0x1008, 0x1009, 0x100A, 0x1010,
              0x1011, 0x1014, 0x1015, 0x1016, 0x1017, 0x1018, 0x1019, 0x1029}
    wanted |= {base + n for base in (0x1400, 0x1600, 0x1800, 0x1A00) for n in range(4)}
    assert wanted <= {i for i in od if isinstance(i, int)}
    assert od[0x1000].default == 0  # no CiA device profile claimed
    assert od[0x1018][1].default == 0x53524148  # emulator vendor id, not ATI's
    for base in (0x1600, 0x1A00):
        for n in range(4):
            assert sorted(od[base + n].subindices) == list(range(9))  # 8 entries each


def test_default_pdos_give_one_coherent_sample_per_sync(caplog: pytest.LogCaptureFixture) -> None:
    od = load(20, caplog)
    want = {
        0: [(0x6000, 1), (0x6000, 2)],
        1: [(0x6000, 3), (0x6000, 4)],
        2: [(0x6000, 5), (0x6000, 6)],
        3: [(0x6010, 0), (0x6020, 0)],
    }
    all_entries = entries(od)
    for n, fields in want.items():
        comm, mapping = od[0x1800 + n], od[0x1A00 + n]
        assert comm[1].default == (0x180 + 0x100 * n) + 20  # valid (bit 31 clear)
        assert comm[2].default == 1  # every SYNC
        assert mapping[0].default == len(fields)
        bits = 0
        for k, (index, sub) in enumerate(fields, start=1):
            entry = mapping[k].default
            assert (entry >> 16, (entry >> 8) & 0xFF) == (index, sub)
            var = all_entries[(index, sub)]
            assert var.pdo_mappable and entry & 0xFF == TYPE_BITS[var.data_type]
            bits += entry & 0xFF
        assert bits <= 64
    # RPDO1 is prepared for the control word but not valid; RPDO2-4 invalid and empty.
    assert od[0x1400][1].default == 0x80000214
    assert od[0x1600][0].default == 1 and od[0x1600][1].default == 0x70100120
    for n in range(1, 4):
        assert od[0x1400 + n][1].default & 0x80000000
        assert od[0x1600 + n][0].default == 0


def test_device_objects_match_the_behaviour_table(caplog: pytest.LogCaptureFixture) -> None:
    od = load(20, caplog)
    all_entries = entries(od)
    for key, spec in DEVICE_OBJECTS.items():
        var = all_entries.get(key)
        assert var is not None, f"0x{key[0]:04X}:{key[1]:02X} missing from the EDS"
        assert (var.name, var.data_type, var.access_type, var.pdo_mappable) == (
            spec.name, spec.data_type, spec.access, spec.mappable,
        )
    # Sub-index 0 of a record/array only gives its size: everything else is behaviour.
    structural = {(i, 0) for i, obj in od.items() if isinstance(obj, (ODRecord, ODArray))}
    device_area = {k for k in all_entries if 0x2000 <= k[0] <= 0x7FFF} - structural
    assert device_area == set(DEVICE_OBJECTS)
    assert {k[0] for k in device_area} == {
        CALIBRATION_INDEX, READING_INDEX, 0x6010, 0x6020, CONTROL_INDEX,
    }


def test_eds_calibration_defaults_are_the_default_parameters(
    caplog: pytest.LogCaptureFixture,
) -> None:
    od = load(20, caplog)
    cal = od[CALIBRATION_INDEX]
    p = FtSensorParameters()
    assert isinstance(cal, ODRecord)
    assert (cal[0x2F].default, cal[0x30].default) == (p.force_unit, p.torque_unit) == (2, 3)
    assert (cal[0x37].default, cal[0x38].default) == (p.counts_per_force, p.counts_per_torque)
    assert tuple(cal[0x31 + k].default for k in range(6)) == p.range_counts
    assert isinstance(od[READING_INDEX], ODArray)
