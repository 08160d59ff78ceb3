"""The object dictionary of one emulated node: values as raw little-endian bytes per (index, sub).

Why raw bytes: SDO and PDO both move bytes, so keeping the bytes makes the PDO engine's
per-SYNC work a dict lookup and a slice (`get_raw`/`set_raw`, or the `raw_reader` /
`raw_writer` a compiled mapping binds once), and the SDO path decodes only to check access,
length and range. Metadata (data type, access, limits, default, PDO
mappability) stays in canopen's `ODVariable`, built by `canopen.import_od(eds, node_id)`
with `$NODEID` already resolved.

Two kinds of access:

- device side (`get`/`set`, `get_raw`/`set_raw`): no access or range checks, `KeyError`
  for an entry that does not exist. The node's own code and the PDO engine use it.
- SDO side (`sdo_read`, `sdo_check_write`): every CiA 301 check, refusals as
  `SdoAbort(code)`. `sdo_check_write` only checks and decodes; the caller stores the bytes
  (`set_raw`) after its own rules and hooks agree, so a refused write never changes anything.

Sub-index 0 of a record/array is an ordinary UNSIGNED8 entry here (EDS access and limits
apply); object-specific sub-0 rules (0x1003:0 accepts only 0, the PDO-mapping procedure,
entries above the current count) belong to the node. A sub-index exists if and only if the
EDS defines it.

Variable-length types (VISIBLE_STRING, OCTET_STRING, UNICODE_STRING, DOMAIN) accept any
length from 0 to `max_length(index, sub)` bytes (default `DEFAULT_MAX_VAR_LENGTH`, per-entry
overrides in the constructor); longer writes abort with 0x06070012. Fixed-size types need
exactly their size (0x06070010).

An entry starts with (and resets to) its ParameterValue where the EDS/DCF gives one, else
its DefaultValue, else zero: "defaults" below means that value.

Dummy entries 0x0002–0x0007 (declared by the EDS's [DummyUsage]) are kept so RPDO mappings
may reference them: they are PDO-mappable, an SDO read gives the type's length in bits as
UNSIGNED32 and an SDO write is refused as read-only.
"""

from __future__ import annotations

import functools
import operator
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, Final

from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt
from canopen.objectdictionary.datatypes import IntegerN, UnsignedN

from hil.canopen.sdo_abort import (
    LENGTH_MISMATCH,
    LENGTH_TOO_HIGH,
    NO_OBJECT,
    NO_SUBINDEX,
    READ_ONLY,
    VALUE_RANGE,
    VALUE_TOO_HIGH,
    VALUE_TOO_LOW,
    WRITE_ONLY,
    SdoAbort,
)

__all__ = [
    "DEFAULT_MAX_VAR_LENGTH",
    "VARIABLE_LENGTH_TYPES",
    "Key",
    "ObjectStore",
    "SdoAbort",
    "Snapshot",
    "set_start_value",
    "start_value",
]

#: An object dictionary address: (index, sub-index).
Key = tuple[int, int]
#: Raw values of some entries, as `snapshot`/`defaults` return and `restore` takes.
Snapshot = dict[Key, bytes]

#: Largest value, in bytes, a variable-length entry accepts unless the constructor says else.
DEFAULT_MAX_VAR_LENGTH: Final = 4096

VARIABLE_LENGTH_TYPES: Final = frozenset(
    {dt.VISIBLE_STRING, dt.OCTET_STRING, dt.UNICODE_STRING, dt.DOMAIN}
)
_DUMMY_INDICES: Final = range(0x0001, 0x0008)
_U32 = struct.Struct("<L")


def start_value(var: ODVariable) -> Any:
    """The value an entry starts with: its ParameterValue where the EDS/DCF gives one (CiA
    306: the configured value; canopen's LocalNode reads it so), else its DefaultValue
    (None if neither)."""
    return var.value if var.value is not None else var.default


def set_start_value(var: ODVariable, value: Any) -> None:
    """Override what an entry starts with (a command-line or topology setting), over both
    the DefaultValue and any ParameterValue the EDS gives."""
    var.default = value
    var.value = value


class _Meta:
    """What the SDO checks and the codecs need per entry, worked out once so a check or a
    device write is a few comparisons and one pack (the PDO hot path goes through it)."""

    __slots__ = ("boolean", "codec", "dummy", "high", "integer", "low", "max_len", "odd_width",
                 "pack", "readable", "size", "unpack", "var", "writable")

    def __init__(self, var: ODVariable, max_len: int, dummy: bool) -> None:
        self.var = var
        self.dummy = dummy
        self.codec: Any = ODVariable.STRUCT_TYPES.get(var.data_type)  # struct-like or None
        self.size: int | None = self.codec.size if self.codec is not None else None
        self.max_len = max_len
        access = (var.access_type or "rw").lower()
        self.readable = "r" in access or access == "const"
        self.writable = "w" in access and not dummy
        self.integer = var.data_type in dt.INTEGER_TYPES
        self.boolean = var.data_type == dt.BOOLEAN
        # 24-, 40-, 48-, 56-bit integers: their pack cuts bytes off, so a value may not fit
        self.odd_width = isinstance(self.codec, (IntegerN, UnsignedN))
        #: The codec's pack when a value of the type packs to exactly what `encode` gives
        #: (any struct type but the odd widths): `ObjectStore.set`'s fast path.
        self.pack: Callable[[Any], bytes] | None = (
            self.codec.pack if self.codec is not None and not self.odd_width else None)
        #: The codec's unpack (a 1-tuple), None for variable-length types.
        self.unpack: Callable[[bytes], tuple[Any]] | None = (
            self.codec.unpack if self.codec is not None else None)
        # EDS limits, checked for fixed-size types only
        self.low = var.min if self.codec is not None else None
        self.high = var.max if self.codec is not None else None

    def decode(self, data: bytes) -> Any:
        """The value of raw bytes: int, float, bool, str or bytes."""
        if self.unpack is not None:
            return self.unpack(data)[0]
        if self.var.data_type in (dt.DOMAIN, dt.OCTET_STRING):
            return bytes(data)
        return self.var.decode_raw(data)

    def encode(self, value: Any) -> bytes:
        """Raw bytes of a value; ValueError if it does not fit the data type."""
        codec = self.codec
        if codec is not None:
            if self.integer:
                value = int(value)
            try:
                packed = codec.pack(value)
            except struct.error as exc:
                raise ValueError(f"{value!r} does not fit {self.var.name}: {exc}") from None
            if self.odd_width and codec.unpack(packed)[0] != value:
                raise ValueError(f"{value!r} does not fit {self.var.name}")
            return bytes(packed)
        if isinstance(value, (bytes, bytearray, memoryview)):
            return bytes(value)
        if self.var.data_type in (dt.DOMAIN, dt.OCTET_STRING):
            return bytes(value)
        return bytes(self.var.encode_raw(value))

    def check_value(self, data: bytes) -> Any:
        """The decoded value of ``data``, or `SdoAbort` for an invalid BOOLEAN or a value
        outside the EDS limits: the part of an SDO download's checks that depends on the
        value (existence, access and length are the caller's, or a compiled RPDO's)."""
        value = self.decode(data)
        if self.boolean and data[0] > 1:
            raise SdoAbort(VALUE_RANGE, "BOOLEAN must be 0 or 1")
        # (a NaN compares false with either limit: it is never out of range)
        low, high = self.low, self.high
        if low is not None and value < low:
            raise SdoAbort(VALUE_TOO_LOW, f"{value} < {low}")
        if high is not None and value > high:
            raise SdoAbort(VALUE_TOO_HIGH, f"{value} > {high}")
        return value


class ObjectStore:
    """Values of every entry of one node's object dictionary, with CiA 301 SDO checks."""

    def __init__(
        self,
        od: ObjectDictionary,
        max_var_length: int = DEFAULT_MAX_VAR_LENGTH,
        max_lengths: Mapping[Key, int] | None = None,
    ) -> None:
        self.od = od
        self._objects: dict[int, ODVariable | ODRecord | ODArray] = {}
        self._meta: dict[Key, _Meta] = {}
        self._values: dict[Key, bytes] = {}
        self._defaults: Snapshot = {}
        overrides = dict(max_lengths or {})
        for index, obj in od.items():
            if not isinstance(index, int):
                continue
            self._objects[index] = obj
            if isinstance(obj, ODVariable):
                members: Iterable[ODVariable] = [obj]
            else:
                members = [obj.subindices[s] for s in sorted(obj.subindices)]
            for var in members:
                key = (index, var.subindex if not isinstance(obj, ODVariable) else 0)
                meta = _Meta(
                    var,
                    overrides.get(key, max_var_length),
                    dummy=isinstance(obj, ODVariable) and index in _DUMMY_INDICES,
                )
                self._meta[key] = meta
                self._defaults[key] = self._default_bytes(meta)
        self._values = dict(self._defaults)

    # ----------------------------------------------------------------- metadata

    def __contains__(self, key: object) -> bool:
        return key in self._meta

    def __iter__(self) -> Iterator[Key]:
        return iter(sorted(self._meta))

    def __len__(self) -> int:
        return len(self._meta)

    def keys(self) -> list[Key]:
        """Every (index, sub) of the dictionary, sorted."""
        return sorted(self._meta)

    def indices(self) -> list[int]:
        """Every index of the dictionary, sorted."""
        return sorted(self._objects)

    def has(self, index: int, sub: int = 0) -> bool:
        """Whether (index, sub) exists."""
        return (index, sub) in self._meta

    def entry(self, index: int, sub: int = 0) -> ODVariable:
        """The canopen `ODVariable` of (index, sub): data type, access, limits, default."""
        return self._meta_of(index, sub).var

    def is_dummy(self, index: int, sub: int = 0) -> bool:
        """Whether (index, sub) is a dummy-mapping entry (0x0002–0x0007 from [DummyUsage])."""
        meta = self._meta.get((index, sub))
        return meta is not None and meta.dummy

    def is_pdo_mappable(self, index: int, sub: int = 0) -> bool:
        """Whether a PDO may map (index, sub): the EDS PDOMapping flag, or a dummy entry.

        Dummies are for RPDOs only (CiA 301); the PDO engine rejects them in TPDO mappings.
        An entry that does not exist is not mappable.
        """
        meta = self._meta.get((index, sub))
        return meta is not None and (meta.dummy or bool(meta.var.pdo_mappable))

    def bit_length(self, index: int, sub: int = 0) -> int:
        """Length in bits a PDO mapping entry must state for (index, sub).

        Fixed-size types give their size (BOOLEAN counts 8 bits: the EDS declares a mapping
        granularity of 8); variable-length types give the current value's length.
        """
        meta = self._meta_of(index, sub)
        if meta.size is not None:
            return meta.size * 8
        return len(self._values[(index, sub)]) * 8

    def size_of(self, index: int, sub: int = 0) -> int | None:
        """Size in bytes of a fixed-size entry, None for variable-length (or unknown) ones."""
        meta = self._meta.get((index, sub))
        return None if meta is None else meta.size

    def max_length(self, index: int, sub: int = 0) -> int:
        """Most bytes an SDO write may carry to (index, sub)."""
        meta = self._meta_of(index, sub)
        return meta.size if meta.size is not None else meta.max_len

    # -------------------------------------------------------------- device side

    def get_raw(self, index: int, sub: int = 0) -> bytes:
        """Raw little-endian bytes of (index, sub); the PDO hot path."""
        return self._values[(index, sub)]

    def raw_reader(self, keys: Sequence[Key]) -> Callable[[], bytes]:
        """A function returning the raw bytes of ``keys`` joined in order, bound once (a
        TPDO's data at each SYNC); KeyError now if an entry does not exist."""
        values = self._values
        for index, sub in keys:
            self._meta_of(index, sub)
        if not keys:
            return lambda: b""
        if len(keys) == 1:
            key = keys[0]
            return lambda: values[key]
        pick = operator.itemgetter(*keys)  # a tuple of the entries' bytes, in one call
        return lambda: b"".join(pick(values))

    def raw_writer(self, index: int, sub: int = 0) -> Callable[[bytes], None]:
        """A function storing raw bytes into (index, sub), bound once (a compiled RPDO field):
        `set_raw` without the look-up, for bytes of the right length; KeyError now if the
        entry does not exist."""
        self._meta_of(index, sub)
        return functools.partial(self._values.__setitem__, (index, sub))

    def set_raw(self, index: int, sub: int, data: bytes | bytearray | memoryview) -> None:
        """Store raw bytes without checks (the caller guarantees the length); KeyError if absent."""
        key = (index, sub)
        if key not in self._values:
            raise _no_entry(index, sub)
        self._values[key] = bytes(data)

    def get(self, index: int, sub: int = 0) -> Any:
        """Decoded value of (index, sub): int, float, bool, str or bytes."""
        key = (index, sub)
        meta = self._meta.get(key)
        if meta is None:
            raise _no_entry(index, sub)
        raw = self._values[key]
        unpack = meta.unpack  # the common case without the call to decode
        return unpack(raw)[0] if unpack is not None else meta.decode(raw)

    def set(self, index: int, sub: int, value: Any) -> None:
        """Encode and store a value without access or range checks (device-side write).

        Raises ValueError/TypeError if the value does not fit the data type at all.
        """
        key = (index, sub)
        meta = self._meta.get(key)
        if meta is None:
            raise _no_entry(index, sub)
        pack = meta.pack
        if pack is not None:  # the device's own values are plain ints and floats
            try:
                self._values[key] = pack(value)
                return
            except struct.error:
                pass  # not a plain value of the type: encode converts it, or says why
        self._values[key] = meta.encode(value)

    # ----------------------------------------------------------------- SDO side

    def check_exists(self, index: int, sub: int = 0) -> ODVariable:
        """The entry, or `SdoAbort` 0x06020000 (no object) / 0x06090011 (no sub-index)."""
        meta = self._meta.get((index, sub))
        if meta is None:
            raise SdoAbort(NO_SUBINDEX if index in self._objects else NO_OBJECT)
        return meta.var

    def sdo_read(self, index: int, sub: int = 0) -> bytes:
        """Bytes an SDO upload of (index, sub) returns, after the CiA 301 checks."""
        meta = self._meta.get((index, sub))
        if meta is None:
            raise SdoAbort(NO_SUBINDEX if index in self._objects else NO_OBJECT)
        if not meta.readable:
            raise SdoAbort(WRITE_ONLY)
        if meta.dummy:
            return _U32.pack(meta.size * 8 if meta.size else 0)
        return self._values[(index, sub)]

    def sdo_check_write(self, index: int, sub: int, data: bytes) -> Any:
        """Check an SDO download of `data` to (index, sub) and return the decoded value.

        Checks, in CiA 301 order: existence, access, length, data-type validity, EDS limits.
        Never changes the store.
        """
        meta = self._meta.get((index, sub))
        if meta is None:
            raise SdoAbort(NO_SUBINDEX if index in self._objects else NO_OBJECT)
        if not meta.writable:
            raise SdoAbort(READ_ONLY)
        if meta.size is not None:
            if len(data) != meta.size:
                raise SdoAbort(LENGTH_MISMATCH, f"{len(data)} bytes for a {meta.size}-byte entry")
        elif len(data) > meta.max_len:
            raise SdoAbort(LENGTH_TOO_HIGH, f"{len(data)} bytes, at most {meta.max_len}")
        return meta.check_value(bytes(data))

    def value_check(self, index: int, sub: int = 0) -> Callable[[bytes], Any]:
        """The value part of `sdo_check_write` for (index, sub), for a caller that has
        already made sure of existence, access and length (a compiled RPDO mapping): takes
        the entry's raw bytes, returns the decoded value or raises `SdoAbort`."""
        return self._meta_of(index, sub).check_value

    # -------------------------------------------------- defaults and snapshots

    def defaults(self, indices: Iterable[int] | None = None) -> Snapshot:
        """EDS default values of the given indices (all if None); `restore` applies them."""
        if indices is None:
            return dict(self._defaults)
        wanted = set(indices)
        return {k: v for k, v in self._defaults.items() if k[0] in wanted}

    def snapshot(self, indices: Iterable[int] | None = None) -> Snapshot:
        """Current raw values of the given indices (all if None), e.g. for 0x1010 "save"."""
        if indices is None:
            return dict(self._values)
        wanted = set(indices)
        return {k: v for k, v in self._values.items() if k[0] in wanted}

    def restore(self, snapshot: Mapping[Key, bytes]) -> None:
        """Put back the values of a snapshot (entries it does not hold are left alone).

        Raises KeyError, before changing anything, if it names an entry this store lacks.
        """
        unknown = [k for k in snapshot if k not in self._values]
        if unknown:
            raise KeyError(f"snapshot holds entries this store lacks: {unknown[:5]}")
        for key, data in snapshot.items():
            self._values[key] = bytes(data)

    def reset_to_defaults(self, indices: Iterable[int] | None = None) -> None:
        """Restore the EDS defaults of the given indices (all if None)."""
        self.restore(self.defaults(indices))

    # ----------------------------------------------------------------- helpers

    def _meta_of(self, index: int, sub: int) -> _Meta:
        try:
            return self._meta[(index, sub)]
        except KeyError:
            raise _no_entry(index, sub) from None

    @staticmethod
    def _default_bytes(meta: _Meta) -> bytes:
        """The value an entry starts with: the EDS/DCF ParameterValue if it has one, else its
        DefaultValue (CiA 306: ParameterValue is the configured value; canopen's LocalNode
        reads it the same way), else zero."""
        default = start_value(meta.var)
        if default is None:
            return bytes(meta.size or 0)
        return meta.encode(default)


def _no_entry(index: int, sub: int) -> KeyError:
    return KeyError(f"no entry 0x{index:04X}:{sub:02X}")
