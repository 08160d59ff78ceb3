"""PDO engines of CiA 301 (§7.2.2, §7.5.2.33–36): mapping, remapping rules, TPDO and RPDO.

Mapping is compiled once, when the master finishes a remap (0x1600+n / 0x1A00+n sub 0) or
at reset, into a :class:`PdoLayout`: the keys to join for a TPDO and the byte slices to
cut for an RPDO, each RPDO field with its value check and store bound. Per SYNC a TPDO is
then one join of raw object-dictionary bytes and one frame; nothing is decoded. An RPDO
field is decoded once, for its range check and the device hook, then stored as received.
TPDO data is read from the object dictionary at send time, so there is no second copy of
the values to go stale.

Decisions where CiA 301 leaves a choice (documented here, tested in tests/canopen):

* COB-ID (:1) change of the CAN-ID while the PDO is valid (bit 31 = 0 before and after)
  → 0x06090030 (CiA 301 §7.5.2.35: "bits 0–29 shall not be changed while the PDO exists";
  invalid value is the code CiA 301 implementations use). Restricted CAN-IDs (CiA 301
  Table 4) and 29-bit identifiers → 0x06090030 as well. Bit 30 (RTR) is accepted and
  ignored: remote frames are not served.
* Transmission type (:2) may change while the PDO is valid. 241–251 are reserved and
  252/253 (RTR-only) are not supported → 0x06090030.
* Inhibit time (:3) and SYNC start value (:6) of a TPDO may not change while it is valid
  → 0x06090030 (CiA 301: "shall not be changed while the PDO exists"). The event timer
  (:5) may change at any time and restarts at once.
* Mapping (0x1600+n / 0x1A00+n) while the PDO is valid → 0x06040043. Entries while sub 0
  is not 0 → 0x08000022 (device state). An entry naming an object that does not exist →
  0x06020000 (sub-index missing: 0x06090011), one that may not be mapped (PDOMapping=0,
  a dummy in a TPDO, a write-only object in a TPDO, a read-only one in an RPDO) →
  0x06040041. Sub 0 = count: an entry whose length differs from the object's → 0x06040043,
  more than 64 bits in all → 0x06040042.
* A default (EDS) or saved mapping that cannot be compiled (an entry naming an object the
  dictionary lacks) marks the PDO invalid at reset: COB-ID bit 31 set, a warning naming
  the mapping and the PDO. Setting it valid again before a remap → 0x06040043.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from .sdo_abort import (
    DEVICE_STATE,
    NO_OBJECT,
    NO_SUBINDEX,
    NOT_MAPPABLE,
    PARAMETER_INCOMPATIBLE,
    PDO_TOO_LONG,
    VALUE_RANGE,
    SdoAbort,
)

if TYPE_CHECKING:
    from .clock import BenchClock, Timer
    from .od import ObjectStore

__all__ = [
    "PDO_NOT_VALID",
    "RPDO_COMM_BASE",
    "RPDO_MAP_BASE",
    "TPDO_COMM_BASE",
    "TPDO_MAP_BASE",
    "MappedField",
    "PdoLayout",
    "PdoParams",
    "Rpdo",
    "Tpdo",
    "build_layout",
    "check_mapping_entry",
    "is_restricted_can_id",
    "split_mapping_entry",
]

RPDO_COMM_BASE = 0x1400
RPDO_MAP_BASE = 0x1600
TPDO_COMM_BASE = 0x1800
TPDO_MAP_BASE = 0x1A00

PDO_NOT_VALID = 1 << 31
RTR_NOT_ALLOWED = 1 << 30
_EXTENDED = 1 << 29
_RESERVED_ID_BITS = 0x1FFFF800

MAX_PDO_BITS = 64
SYNC_TYPE_MAX = 240
EVENT_TYPES = frozenset({254, 255})


@dataclass(frozen=True, slots=True)
class MappedField:
    """One mapped object of a PDO, in frame order (what the decoder needs to name a value)."""

    name: str
    index: int
    sub: int
    bit_length: int
    data_type: int


def split_mapping_entry(raw: int) -> tuple[int, int, int]:
    """(index, sub-index, length in bits) of a mapping entry 0xIIIISSLL."""
    return (raw >> 16) & 0xFFFF, (raw >> 8) & 0xFF, raw & 0xFF


def is_restricted_can_id(can_id: int) -> bool:
    """CiA 301 Table 4: identifiers no PDO may use (NMT, SYNC/EMCY, TIME, SDO, NMT EC, LSS)."""
    return (
        can_id <= 0x07F
        or 0x101 <= can_id <= 0x180
        or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F
        or 0x6E0 <= can_id <= 0x6FF
        or can_id >= 0x701
    )


def check_mapping_entry(store: ObjectStore, raw: int, is_tpdo: bool) -> None:
    """Abort codes for writing ``raw`` to a mapping sub-index ≥ 1 (0 = empty entry is fine)."""
    if raw == 0:
        return
    index, sub, _bits = split_mapping_entry(raw)
    if not store.has(index, sub):
        raise SdoAbort(NO_SUBINDEX if index in store.indices() else NO_OBJECT)
    if not store.is_pdo_mappable(index, sub):
        raise SdoAbort(NOT_MAPPABLE, f"0x{index:04X}:{sub:02X} is not PDO-mappable")
    if store.size_of(index, sub) is None:
        raise SdoAbort(NOT_MAPPABLE, f"0x{index:04X}:{sub:02X} has no fixed size")
    dummy = store.is_dummy(index, sub)
    if is_tpdo:
        if dummy or not _readable(store, index, sub):
            raise SdoAbort(NOT_MAPPABLE, f"0x{index:04X}:{sub:02X} cannot be sent in a TPDO")
    elif not dummy and not _writable(store, index, sub):
        raise SdoAbort(NOT_MAPPABLE, f"0x{index:04X}:{sub:02X} cannot be received in an RPDO")


@dataclass(frozen=True, slots=True)
class PdoLayout:
    """A compiled mapping: fields in frame order, their keys and byte slices."""

    fields: tuple[MappedField, ...]
    #: (index, sub) per field, dummies included (TPDO: never any dummy).
    keys: tuple[tuple[int, int], ...]
    #: (index, sub, start, end, dummy) per field, for cutting an RPDO.
    slices: tuple[tuple[int, int, int, int, bool], ...]
    #: Frame length in bytes.
    size: int
    #: (index, sub, start, end, value check, store) per field but the dummies, for applying
    #: an RPDO: ``ObjectStore.value_check`` (the mapping already guarantees what else an
    #: SDO download would check: existence, access, length) and ``ObjectStore.raw_writer``.
    writes: tuple[tuple[int, int, int, int, Callable[[bytes], Any], Callable[[bytes], None]],
                  ...] = ()


EMPTY_LAYOUT = PdoLayout((), (), (), 0)


def build_layout(store: ObjectStore, entries: Sequence[int], is_tpdo: bool) -> PdoLayout:
    """Compile mapping entries (raw 0xIIIISSLL values) or raise the CiA 301 abort code."""
    fields: list[MappedField] = []
    slices: list[tuple[int, int, int, int, bool]] = []
    bits_total = 0
    for raw in entries:
        if raw == 0:
            raise SdoAbort(PARAMETER_INCOMPATIBLE, "empty mapping entry below the count")
        check_mapping_entry(store, raw, is_tpdo)
        index, sub, bits = split_mapping_entry(raw)
        if bits != store.bit_length(index, sub):
            raise SdoAbort(
                PARAMETER_INCOMPATIBLE,
                f"0x{index:04X}:{sub:02X} is {store.bit_length(index, sub)} bits, not {bits}",
            )
        bits_total += bits
        if bits_total > MAX_PDO_BITS:
            raise SdoAbort(PDO_TOO_LONG, f"{bits_total} bits mapped, at most {MAX_PDO_BITS}")
        var = store.entry(index, sub)
        start = (bits_total - bits) // 8
        fields.append(MappedField(var.qualname, index, sub, bits, int(var.data_type or 0)))
        slices.append((index, sub, start, start + bits // 8, store.is_dummy(index, sub)))
    writes = tuple((index, sub, start, end, store.value_check(index, sub),
                    store.raw_writer(index, sub))
                   for index, sub, start, end, dummy in slices if not dummy)
    return PdoLayout(
        tuple(fields), tuple((f.index, f.sub) for f in fields), tuple(slices), bits_total // 8,
        writes,
    )


@dataclass(frozen=True, slots=True)
class PdoParams:
    """A PDO communication parameter record as it stands in the object dictionary."""

    cob_id: int = 0
    valid: bool = False
    trans_type: int = 255
    inhibit_us: int = 0
    event_us: int = 0
    sync_start: int = 0


class _Pdo:
    """What TPDOs and RPDOs share: numbering, parameter loading and the SDO write rules."""

    is_tpdo = False
    COMM_BASE = RPDO_COMM_BASE
    MAP_BASE = RPDO_MAP_BASE

    def __init__(self, number: int, store: ObjectStore, clock: BenchClock) -> None:
        self.number = number
        self.comm_index = self.COMM_BASE + number - 1
        self.map_index = self.MAP_BASE + number - 1
        self.store = store
        self.clock = clock
        self.params = PdoParams()
        self.layout = EMPTY_LAYOUT
        self.load_problem: str | None = None

    # -- loading ------------------------------------------------------------------------

    def load(self) -> None:
        """Read parameters and mapping from the object dictionary (reset, after a write).

        A mapping the EDS or a saved set gets wrong (an entry naming an object the
        dictionary lacks, say) does not stop the node: the PDO is marked invalid (COB-ID
        bit 31 set in the dictionary, as a configuration tool would leave it) rather than
        sent as empty frames, and ``load_problem`` says why. The master may remap it and
        set it valid again.
        """
        store = self.store
        get = self._get
        cob_raw = get(self.comm_index, 1, PDO_NOT_VALID)
        self.params = PdoParams(
            cob_id=cob_raw & 0x7FF,
            valid=not cob_raw & PDO_NOT_VALID,
            trans_type=get(self.comm_index, 2, 255),
            inhibit_us=get(self.comm_index, 3, 0) * 100,
            event_us=get(self.comm_index, 5, 0) * 1000,
            sync_start=get(self.comm_index, 6, 0),
        )
        self.load_problem = None
        self._layout_changed()
        count = get(self.map_index, 0, 0)
        try:
            entries = [store.get(self.map_index, k) for k in range(1, count + 1)]
            self.layout = build_layout(store, entries, self.is_tpdo)
        except (SdoAbort, KeyError) as exc:
            self.layout = EMPTY_LAYOUT
            self.load_problem = f"mapping 0x{self.map_index:04X} unusable: {exc}"
            if self.params.valid and store.has(self.comm_index, 1):
                store.set(self.comm_index, 1, cob_raw | PDO_NOT_VALID)
                self.params = replace(self.params, valid=False)
                self.load_problem += (
                    f"; {self.kind} {self.number} marked invalid"
                    f" (0x{self.comm_index:04X}:01 bit 31 set)")

    @property
    def kind(self) -> str:
        """"TPDO" or "RPDO", for messages."""
        return "TPDO" if self.is_tpdo else "RPDO"

    def _layout_changed(self) -> None:
        """Hook for subclasses: the mapping is about to be recompiled."""

    def _get(self, index: int, sub: int, default: int) -> int:
        store = self.store
        return int(store.get(index, sub)) if store.has(index, sub) else default

    # -- SDO write rules ----------------------------------------------------------------

    def check_write(self, index: int, sub: int, value: int) -> None:
        """Raise :class:`SdoAbort` if CiA 301 forbids writing ``value`` to (index, sub) now."""
        if index == self.comm_index:
            self._check_comm(sub, value)
        elif index == self.map_index:
            self._check_map(sub, value)

    def _check_comm(self, sub: int, value: int) -> None:
        valid = self.params.valid
        if sub == 1:
            if value & (_EXTENDED | _RESERVED_ID_BITS):
                raise SdoAbort(VALUE_RANGE, "PDO COB-ID: 11-bit identifiers only")
            new_valid = not value & PDO_NOT_VALID
            can_id = value & 0x7FF
            if valid and new_valid and can_id != self.params.cob_id:
                raise SdoAbort(VALUE_RANGE, "set bit 31 before changing a PDO's COB-ID")
            if new_valid and is_restricted_can_id(can_id):
                raise SdoAbort(VALUE_RANGE, f"CAN-ID 0x{can_id:03X} is restricted (CiA 301)")
            if new_valid and not valid and self.load_problem is not None:
                raise SdoAbort(PARAMETER_INCOMPATIBLE, f"remap first: {self.load_problem}")
        elif sub == 2:
            if not (value <= SYNC_TYPE_MAX or value in EVENT_TYPES):
                raise SdoAbort(VALUE_RANGE, f"transmission type {value} is not supported")
        elif sub == 3:
            if self.is_tpdo and valid:
                raise SdoAbort(VALUE_RANGE, "inhibit time may change only while the PDO is invalid")
        elif sub == 6:
            if valid:
                raise SdoAbort(VALUE_RANGE, "SYNC start value may change only while invalid")
            if value > SYNC_TYPE_MAX:
                raise SdoAbort(VALUE_RANGE, "SYNC start value must be 0..240")

    def _check_map(self, sub: int, value: int) -> None:
        if self.params.valid:
            raise SdoAbort(PARAMETER_INCOMPATIBLE, "set bit 31 of the COB-ID before remapping")
        store = self.store
        if sub == 0:
            if value == 0:
                return
            entries = []
            for k in range(1, value + 1):
                if not store.has(self.map_index, k):
                    raise SdoAbort(PDO_TOO_LONG, f"0x{self.map_index:04X} has no entry {k}")
                entries.append(store.get(self.map_index, k))
            build_layout(store, entries, self.is_tpdo)  # compiled again by load() once stored
            return
        if self._get(self.map_index, 0, 0) != 0:
            raise SdoAbort(DEVICE_STATE, "write 0 to sub-index 0 before changing entries")
        check_mapping_entry(store, value, self.is_tpdo)

    @property
    def fields(self) -> list[MappedField]:
        """Current mapping, for the decoder."""
        return list(self.layout.fields)


class Tpdo(_Pdo):
    """One transmit PDO: SYNC-counted, acyclic-synchronous or event-driven sending.

    ``transmit(tpdo, data)`` is the node's gated send. ``active`` is "valid and the node is
    OPERATIONAL"; the node switches it with :meth:`activate` / :meth:`deactivate`.
    """

    is_tpdo = True
    COMM_BASE = TPDO_COMM_BASE
    MAP_BASE = TPDO_MAP_BASE

    def __init__(
        self,
        number: int,
        store: ObjectStore,
        clock: BenchClock,
        transmit: Callable[[Tpdo, bytes], None],
    ) -> None:
        super().__init__(number, store, clock)
        self._transmit = transmit
        self.active = False
        #: Data repeated while the node's TPDOs are frozen (a fault), else None.
        self.frozen: bytes | None = None
        self.freezing = False
        self.sent = 0
        self._countdown = 0
        self._waiting_start = False
        self._pending = False
        self._last: bytes | None = None
        self._inhibit_until = 0
        self._inhibit_timer: Timer | None = None
        self._event_timer: Timer | None = None
        self._event_due = 0
        self._compile()

    def load(self) -> None:
        super().load()
        self._compile()

    def _compile(self) -> None:
        """What each SYNC looks at, worked out when parameters and mapping are (re)read:
        the transmission kind and the reader that joins the mapped objects' bytes."""
        self._is_cyclic = self.cyclic
        self._is_acyclic = self.acyclic
        self._is_event = self.event_driven
        self._read = self.store.raw_reader(self.layout.keys)

    def _layout_changed(self) -> None:
        self.frozen = None  # a frozen TPDO holds data of its new layout from the next send

    # -- kind ---------------------------------------------------------------------------

    @property
    def cyclic(self) -> bool:
        """Transmission type 1–240: every n-th SYNC."""
        return 1 <= self.params.trans_type <= SYNC_TYPE_MAX

    @property
    def acyclic(self) -> bool:
        """Transmission type 0: at SYNC, only when the data changed or an event came."""
        return self.params.trans_type == 0

    @property
    def event_driven(self) -> bool:
        """Transmission types 254/255."""
        return self.params.trans_type in EVENT_TYPES

    # -- lifecycle ----------------------------------------------------------------------

    def activate(self) -> None:
        """Start sending (node OPERATIONAL and COB-ID valid); one send is due at once.

        Event-driven: sent now. Type 0: sent at the next SYNC. Types 1–240 count SYNCs
        from here (or wait for the SYNC start value when one is set).
        """
        self.deactivate()
        if not self.params.valid:
            return
        self.active = True
        self._restart_sync_count()
        self._pending = True
        self._last = None
        if self.event_driven:
            self.signal()
            self._arm_event_timer()

    def deactivate(self) -> None:
        """Stop sending and forget timers (leaving OPERATIONAL, invalidated, reset)."""
        self.active = False
        self._pending = False
        for timer in (self._inhibit_timer, self._event_timer):
            if timer is not None:
                timer.cancel()
        self._inhibit_timer = None
        self._event_timer = None
        self._inhibit_until = 0

    def retune(self) -> None:
        """Apply a live change of transmission type or event timer while active."""
        if not self.active:
            return
        self._restart_sync_count()
        if self._event_timer is not None:
            self._event_timer.cancel()
            self._event_timer = None
        if self.event_driven:
            self._arm_event_timer()

    # -- triggers -----------------------------------------------------------------------

    def on_sync(self, counter: int | None) -> None:
        """A SYNC arrived (node OPERATIONAL): send if this SYNC is ours."""
        if not self.active:
            return
        if self._is_cyclic:
            if self._waiting_start:
                if counter is None or counter != self.params.sync_start:
                    return
                self._waiting_start = False
                self._countdown = self.params.trans_type
                self._send()
                return
            self._countdown -= 1
            if self._countdown <= 0:
                self._countdown = self.params.trans_type
                self._send()
        elif self._is_acyclic:
            data = self._sample()
            if self._pending or data != self._last:
                self._send(data)

    def signal(self) -> None:
        """An application event (CiA 301): event-driven → send now or after inhibit;
        type 0 → send at the next SYNC; cyclic types ignore events."""
        if not self.active:
            return
        if self.acyclic:
            self._pending = True
            return
        if not self.event_driven:
            return
        now = self.clock.now_us
        if now >= self._inhibit_until:
            self._send()
        elif self._inhibit_timer is None or not self._inhibit_timer.active:
            self._inhibit_timer = self.clock.call_at(
                self._inhibit_until, self._inhibit_expired, name=f"tpdo{self.number}-inhibit"
            )

    # -- internals ----------------------------------------------------------------------

    def _restart_sync_count(self) -> None:
        self._countdown = self.params.trans_type if self.cyclic else 0
        self._waiting_start = self.cyclic and self.params.sync_start > 0

    def freeze(self, on: bool) -> None:
        """Fault: from now on repeat the current data (True), or follow the OD again."""
        self.freezing = on
        self.frozen = None
        if on:
            self.frozen = self._sample()

    def _sample(self) -> bytes:
        frozen = self.frozen
        if frozen is not None:
            return frozen
        data = self._read()
        if self.freezing:  # frozen after a remap: hold the first data of the new layout
            self.frozen = data
        return data

    def _send(self, data: bytes | None = None) -> None:
        if data is None:
            data = self._sample()
        self._pending = False
        self._last = data
        now = self.clock.now_us
        self._inhibit_until = now + self.params.inhibit_us
        if self._is_event and self.params.event_us:
            self._event_due = now + self.params.event_us
        self.sent += 1
        self._transmit(self, data)

    def _inhibit_expired(self) -> None:
        if self.active and self.event_driven:
            self._send()

    def _arm_event_timer(self) -> None:
        period = self.params.event_us
        if not period:
            return
        self._event_due = self.clock.now_us + period
        self._event_timer = self.clock.call_at(
            self._event_due, self._event_expired, name=f"tpdo{self.number}-event"
        )

    def _event_expired(self) -> None:
        if not self.active or not self.event_driven or not self.params.event_us:
            return
        timer = self._event_timer
        assert timer is not None
        now = self.clock.now_us
        if now < self._event_due:  # a send restarted the timer meanwhile (lazy re-arm)
            self.clock.reschedule(timer, self._event_due)
            return
        self.signal()
        if self._event_due <= now:  # held back by inhibit: count the period from now
            self._event_due = now + self.params.event_us
        self.clock.reschedule(timer, self._event_due)


class Rpdo(_Pdo):
    """One receive PDO: length check, buffering of synchronous data, write-through.

    ``apply(rpdo, data)`` writes a frame's fields through the node's device hooks;
    ``length_error(rpdo, data)`` reports a frame shorter than the mapping (EMCY 0x8210).
    """

    def __init__(
        self,
        number: int,
        store: ObjectStore,
        clock: BenchClock,
        apply: Callable[[Rpdo, bytes], None],
        length_error: Callable[[Rpdo, bytes], None],
    ) -> None:
        super().__init__(number, store, clock)
        self._apply = apply
        self._length_error = length_error
        self.buffered: bytes | None = None
        self.received = 0
        self._is_sync = self.synchronous

    def load(self) -> None:
        super().load()
        self._is_sync = self.synchronous  # what each frame looks at, set when (re)read

    @property
    def synchronous(self) -> bool:
        """Types 0–240: the data takes effect at the next SYNC."""
        return self.params.trans_type <= SYNC_TYPE_MAX

    def on_frame(self, data: bytes) -> bool:
        """A frame on this RPDO's COB-ID (node OPERATIONAL); False if it was too short.

        Longer frames are accepted (CiA 301): the bytes past the mapping are ignored.
        """
        if len(data) < self.layout.size:
            self._length_error(self, data)
            return False
        self.received += 1
        if self._is_sync:
            self.buffered = data
        else:
            self._apply(self, data)
        return True

    def on_sync(self) -> None:
        """Apply buffered synchronous data (latest frame wins)."""
        data, self.buffered = self.buffered, None
        if data is not None:
            self._apply(self, data)

    def discard(self) -> None:
        """Forget buffered data (leaving OPERATIONAL, reset)."""
        self.buffered = None


def _readable(store: ObjectStore, index: int, sub: int) -> bool:
    access = (store.entry(index, sub).access_type or "rw").lower()
    return "r" in access or access == "const"


def _writable(store: ObjectStore, index: int, sub: int) -> bool:
    return "w" in (store.entry(index, sub).access_type or "rw").lower()
