"""The Maestro's EDS ↔ its behaviour, both ways (drives/data/maestro.eds, drives/maestro.py).

tests/drives/test_maestro.py already checks that the EDS loads without a canopen log
warning and lays the four axes out at 0x800 strides with the default PDOs. What is added
here:

* loading raises no Python warning and logs nothing at all (any level), for both sra7 node
  ids, and canopen parsed every ``DefaultValue`` (it silently drops one it cannot parse);
* **behaviour → EDS**: every object the Maestro reads or writes (``BEHAVIOUR`` below, per
  axis for all four axes) exists with the data type, access and PDO mappability the
  behaviour needs;
* **EDS → behaviour**: every entry of 0x2000–0x7FFF (sub-index 0 of records and arrays
  aside: it only gives their size) is in ``BEHAVIOUR`` or in ``STORED_ONLY``, the
  documented list of objects kept without effect;
* and the table is the truth: a scenario on manual bench time (boot with an unfitted axis,
  IP stream, CSP, queue and period changes, a drive EMCY, a fault reset) records every
  device-area access of the Maestro's object dictionary; it touches exactly the objects of
  ``BEHAVIOUR`` (none of ``STORED_ONLY``), the device writes every "live" object and the
  host's writes reach every "command" object.
"""

from __future__ import annotations

import configparser
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from eds_check import import_od_strictly
from maestro_rig import ManualMaestroRig

from drives.maestro import AXES, AXIS_STRIDE, EDS_PATH, MODES
from drives.maestro_queue import SetpointQueue

I8, I16, I32, U8, U16, U32 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7
Key = tuple[int, int]


@dataclass(frozen=True)
class Obj:
    """One object as the behaviour uses it. ``role``: "live" the Maestro writes it (state,
    drive data); "command" a host write makes it act (hook or read per SYNC); "setting" a
    host write changes a parameter; "boot" read at the drive-bus boot; "reset" written at
    every reset."""

    data_type: int
    access: str
    mappable: bool
    role: str


#: Per-axis objects: (base index, sub) → Obj; axis k sits at base + (k−1)·0x800.
AXIS_OBJECTS: dict[Key, Obj] = {
    (0x603F, 0): Obj(U16, "ro", True, "live"),  # last drive EMCY code
    (0x6040, 0): Obj(U16, "rw", True, "command"),  # controlword, to the drive every SYNC
    (0x6041, 0): Obj(U16, "ro", True, "live"),  # statusword, the drive's + fault overlay
    (0x6060, 0): Obj(I8, "rw", True, "command"),  # 0, 7, 8; to the drive in RPDO1
    (0x6061, 0): Obj(I8, "ro", True, "live"),
    (0x6064, 0): Obj(I32, "ro", True, "live"),
    (0x606C, 0): Obj(I32, "ro", True, "live"),
    (0x607A, 0): Obj(I32, "rw", True, "command"),  # CSP target → queue
    (0x60C0, 0): Obj(I16, "rw", False, "command"),  # forwarded to the drive by SDO
    (0x60C1, 1): Obj(I32, "rw", True, "command"),  # IP position → queue
    (0x60C1, 2): Obj(I32, "rw", True, "command"),  # IP velocity, read with :1
    (0x60C2, 1): Obj(U8, "ro", False, "live"),  # the period the drives were given
    (0x60C2, 2): Obj(I8, "ro", False, "live"),
    (0x60C4, 2): Obj(U32, "ro", False, "live"),  # queue depth (= 0x2000)
    (0x60C4, 4): Obj(U16, "ro", False, "live"),  # queue fill
    (0x60C4, 6): Obj(U8, "wo", False, "command"),  # 0 clears and disables, 1 enables
    (0x60F4, 0): Obj(I32, "ro", True, "live"),
    (0x67FF, 0): Obj(U32, "ro", False, "reset"),  # device type; 0 when not fitted
}

#: Manufacturer objects: (index, sub) → Obj.
MAESTRO_OBJECTS: dict[Key, Obj] = {
    (0x2000, 0): Obj(U16, "rw", False, "setting"),  # queue depth
    **{(0x2001, k): Obj(U8, "ro", False, "live") for k in range(1, AXES + 1)},
    (0x2002, 1): Obj(U8, "ro", False, "live"),  # axis count
    (0x2002, 2): Obj(U8, "ro", True, "live"),  # drive-bus state
    (0x2002, 3): Obj(U8, "rw", False, "boot"),  # Maestro id on the drive bus
    **{(0x2002, s): Obj(U16, "rw", False, "boot") for s in range(4, 9)},  # times
    (0x2002, 9): Obj(U32, "ro", True, "live"),  # drive-bus cycles
    (0x2002, 10): Obj(U8, "ro", True, "live"),  # last drive-bus SYNC counter
    **{(0x2003, k): Obj(U8, "ro", True, "live") for k in range(1, AXES + 1)},
    **{(0x2004, k): Obj(U16, "ro", True, "live") for k in range(1, AXES + 1)},
    **{(0x2005, k): Obj(U32, "ro", True, "live") for k in range(1, AXES + 1)},
}

#: Per-axis objects kept in the dictionary without effect: (base, sub) → (why, default).
STORED_ONLY: dict[Key, tuple[str, int]] = {
    (0x60C4, 1): ("maximum buffer size: the set-point queue's limit", 1000),
    (0x60C4, 3): ("buffer organisation: FIFO only", 0),
    (0x60C4, 5): ("size of data record: position + velocity, 8 bytes", 8),
    (0x6502, 0): ("supported drive modes: IP (bit 6) and CSP (bit 7)", 0xC0),
}


def axis_key(base: Key, axis: int) -> Key:
    return (base[0] + (axis - 1) * AXIS_STRIDE, base[1])


def behaviour() -> dict[Key, Obj]:
    """Every device-area object the behaviour uses, all axes expanded."""
    out = dict(MAESTRO_OBJECTS)
    for axis in range(1, AXES + 1):
        out.update({axis_key(key, axis): obj for key, obj in AXIS_OBJECTS.items()})
    return out


def stored_only() -> dict[Key, tuple[str, int]]:
    return {axis_key(key, axis): v for axis in range(1, AXES + 1) for key, v in STORED_ONLY.items()}


def entries(od: canopen.ObjectDictionary) -> dict[Key, ODVariable]:
    out: dict[Key, ODVariable] = {}
    for index, obj in od.items():
        if not isinstance(index, int):
            continue
        if isinstance(obj, ODVariable):
            out[(index, 0)] = obj
        else:
            out.update({(index, sub): obj[sub] for sub in obj.subindices})
    return out


OD = canopen.import_od(str(EDS_PATH), 1)


# ====================================================================== loading


@pytest.mark.parametrize("node_id", [1, 2])
def test_loads_without_any_warning_or_log(node_id: int, caplog: pytest.LogCaptureFixture) -> None:
    od = import_od_strictly(EDS_PATH, node_id, caplog)
    assert od[0x1400][1].default == 0x200 + node_id  # $NODEID resolved


def test_every_default_value_is_parsed() -> None:
    eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str  # type: ignore[assignment, method-assign]
    eds.read(EDS_PATH)
    all_entries = entries(OD)
    for section in eds.sections():
        if eds.has_option(section, "DefaultValue"):
            index, _, sub = section.partition("sub")
            key = (int(index, 16), int(sub or "0", 16))
            assert all_entries[key].default is not None, section


# ====================================================================== both directions


def test_every_object_the_behaviour_uses_is_in_the_eds_as_it_needs() -> None:
    all_entries = entries(OD)
    for key, obj in behaviour().items():
        var = all_entries.get(key)
        assert var is not None, f"0x{key[0]:04X}:{key[1]:02X} missing from the EDS"
        got = (var.data_type, var.access_type, bool(var.pdo_mappable))
        assert got == (obj.data_type, obj.access, obj.mappable), (hex(key[0]), key[1], got)
        writable = "w" in var.access_type
        assert writable == (obj.role in ("command", "setting", "boot")), (hex(key[0]), key[1])


def test_every_device_area_object_of_the_eds_is_handled_or_stored_only() -> None:
    structural = {(i, 0) for i, obj in OD.items()
                  if isinstance(i, int) and isinstance(obj, ODRecord | ODArray)}
    device_area = {k for k in entries(OD) if 0x2000 <= k[0] <= 0x7FFF} - structural
    used, kept = set(behaviour()), set(stored_only())
    assert not used & kept
    assert device_area - used - kept == set(), sorted(
        f"0x{i:04X}:{s:02X}" for i, s in device_area - used - kept)
    assert (used | kept) - device_area == set()


def test_stored_only_objects_hold_what_the_behaviour_assumes() -> None:
    all_entries = entries(OD)
    for key, (why, value) in stored_only().items():
        var = all_entries[key]
        assert var.access_type in ("ro", "const"), (hex(key[0]), why)
        assert var.default == value, (hex(key[0]), key[1], why)
    assert sum(1 << (m - 1) for m in MODES if m) == STORED_ONLY[(0x6502, 0)][1]
    with pytest.raises(ValueError):
        SetpointQueue(STORED_ONLY[(0x60C4, 1)][1] + 1)
    SetpointQueue(STORED_ONLY[(0x60C4, 1)][1])
    assert OD[0x2000].max == STORED_ONLY[(0x60C4, 1)][1]


# ====================================================================== the table is the truth


class AccessLog:
    """Device-area accesses of one ObjectStore: reads, device writes, host writes."""

    def __init__(self) -> None:
        self.reads: set[Key] = set()
        self.device_writes: set[Key] = set()
        self.host_writes: set[Key] = set()
        self.host: Key | None = None  # the object of the SDO download being handled

    def wrap(self, store: Any, maestro: Any) -> None:
        def reader(fn: Callable[..., Any]) -> Callable[..., Any]:
            def read(index: int, sub: int = 0) -> Any:
                if 0x2000 <= index <= 0x7FFF:
                    self.reads.add((index, sub))
                return fn(index, sub)
            return read

        def writer(fn: Callable[..., Any]) -> Callable[..., Any]:
            def write(index: int, sub: int, value: Any) -> Any:
                if 0x2000 <= index <= 0x7FFF:
                    host = self.host == (index, sub)  # else a consequence: the device's
                    (self.host_writes if host else self.device_writes).add((index, sub))
                return fn(index, sub, value)
            return write

        store.get, store.get_raw = reader(store.get), reader(store.get_raw)
        store.set, store.set_raw = writer(store.set), writer(store.set_raw)
        sdo_write = maestro.write

        def host_write(index: int, sub: int, data: bytes) -> None:
            self.host = (index, sub)
            try:
                sdo_write(index, sub, data)
            finally:
                self.host = None

        maestro.write = host_write

    @property
    def touched(self) -> set[Key]:
        return self.reads | self.device_writes | self.host_writes


@pytest.fixture
def scenario() -> Iterator[AccessLog]:
    """Axes 1–3 fitted, axis 4 not; everything a host and the drives make the Maestro do."""
    rig = ManualMaestroRig(drive_ids=(11, 12, 13), depth=2)
    log = AccessLog()
    try:
        log.wrap(rig.maestro.od, rig.maestro)
        rig.boot()
        rig.inject(0x000, bytes((0x01, 0x01)))  # NMT start: TPDOs sampled every SYNC
        rig.sdo_write(0x6060, 0, 7)
        for cw in (0x06, 0x07, 0x0F):
            rig.sdo_write(0x6040, 0, cw)
            rig.advance_cycles(1)
        for n in range(1, 8):  # an IP stream, one record per SYNC
            rig.sdo_write(0x6040, 0, 0x1F)
            rig.sdo_write(0x60C1, 2, 100)
            rig.sdo_write(0x60C1, 1, 100 * n)
            rig.advance_cycles(1)
        rig.sdo_write(0x60C4, 6, 0)  # queue cleared and disabled, then enabled again
        rig.sdo_write(0x60C4, 6, 1)
        rig.sdo_write(0x6040, 0, 0x0F)
        rig.sdo_write(0x60C0, 0, -1)  # forwarded to the drive
        rig.settle()
        rig.sdo_write(0x6060, 0, 8)  # CSP
        for n in range(1, 5):
            rig.sdo_write(0x607A, 0, 50 * n)
            rig.advance_cycles(1)
        rig.sdo_write(0x6040, 0, 0x06)  # no axis enabled: the depth may change
        rig.advance_cycles(1)
        rig.sdo_write(0x2000, 0, 3)
        rig.sdo_write(0x1006, 0, 40_000)  # a new period, forwarded to the drives
        rig.settle()
        rig.advance_cycles(1)
        rig.drives[0].force_emcy(0x8611, 0x20)  # a drive EMCY, forwarded
        rig.advance_cycles(1)
        rig.sdo_write(0x6040, 0, 0x80)  # fault reset
        rig.advance_cycles(2)
        yield log
    finally:
        rig.close()


def test_the_behaviour_touches_exactly_the_table(scenario: AccessLog) -> None:
    table = behaviour()
    name = lambda keys: sorted(f"0x{i:04X}:{s:02X}" for i, s in keys)  # noqa: E731
    assert name(scenario.touched - set(table)) == []  # nothing outside the table
    assert name(scenario.touched & set(stored_only())) == []
    axis1 = {key for key in AXIS_OBJECTS if key != (0x67FF, 0)}
    # per-axis arrays: all four written at reset, except queue fill (fitted axes, per
    # SYNC) and last drive EMCY (on an EMCY): axis 1 stands for those
    manufacturer = {k for k in MAESTRO_OBJECTS if k[0] not in (0x2004, 0x2005) or k[1] == 1}
    expected = manufacturer | axis1 | {axis_key((0x67FF, 0), 4)}
    assert name(expected - scenario.touched) == []  # every object used by this scenario
    live = {k for k in expected if table[k].role in ("live", "reset")}
    assert name(live - scenario.device_writes) == []
    commands = {k for k in expected if table[k].role in ("command", "setting")}
    assert name(commands - scenario.host_writes) == []
    boot = {k for k in expected if table[k].role == "boot"}
    assert name(boot - scenario.reads) == []
    # The host never wrote what the device owns (the EDS makes those read-only).
    assert name(scenario.host_writes & live) == []
