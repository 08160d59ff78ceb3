"""The emulated Elmo Gold CAN drive's EDS: loads cleanly, SPEC §5 values, PDOs, every object.

The master, the emulated drive and the tests all read this one file, so a dropped default
or a wrong access type would show up far away (an SDO abort at boot, a PDO that cannot be
mapped); these checks catch it at the source.
"""

from __future__ import annotations

import configparser
from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from eds_check import import_od_strictly

import drives
import hil.canopen
from drives.cia402 import OPTION_INDEX, OptionCodes
from hil.canopen.od import ObjectStore

EDS = Path(drives.__file__).parent / "data" / "elmo_gold.eds"
GENERIC_EDS = Path(hil.canopen.__file__).parent / "data" / "generic_301.eds"
NODE_ID = 11

BOOL, I8, I16, I32, U8, U16, U32, VS = 0x1, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x9

_OD = canopen.import_od(str(EDS), NODE_ID)


def var(index: int, sub: int = 0) -> ODVariable:
    obj = _OD[index]
    if isinstance(obj, ODVariable):
        assert sub == 0
        return obj
    return obj[sub]


def _parser(path: Path) -> configparser.RawConfigParser:
    eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str  # type: ignore[assignment, method-assign]
    eds.read(path)
    return eds


# --------------------------------------------------------------------------- loading


def test_loads_without_warnings_or_log_output(caplog: pytest.LogCaptureFixture) -> None:
    od = import_od_strictly(EDS, NODE_ID, caplog)
    info = od.device_information
    assert info.nr_of_RXPDO == 4 and info.nr_of_TXPDO == 4
    assert info.allowed_baudrates == {r * 1000 for r in (10, 20, 50, 125, 250, 500, 800, 1000)}
    assert info.vendor_number == 0x9A and info.product_number == 0x00030923


def test_every_default_value_is_parsed() -> None:
    """canopen silently drops a DefaultValue it cannot parse."""
    eds = _parser(EDS)
    for section in eds.sections():
        if eds.has_option(section, "DefaultValue"):
            index, _, sub = section.partition("sub")
            assert var(int(index, 16), int(sub or "0", 16)).default is not None, section


def test_object_lists_and_sub_numbers_match_the_sections() -> None:
    eds = _parser(EDS)
    listed: dict[str, list[int]] = {}
    for name in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        count = int(eds.get(name, "SupportedObjects"))
        listed[name] = [int(eds.get(name, str(i)), 0) for i in range(1, count + 1)]
    assert set(listed["MandatoryObjects"]) == {0x1000, 0x1001, 0x1018}
    assert all(0x2000 <= i < 0x6000 for i in listed["ManufacturerObjects"])
    assert not any(0x2000 <= i < 0x6000 for i in listed["OptionalObjects"])
    everything = [i for indices in listed.values() for i in indices]
    sections = [int(s, 16) for s in eds.sections() if len(s) == 4 and s[0] in "0123456789"]
    assert sorted(everything) == sorted(sections) and len(set(everything)) == len(everything)
    for index in sections:
        obj = _OD[index]
        if isinstance(obj, ODVariable):
            continue
        assert int(eds.get(f"{index:04X}", "SubNumber"), 0) == len(obj.subindices), hex(index)
        if obj[0].access_type == "const":  # "highest sub-index supported"
            assert obj[0].default == max(obj.subindices), hex(index)


def test_the_emulation_object_store_takes_it() -> None:
    store = ObjectStore(canopen.import_od(str(EDS), NODE_ID))
    assert store.get(0x6502) == 0x3ED and store.get(0x607D, 1) == -900_000_000
    assert store.is_pdo_mappable(0x6040) and not store.is_pdo_mappable(0x6065)


# --------------------------------------------------------------------------- SPEC §5 values


def test_identity_and_device_type() -> None:
    assert var(0x1000).default == 0x00020192
    assert var(0x1018, 1).default == 0x0000009A
    assert var(0x1018, 2).default == 0x00030923
    revision = var(0x1018, 3).default
    assert (revision >> 16, revision & 0xFFFF) == (1, 2), "major.minor as U16.U16"
    assert var(0x1018, 4).default >= 1
    for sub in range(1, 5):
        assert var(0x1018, sub).access_type == "ro"
    assert var(0x1000).access_type == "ro"


def test_supported_drive_modes() -> None:
    modes = var(0x6502).default
    assert modes == 0x3ED and var(0x6502).access_type == "ro"
    # bit (mode - 1): PP 1, PV 3, PT 4, HM 6, IP 7, CSP 8, CSV 9, CST 10
    assert {m for m in range(1, 33) if modes >> (m - 1) & 1} == {1, 3, 4, 6, 7, 8, 9, 10}


@pytest.mark.parametrize(
    ("index", "sub", "value"),
    [
        (0x6007, 0, 1),
        (0x605A, 0, 2),
        (0x6066, 0, 20),
        (0x607D, 1, -900_000_000),
        (0x607D, 2, 900_000_000),
        (0x60C0, 0, 0),
        (0x60C2, 2, -3),
        (0x60C4, 1, 16),
        (0x60C4, 3, 0),
        (0x6040, 0, 0),
    ],
)
def test_spec_defaults(index: int, sub: int, value: int) -> None:
    assert var(index, sub).default == value


def test_option_code_defaults_and_limits_are_the_state_machines() -> None:
    defaults = OptionCodes()
    for index, field in OPTION_INDEX.items():
        entry = var(index)
        assert entry.data_type == I16 and entry.access_type == "rw"
        assert entry.default == getattr(defaults, field), hex(index)
        OptionCodes(**{field: entry.min})
        OptionCodes(**{field: entry.max})
        for outside in (entry.min - 1, entry.max + 1):
            with pytest.raises(ValueError):
                OptionCodes(**{field: outside})


def test_ip_sub_mode_and_buffer_limits() -> None:
    assert (var(0x60C0).min, var(0x60C0).max) == (-1, 0), "0 linear, -1 cubic"
    assert var(0x60C4, 2).max == var(0x60C4, 1).default == 16
    assert var(0x60C4, 3).max == 0, "FIFO only"


def test_position_factor_is_unity() -> None:
    """One position unit is one motor encoder increment (Elmo's convention)."""
    increments, motor_revs = var(0x608F, 1).default, var(0x608F, 2).default
    gear_motor, gear_shaft = var(0x6091, 1).default, var(0x6091, 2).default
    feed, feed_shaft = var(0x6092, 1).default, var(0x6092, 2).default
    factor = (increments / motor_revs) * (gear_motor / gear_shaft) / (feed / feed_shaft)
    assert factor == 1.0


# --------------------------------------------------------------------------- communication


@pytest.mark.parametrize("node_id", [1, 11, 17, 127])
def test_node_id_relative_cob_ids(node_id: int) -> None:
    od = canopen.import_od(str(EDS), node_id)
    assert od[0x1014].default == 0x80 + node_id
    assert od[0x1200][1].default == 0x600 + node_id and od[0x1200][2].default == 0x580 + node_id
    for n in range(4):
        invalid = 0 if n == 0 else 0x80000000
        assert od[0x1400 + n][1].default == (0x200 + 0x100 * n + node_id) | invalid
        assert od[0x1800 + n][1].default == (0x180 + 0x100 * n + node_id) | invalid


def test_heartbeat_consumers_and_error_behaviour() -> None:
    assert len(_OD[0x1016].subindices) - 1 >= 2
    assert all(var(0x1016, s).data_type == U32 for s in range(1, len(_OD[0x1016].subindices)))
    assert var(0x1017).data_type == U16
    assert var(0x1029, 1).data_type == U8 and var(0x1029, 1).access_type == "rw"


def _mapping(index: int) -> list[tuple[int, int, int]]:
    count = var(index, 0).default
    entries = [var(index, s).default for s in range(1, count + 1)]
    return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]


def test_default_pdo_mappings() -> None:
    assert _mapping(0x1600) == [(0x6040, 0, 16)]
    assert _mapping(0x1A00) == [(0x6041, 0, 16)]
    assert var(0x1800, 2).default == 1, "statusword every SYNC"
    for base in (0x1600, 0x1A00):
        for n in range(4):
            obj = _OD[base + n]
            assert sorted(obj.subindices) == list(range(9)), "8 mapping entries"
            assert var(base + n, 0).max == 8


@pytest.mark.parametrize("index", [*range(0x1600, 0x1604), *range(0x1A00, 0x1A04)])
def test_default_mappings_are_valid(index: int) -> None:
    """Each mapped object exists, is mappable, has that length, and the PDO fits 8 bytes."""
    is_rpdo = index < 0x1A00
    total = 0
    for obj_index, sub, bits in _mapping(index):
        entry = var(obj_index, sub)
        assert entry.pdo_mappable, hex(obj_index)
        assert len(entry.encode_raw(entry.default)) * 8 == bits, hex(obj_index)
        assert entry.access_type in (("rw", "wo") if is_rpdo else ("rw", "ro", "const"))
        total += bits
    assert 0 < total <= 64


# --------------------------------------------------------------------------- every object

RO, RW = "ro", "rw"
# (index, sub, data type, access, PDO-mappable)
OBJECTS: list[tuple[int, int, int, str, bool]] = [
    (0x6007, 0, I16, RW, False),
    (0x603F, 0, U16, RO, True),
    (0x6040, 0, U16, RW, True),
    (0x6041, 0, U16, RO, True),
    (0x605A, 0, I16, RW, False),
    (0x605B, 0, I16, RW, False),
    (0x605C, 0, I16, RW, False),
    (0x605D, 0, I16, RW, False),
    (0x605E, 0, I16, RW, False),
    (0x6060, 0, I8, RW, True),
    (0x6061, 0, I8, RO, True),
    (0x6062, 0, I32, RO, True),
    (0x6063, 0, I32, RO, True),
    (0x6064, 0, I32, RO, True),
    (0x6065, 0, U32, RW, False),
    (0x6066, 0, U16, RW, False),
    (0x6067, 0, U32, RW, False),
    (0x6068, 0, U16, RW, False),
    (0x606B, 0, I32, RO, True),
    (0x606C, 0, I32, RO, True),
    (0x606D, 0, U16, RW, False),
    (0x606E, 0, U16, RW, False),
    (0x606F, 0, U16, RW, False),
    (0x6070, 0, U16, RW, False),
    (0x6071, 0, I16, RW, True),
    (0x6072, 0, U16, RW, True),
    (0x6073, 0, U16, RW, False),
    (0x6074, 0, I16, RO, True),
    (0x6075, 0, U32, RW, False),
    (0x6076, 0, U32, RW, False),
    (0x6077, 0, I16, RO, True),
    (0x6078, 0, I16, RO, True),
    (0x6079, 0, U32, RO, True),
    (0x607A, 0, I32, RW, True),
    (0x607C, 0, I32, RW, False),
    (0x607D, 1, I32, RW, False),
    (0x607D, 2, I32, RW, False),
    (0x607F, 0, U32, RW, False),
    (0x6080, 0, U32, RW, False),
    (0x6081, 0, U32, RW, True),
    (0x6083, 0, U32, RW, True),
    (0x6084, 0, U32, RW, True),
    (0x6085, 0, U32, RW, False),
    (0x6086, 0, I16, RW, False),
    (0x6087, 0, U32, RW, False),
    (0x608F, 1, U32, RW, False),
    (0x608F, 2, U32, RW, False),
    (0x6091, 1, U32, RW, False),
    (0x6091, 2, U32, RW, False),
    (0x6092, 1, U32, RW, False),
    (0x6092, 2, U32, RW, False),
    (0x6098, 0, I8, RW, False),
    (0x6099, 1, U32, RW, False),
    (0x6099, 2, U32, RW, False),
    (0x609A, 0, U32, RW, False),
    (0x60B0, 0, I32, RW, True),
    (0x60B1, 0, I32, RW, True),
    (0x60B2, 0, I16, RW, True),
    (0x60C0, 0, I16, RW, False),
    (0x60C1, 1, I32, RW, True),
    (0x60C1, 2, I32, RW, True),
    (0x60C2, 1, U8, RW, False),
    (0x60C2, 2, I8, RW, False),
    (0x60C4, 1, U32, RO, False),
    (0x60C4, 2, U32, RW, False),
    (0x60C4, 3, U8, RW, False),
    (0x60C4, 4, U16, RW, False),
    (0x60C4, 5, U8, RW, False),
    (0x60C4, 6, U8, "wo", False),
    (0x60F2, 0, U16, RW, False),
    (0x60F4, 0, I32, RO, True),
    (0x60FC, 0, I32, RO, True),
    (0x60FD, 0, U32, RO, True),
    (0x60FF, 0, I32, RW, True),
    (0x6502, 0, U32, RO, False),
    # manufacturer objects of the emulation (see the EDS header)
    (0x2F00, 0, I16, RO, True),
    (0x2F01, 0, I16, RW, False),
    (0x2F02, 0, I16, RW, False),
    (0x2F03, 0, I16, RW, False),
    (0x2F04, 0, U16, RW, False),
    (0x2F05, 0, U16, RW, False),
    (0x2F06, 0, U16, RW, False),
    (0x2F07, 0, U32, RW, False),
    (0x2F08, 0, U16, RW, False),
    (0x2F10, 0, U16, RW, False),
    (0x2F11, 0, U16, RW, False),
    (0x2F12, 0, U32, RW, False),
]


@pytest.mark.parametrize(
    ("index", "sub", "data_type", "access", "mappable"),
    OBJECTS,
    ids=[f"{i:04X}sub{s}" for i, s, *_ in OBJECTS],
)
def test_object(index: int, sub: int, data_type: int, access: str, mappable: bool) -> None:
    assert index in _OD, f"0x{index:04X} missing"
    entry = var(index, sub)
    assert entry.data_type == data_type
    assert entry.access_type == access
    assert entry.pdo_mappable is mappable


def test_compound_objects_have_their_shape() -> None:
    arrays = (0x607D, 0x608F, 0x6091, 0x6092, 0x6099, 0x60C1)
    for index in arrays:
        assert isinstance(_OD[index], ODArray) and sorted(_OD[index].subindices) == [0, 1, 2]
    assert isinstance(_OD[0x60C2], ODRecord) and sorted(_OD[0x60C2].subindices) == [0, 1, 2]
    assert isinstance(_OD[0x60C4], ODRecord) and sorted(_OD[0x60C4].subindices) == list(range(7))


def test_has_every_cia301_object_of_the_generic_device() -> None:
    """The CiA 301 part keeps the structure the emulation core is built and tested on."""
    generic = canopen.import_od(str(GENERIC_EDS), NODE_ID)
    for index, obj in generic.items():
        if not isinstance(index, int) or not 0x1000 <= index < 0x2000:
            continue
        assert index in _OD, f"0x{index:04X} missing"
        mine = _OD[index]
        assert type(mine) is type(obj), hex(index)
        if isinstance(obj, ODVariable):
            assert mine.data_type == obj.data_type, hex(index)
            continue
        assert sorted(mine.subindices) == sorted(obj.subindices), hex(index)
        for sub in obj.subindices:
            assert mine[sub].data_type == obj[sub].data_type, (hex(index), sub)
            assert mine[sub].access_type == obj[sub].access_type, (hex(index), sub)
