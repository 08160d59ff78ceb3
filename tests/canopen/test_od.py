"""ObjectStore on the generic CiA 301 EDS: loading, device-side access, every SDO check."""

from __future__ import annotations

import configparser
import math
import struct
from pathlib import Path

import canopen
import pytest
from eds_check import import_od_strictly
from hypothesis import given
from hypothesis import strategies as st
from small_eds import write_eds

import hil.canopen
from hil.canopen import sdo_abort as ab
from hil.canopen.od import ObjectStore, SdoAbort, set_start_value, start_value

EDS = Path(hil.canopen.__file__).parent / "data" / "generic_301.eds"
NODE_ID = 5


def load(node_id: int = NODE_ID, **kwargs: object) -> ObjectStore:
    return ObjectStore(canopen.import_od(str(EDS), node_id), **kwargs)  # type: ignore[arg-type]


_SHARED = load()


@pytest.fixture
def store() -> ObjectStore:
    return load()


def code_of(fn, *args) -> int:
    with pytest.raises(SdoAbort) as info:
        fn(*args)
    return info.value.code


# --------------------------------------------------------------------------- the EDS


def test_eds_loads_without_warnings_or_log_output(caplog: pytest.LogCaptureFixture) -> None:
    od = import_od_strictly(EDS, NODE_ID, caplog)
    info = od.device_information
    assert info.nr_of_RXPDO == 4 and info.nr_of_TXPDO == 4
    assert info.allowed_baudrates == {r * 1000 for r in (10, 20, 50, 125, 250, 500, 800, 1000)}


def _eds_parser() -> configparser.RawConfigParser:
    eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str  # type: ignore[assignment, method-assign]
    eds.read(EDS)
    return eds


def test_every_default_value_in_the_eds_is_parsed() -> None:
    """canopen silently drops a DefaultValue it cannot parse: make sure none is dropped."""
    eds = _eds_parser()
    od = canopen.import_od(str(EDS), NODE_ID)
    for section in eds.sections():
        if not eds.has_option(section, "DefaultValue"):
            continue
        if "sub" in section:
            index, sub = section.split("sub")
            var = od[int(index, 16)][int(sub, 16)]
        else:
            var = od[int(section, 16)]
        assert var.default is not None, section


def test_object_lists_match_the_sections() -> None:
    eds = _eds_parser()
    listed: list[int] = []
    for name in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        count = int(eds.get(name, "SupportedObjects"))
        listed += [int(eds.get(name, str(i)), 0) for i in range(1, count + 1)]
    sections = [int(s, 16) for s in eds.sections() if len(s) == 4 and s[0] in "0123456789"]
    assert sorted(listed) == sorted(sections)
    assert len(set(listed)) == len(listed)
    for name, wanted in (("MandatoryObjects", {0x1000, 0x1001, 0x1018}),):
        count = int(eds.get(name, "SupportedObjects"))
        assert {int(eds.get(name, str(i)), 0) for i in range(1, count + 1)} == wanted


def test_sub_number_and_sub0_match_the_defined_subs() -> None:
    eds = _eds_parser()
    store = _SHARED
    for index in store.indices():
        section = f"{index:04X}"
        if not eds.has_option(section, "SubNumber"):
            continue
        subs = [k[1] for k in store if k[0] == index]
        assert int(eds.get(section, "SubNumber"), 0) == len(subs), section
        if store.entry(index, 0).access_type == "const":  # "highest sub-index supported"
            assert store.get(index, 0) == max(subs), section


@pytest.mark.parametrize("node_id", [1, 5, 127])
def test_node_id_relative_cob_ids(node_id: int) -> None:
    s = load(node_id)
    assert s.get(0x1014) == 0x80 + node_id
    assert s.get(0x1200, 1) == 0x600 + node_id and s.get(0x1200, 2) == 0x580 + node_id
    for n, (rbase, tbase) in enumerate(
        zip((0x200, 0x300, 0x400, 0x500), (0x180, 0x280, 0x380, 0x480), strict=True)
    ):
        invalid = 0x80000000 if n >= 2 else 0
        assert s.get(0x1400 + n, 1) == (rbase + node_id) | invalid
        assert s.get(0x1800 + n, 1) == (tbase + node_id) | invalid
        assert s.get(0x1400 + n, 2) == 255
        assert s.get(0x1800 + n, 2) == (1 if n == 0 else 255)
        assert not s.has(0x1400 + n, 4) and not s.has(0x1800 + n, 4)
        assert s.has(0x1400 + n, 5) and s.has(0x1800 + n, 6)


def test_communication_objects_present() -> None:
    s = _SHARED
    assert s.get(0x1005) == 0x80
    for key in [
        (0x1000, 0),
        (0x1001, 0),
        (0x1006, 0),
        (0x1015, 0),
        (0x1017, 0),
        (0x1019, 0),
        (0x1029, 1),
        *[(0x1003, i) for i in range(9)],
        *[(0x1016, i) for i in range(5)],
        *[(0x1018, i) for i in range(5)],
    ]:
        assert s.has(*key), key
    assert s.get(0x1008) == "Generic CiA 301 device"
    assert isinstance(s.get(0x1009), str) and isinstance(s.get(0x100A), str)
    assert [s.get(0x1010, i) for i in range(4)] == [3, 1, 1, 1]
    assert [s.get(0x1011, i) for i in range(4)] == [3, 1, 1, 1]
    assert s.entry(0x1003, 0).writable and not s.entry(0x1003, 1).writable
    assert s.get(0x1016, 0) == 4


def test_default_pdo_mappings_point_at_mappable_objects() -> None:
    s = _SHARED
    for base in (0x1600, 0x1A00):
        for n in range(4):
            count = s.get(base + n, 0)
            assert (count > 0) == (n < 2)  # PDO 1/2 mapped, 3/4 empty
            total = 0
            for i in range(1, 9):
                entry = s.get(base + n, i)
                if i > count:
                    assert entry == 0
                    continue
                index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                assert s.is_pdo_mappable(index, sub)
                assert s.bit_length(index, sub) == bits
                access = s.entry(index, sub).access_type
                assert ("w" in access) if base == 0x1600 else ("r" in access)
                total += bits
            assert total <= 64


def test_manufacturer_test_objects() -> None:
    s = _SHARED
    assert s.get(0x2000) == 0x12 and s.get(0x2001) == 0x1234 and s.get(0x2002) == 0x12345678
    assert s.get(0x2003) == -5 and s.get(0x2004) == -1000 and s.get(0x2005) == -100000
    assert s.get(0x2006) == 1.5
    assert s.entry(0x2007).access_type == "ro" and s.entry(0x2008).access_type == "wo"
    assert s.entry(0x2009).access_type == "const"
    assert (s.entry(0x200A).min, s.entry(0x200A).max) == (10, 1000)
    assert (s.entry(0x200B).min, s.entry(0x200B).max) == (-1000, 1000)
    assert s.get(0x200C) == "hello HIL"
    assert len(s.get_raw(0x200D)) >= 1024 and len(set(s.get_raw(0x200D))) > 100
    assert [s.get(0x200E, i) for i in range(5)] == [4, 1, 0x0202, -3, 0x04040404]
    assert not s.is_pdo_mappable(0x200F) and s.is_pdo_mappable(0x2002)
    assert s.get(0x2011) == bytes(range(1, 9))
    assert s.get(0x2012) == 0x0102030405060708 and s.get(0x2013) == -2
    assert s.get(0x2014) is False and s.get_raw(0x2015) == b""


# --------------------------------------------------------------------------- device side


def test_raw_values_are_little_endian(store: ObjectStore) -> None:
    assert store.get_raw(0x2002) == bytes.fromhex("78563412")
    assert store.get_raw(0x2004) == struct.pack("<h", -1000)
    store.set_raw(0x2002, 0, b"\x01\x00\x00\x00")
    assert store.get(0x2002) == 1
    store.set_raw(0x2002, 0, bytearray(b"\x02\x00\x00\x00"))
    assert type(store.get_raw(0x2002)) is bytes


@pytest.mark.parametrize(
    ("index", "sub", "value"),
    [
        (0x2000, 0, 255),
        (0x2001, 0, 0xFFFF),
        (0x2002, 0, 0xFFFFFFFF),
        (0x2003, 0, -128),
        (0x2004, 0, -32768),
        (0x2005, 0, -(2**31)),
        (0x2006, 0, -0.25),
        (0x200C, 0, "abc"),
        (0x200D, 0, b"\x00\x01"),
        (0x200E, 3, 77),
        (0x2012, 0, 2**64 - 1),
        (0x2013, 0, -(2**63)),
        (0x2014, 0, True),
        (0x2011, 0, b""),
    ],
)
def test_set_get_round_trip(store: ObjectStore, index: int, sub: int, value: object) -> None:
    store.set(index, sub, value)
    assert store.get(index, sub) == value


def test_set_has_no_access_or_range_checks(store: ObjectStore) -> None:
    store.set(0x2007, 0, 5)  # read-only for SDO, but the device writes it
    store.set(0x200A, 0, 5)  # below LowLimit
    assert store.get(0x2007) == 5 and store.get(0x200A) == 5


def test_set_rejects_values_that_do_not_fit(store: ObjectStore) -> None:
    with pytest.raises(ValueError):
        store.set(0x2000, 0, 256)
    with pytest.raises(ValueError):
        store.set(0x2003, 0, -129)


def test_device_side_unknown_entry_is_key_error(store: ObjectStore) -> None:
    for fn in (store.get_raw, store.get, store.entry):
        with pytest.raises(KeyError):
            fn(0x3000, 0)
    with pytest.raises(KeyError):
        store.set_raw(0x2000, 1, b"\x00")
    assert not store.has(0x2000, 1) and (0x2000, 0) in store


def test_pdo_helpers(store: ObjectStore) -> None:
    assert store.bit_length(0x2000) == 8 and store.bit_length(0x2012) == 64
    assert store.bit_length(0x2014) == 8  # BOOLEAN at granularity 8
    assert store.bit_length(0x200C) == 9 * 8  # current length of a string
    assert store.is_pdo_mappable(0x200E, 1) and not store.is_pdo_mappable(0x200E, 3)
    assert not store.is_pdo_mappable(0x3000, 0) and not store.is_pdo_mappable(0x2000, 1)
    for index, bits in zip(range(2, 8), (8, 16, 32, 8, 16, 32), strict=True):
        assert store.is_dummy(index) and store.is_pdo_mappable(index)
        assert store.bit_length(index) == bits
        assert store.sdo_read(index, 0) == struct.pack("<L", bits)
        assert code_of(store.sdo_check_write, index, 0, bytes(bits // 8)) == ab.READ_ONLY
    assert not store.has(1, 0)  # Dummy0001 (BOOLEAN) not declared
    assert store.size_of(0x2005) == 4 and store.size_of(0x200D) is None
    assert store.size_of(0x3000) is None


# --------------------------------------------------------------------------- SDO side


def test_sdo_read(store: ObjectStore) -> None:
    assert store.sdo_read(0x2007, 0) == struct.pack("<L", 0xCAFEF00D)
    assert store.sdo_read(0x2009, 0) == struct.pack("<L", 0x00C0FFEE)  # const is readable
    assert store.sdo_read(0x200C, 0) == b"hello HIL"
    assert store.sdo_read(0x1018, 0) == b"\x04"


@pytest.mark.parametrize(
    ("index", "sub", "code"),
    [
        (0x3000, 0, ab.NO_OBJECT),
        (0x1234, 0, ab.NO_OBJECT),
        (0x2000, 1, ab.NO_SUBINDEX),
        (0x1018, 5, ab.NO_SUBINDEX),
        (0x1400, 4, ab.NO_SUBINDEX),
        (0x1800, 4, ab.NO_SUBINDEX),
        (0x2008, 0, ab.WRITE_ONLY),
    ],
)
def test_sdo_read_aborts(store: ObjectStore, index: int, sub: int, code: int) -> None:
    assert code_of(store.sdo_read, index, sub) == code


@pytest.mark.parametrize(
    ("index", "sub", "data", "code"),
    [
        (0x3000, 0, b"\x00", ab.NO_OBJECT),
        (0x2000, 1, b"\x00", ab.NO_SUBINDEX),
        (0x200E, 9, b"\x00", ab.NO_SUBINDEX),
        (0x2007, 0, b"\x00" * 4, ab.READ_ONLY),
        (0x2009, 0, b"\x00" * 4, ab.READ_ONLY),
        (0x1018, 1, b"\x00" * 4, ab.READ_ONLY),
        (0x1018, 0, b"\x04", ab.READ_ONLY),
        (0x1000, 0, b"\x00" * 4, ab.READ_ONLY),
        (0x2001, 0, b"\x01", ab.LENGTH_MISMATCH),
        (0x2001, 0, b"\x01\x02\x03", ab.LENGTH_MISMATCH),
        (0x2002, 0, b"", ab.LENGTH_MISMATCH),
        (0x2006, 0, b"\x00" * 8, ab.LENGTH_MISMATCH),
        (0x200A, 0, struct.pack("<H", 9), ab.VALUE_TOO_LOW),
        (0x200A, 0, struct.pack("<H", 1001), ab.VALUE_TOO_HIGH),
        (0x200A, 0, struct.pack("<H", 0xFFFF), ab.VALUE_TOO_HIGH),
        (0x200B, 0, struct.pack("<l", -1001), ab.VALUE_TOO_LOW),
        (0x200B, 0, struct.pack("<l", 1001), ab.VALUE_TOO_HIGH),
        (0x200B, 0, struct.pack("<l", -(2**31)), ab.VALUE_TOO_LOW),
        (0x1003, 0, b"\x09", ab.VALUE_TOO_HIGH),
        (0x1019, 0, b"\xf1", ab.VALUE_TOO_HIGH),
        (0x2014, 0, b"\x02", ab.VALUE_RANGE),
    ],
)
def test_sdo_write_aborts(store: ObjectStore, index: int, sub: int, data: bytes, code: int) -> None:
    before = store.snapshot()
    assert code_of(store.sdo_check_write, index, sub, data) == code
    assert store.snapshot() == before


@pytest.mark.parametrize(
    ("index", "data", "value"),
    [
        (0x200A, struct.pack("<H", 10), 10),
        (0x200A, struct.pack("<H", 1000), 1000),
        (0x200B, struct.pack("<l", -1000), -1000),
        (0x200B, struct.pack("<l", 1000), 1000),
        (0x2003, b"\xff", -1),
        (0x2006, struct.pack("<f", 2.5), 2.5),
        (0x2008, b"\x01\0\0\0", 1),
        (0x200C, b"xyz", "xyz"),
        (0x200D, b"", b""),
        (0x2011, b"\x01", b"\x01"),
        (0x2014, b"\x01", True),
    ],
)
def test_sdo_check_write_returns_the_value_and_changes_nothing(
    store: ObjectStore, index: int, data: bytes, value: object
) -> None:
    before = store.get_raw(index)
    assert store.sdo_check_write(index, 0, data) == value
    assert store.get_raw(index) == before


def test_real32_nan_passes_range_checks(store: ObjectStore) -> None:
    assert math.isnan(store.sdo_check_write(0x2006, 0, struct.pack("<f", math.nan)))


def test_variable_length_maximum() -> None:
    s = load(max_var_length=100, max_lengths={(0x200D, 0): 2000})
    assert s.max_length(0x200C) == 100 and s.max_length(0x200D) == 2000
    assert s.max_length(0x2002) == 4
    s.sdo_check_write(0x200C, 0, b"a" * 100)
    assert code_of(s.sdo_check_write, 0x200C, 0, b"a" * 101) == ab.LENGTH_TOO_HIGH
    s.sdo_check_write(0x200D, 0, bytes(2000))
    assert code_of(s.sdo_check_write, 0x200D, 0, bytes(2001)) == ab.LENGTH_TOO_HIGH
    assert code_of(_SHARED.sdo_check_write, 0x2011, 0, bytes(4097)) == ab.LENGTH_TOO_HIGH


def test_abort_has_code_and_name() -> None:
    exc = SdoAbort(ab.NO_OBJECT, "0x3000")
    assert exc.code == 0x06020000 and "does not exist" in str(exc) and "0x3000" in str(exc)
    assert ab.abort_name(0x12345678).startswith("unknown")
    spec_codes = [
        0x05030000,
        0x05040000,
        0x05040001,
        0x06010000,
        0x06010001,
        0x06010002,
        0x06020000,
        0x06040041,
        0x06040042,
        0x06040043,
        0x06070010,
        0x06090011,
        0x06090030,
        0x06090031,
        0x06090032,
        0x08000000,
        0x08000020,
        0x08000022,
        0x05040002,
        0x05040003,
        0x05040004,
        0x05040005,
        0x06070012,
        0x06070013,
    ]
    assert all(code in ab.ABORT_NAMES for code in spec_codes)
    import pickle

    assert pickle.loads(pickle.dumps(exc)).code == exc.code


# --------------------------------------------------------------------------- snapshots


def test_defaults_snapshot_restore(store: ObjectStore) -> None:
    defaults = store.defaults()
    assert defaults == store.snapshot()
    store.set(0x2002, 0, 7)
    store.set(0x1017, 0, 100)
    saved = store.snapshot([0x2002])
    assert saved == {(0x2002, 0): struct.pack("<L", 7)}
    store.set(0x2002, 0, 9)
    store.restore(saved)
    assert store.get(0x2002) == 7 and store.get(0x1017) == 100
    store.restore(store.defaults(range(0x1000, 0x2000)))  # "reset communication"
    assert store.get(0x1017) == 0 and store.get(0x2002) == 7
    store.reset_to_defaults()
    assert store.snapshot() == defaults
    record = store.snapshot([0x200E])
    assert sorted(record) == [(0x200E, i) for i in range(5)]


def test_snapshot_is_independent_of_later_changes(store: ObjectStore) -> None:
    snap = store.snapshot()
    store.set(0x2000, 0, 1)
    assert snap[(0x2000, 0)] == b"\x12"


def test_restore_of_unknown_entries_changes_nothing(store: ObjectStore) -> None:
    before = store.snapshot()
    with pytest.raises(KeyError):
        store.restore({(0x2000, 0): b"\x01", (0x3000, 0): b"\x00"})
    assert store.snapshot() == before


def test_defaults_do_not_change_with_values(store: ObjectStore) -> None:
    store.set(0x2000, 0, 1)
    assert store.defaults([0x2000]) == {(0x2000, 0): b"\x12"}


# --------------------------------------------------------------------------- properties

_KEYS = list(_SHARED)
_addresses = st.one_of(
    st.sampled_from(_KEYS),
    st.tuples(st.integers(0, 0xFFFF), st.integers(0, 0xFF)),
    st.tuples(st.sampled_from(sorted({k[0] for k in _KEYS})), st.integers(0, 0xFF)),
)
_payloads = st.one_of(st.binary(max_size=12), st.binary(min_size=4000, max_size=4200))


@given(address=_addresses, data=_payloads)
def test_sdo_check_write_only_raises_sdo_abort_and_never_changes_the_store(
    address: tuple[int, int], data: bytes
) -> None:
    before = _SHARED.snapshot()
    try:
        _SHARED.sdo_check_write(address[0], address[1], data)
    except SdoAbort as exc:
        assert exc.code in ab.ABORT_NAMES
    assert _SHARED.snapshot() == before


@given(address=_addresses)
def test_sdo_read_only_raises_sdo_abort(address: tuple[int, int]) -> None:
    try:
        value = _SHARED.sdo_read(*address)
    except SdoAbort as exc:
        assert exc.code in ab.ABORT_NAMES
    else:
        assert isinstance(value, bytes)


@given(address=st.sampled_from(_KEYS), data=st.binary(max_size=12))
def test_accepted_write_round_trips(address: tuple[int, int], data: bytes) -> None:
    s = _SHARED
    try:
        value = s.sdo_check_write(*address, data)
    except SdoAbort:
        return
    before = s.get_raw(*address)
    try:
        s.set_raw(*address, data)
        # get_raw, not sdo_read: write-only objects accept a write but refuse an upload.
        assert s.get_raw(*address) == data or s.is_dummy(*address)
        decoded = s.get(*address)
        assert decoded == value or (isinstance(value, float) and math.isnan(value))
    finally:
        s.set_raw(*address, before)


# ------------------------------------------------------ ParameterValue (CiA 306)


def test_parameter_value_without_default_value_is_the_start_value(tmp_path: Path) -> None:
    """canopen's sample.eds 0x1018:1 has ParameterValue=1 and no DefaultValue: it reads 1."""
    eds = write_eds(tmp_path, """\
        [2000]
        ParameterName=Configured over default
        ObjectType=0x7
        DataType=0x0006
        AccessType=rw
        DefaultValue=7
        ParameterValue=0x0102
        PDOMapping=0
        """, identity="""\
        ParameterName=Vendor-ID
        ObjectType=0x7
        DataType=0x0007
        AccessType=ro
        PDOMapping=0
        ParameterValue=1
        """)
    store = ObjectStore(canopen.import_od(str(eds), NODE_ID))
    assert store.sdo_read(0x1018, 1) == (1).to_bytes(4, "little")
    assert store.get(0x2000, 0) == 0x0102  # ParameterValue wins over DefaultValue too
    store.set(0x2000, 0, 5)
    store.reset_to_defaults()
    assert store.get(0x2000, 0) == 0x0102 and store.get(0x1018, 1) == 1


def test_a_start_value_override_beats_the_eds_parameter_value(tmp_path: Path) -> None:
    """A topology's heartbeat_ms (or `hil device --heartbeat`) sets 0x1017's start value:
    it must win over a ParameterValue in the EDS (canopen's sample.eds has one on 0x1017),
    which itself wins over DefaultValue."""
    eds = write_eds(tmp_path, """\
        [1017]
        ParameterName=Producer heartbeat time
        ObjectType=0x7
        DataType=0x0006
        AccessType=rw
        DefaultValue=0x0000
        PDOMapping=0
        ParameterValue=0x0000
        """)
    od = canopen.import_od(str(eds), NODE_ID)
    set_start_value(od[0x1017], 250)
    assert start_value(od[0x1017]) == 250
    assert ObjectStore(od).get(0x1017, 0) == 250
