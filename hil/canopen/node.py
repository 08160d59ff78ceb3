"""The CiA 301 slave every emulated device stands on: ``EmulatedNode``.

It joins the single-purpose parts (NMT table, EMCY producer, heartbeat producer/consumer,
SYNC producer, TPDO/RPDO engines, SDO server, parameter store) to one object dictionary
(``ObjectStore``) and one hub, and enforces the CiA 301 rules that need all of them at
once: what each NMT state allows, what an SDO write may change and what it changes live,
what a reset brings back. canopen's ``LocalNode`` is not used (see docs/design): only its
EDS parser builds the dictionary (through hil/canopen/eds.py, which repairs what it misses).

Passive (Lely-style): everything runs from hub handlers and bench-clock timers in the
loop thread; nothing reads the wall clock.

Device classes subclass it and override the hooks (all no-ops here):

* ``on_od_read(index, sub)`` — refresh a value before an SDO upload reads it.
* ``on_od_write(index, sub, value)`` — an SDO or RPDO write is about to be stored; raise
  ``SdoAbort`` to refuse it (an RPDO field refused this way is skipped).
* ``on_sync(counter)`` — a SYNC (PRE-OPERATIONAL or OPERATIONAL). Order at each SYNC:
  buffered synchronous RPDOs are applied, then ``on_sync``, then the synchronous TPDOs
  are sampled and sent, so TPDOs carry what the device computed for this SYNC.
* ``on_nmt_state(old, new)`` — after a state change; on entering OPERATIONAL it runs
  before the TPDOs start, so their first frames carry the device's values.
* ``on_rpdo(number)`` — after an RPDO's fields were written.
* ``on_heartbeat_lost(node_id)`` — a watched peer's heartbeat is missing (after EMCY 0x8130,
  before the NMT reaction that 0x1029:1 asks for: 0 = OPERATIONAL → PRE-OPERATIONAL,
  1 = none, 2 = STOPPED).
* ``on_reset(kind)`` — power-on, reset node, reset communication: the object dictionary
  has just been restored (defaults or saved set), the node is INITIALISING, nothing has
  been sent yet.

Decisions where CiA 301 leaves room (PDO-specific ones are in pdo.py):

* Reset communication restores 0x1000–0x1FFF except the status objects 0x1001–0x1003:
  errors still present stay active and in the history. Reset node and power-on clear them:
  no error is active and the history is empty (0x1003:0 = 0, entries 0), whatever
  DefaultValue the EDS gives 0x1003:0 (CiA 301 counts only errors that occurred).
* Saved sets (0x1010) hold the writable entries of their area; 0x1001–0x1003 and
  0x1010/0x1011 themselves are never saved. 0x1011 "load" forgets the saved set at once,
  so the next reset loads the EDS defaults (the values in use stay until then).
  Sub-indices other than 1–3, or a wrong signature, abort with 0x08000020.
* EMCY and SYNC are not sent while STOPPED; an error raised then still sets 0x1001 and
  enters 0x1003. EMCY 0x8210 (short RPDO) is reset by the next RPDO of right length,
  0x8130 (heartbeat lost; manufacturer byte 0 = the peer's id) once every watched peer is
  heard again.
* A SYNC frame with more than one data byte is ignored; a heartbeat is not sent on NMT
  state changes (only every 0x1017 ms). RPDO deadline monitoring (0x1400:5) is not done.
* Fault switches (``silence_heartbeat``, ``freeze_tpdos``) stay as set through resets
  and power cycles until switched off; bus-off ends with a power cycle.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import can
from canopen.objectdictionary import ObjectDictionary

from .eds import load_od
from .emcy import ActiveError, EmcyProducer, ErrorRegister
from .heartbeat import (
    CONSUMER_INDEX,
    HEARTBEAT_BASE,
    PRODUCER_INDEX,
    HeartbeatConsumer,
    HeartbeatProducer,
)
from .nmt import (
    NMT_COB_ID,
    NmtCommand,
    NmtState,
    ResetKind,
    parse_nmt_command,
    target_state,
)
from .od import ObjectStore
from .pdo import (
    RPDO_COMM_BASE,
    RPDO_MAP_BASE,
    TPDO_COMM_BASE,
    TPDO_MAP_BASE,
    MappedField,
    Rpdo,
    Tpdo,
)
from .sdo_abort import CANNOT_STORE, SdoAbort
from .sdo_server import SdoServer
from .store import ParamArea, ParameterStore, area_of
from .sync import (
    COB_ID_INDEX,
    OVERFLOW_INDEX,
    PERIOD_INDEX,
    SyncConfig,
    SyncProducer,
    check_sync_write,
)

if TYPE_CHECKING:
    from .clock import BenchClock, Timer
    from .hub import FrameHub, Subscription

__all__ = [
    "EMCY_HEARTBEAT",
    "EMCY_RPDO_LENGTH",
    "LOAD_SIGNATURE",
    "SAVE_SIGNATURE",
    "EmulatedNode",
]

log = logging.getLogger(__name__)

SAVE_SIGNATURE = 0x65766173  # "save", little-endian
LOAD_SIGNATURE = 0x64616F6C  # "load", little-endian
STORE_INDEX = 0x1010
RESTORE_INDEX = 0x1011
DEVICE_TYPE_INDEX = 0x1000
IDENTITY_INDEX = 0x1018
ERROR_BEHAVIOUR_INDEX = 0x1029

EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
EMCY_RPDO_LENGTH = 0x8210  # PDO not processed due to length error

SDO_RX_BASE = 0x600
SDO_TX_BASE = 0x580

#: The states the per-frame handlers compare with, looked up once (an enum attribute or
#: property costs a lookup per frame): OPERATIONAL, and those that allow EMCY and SYNC.
_OPERATIONAL = NmtState.OPERATIONAL
_EMCY_AND_SYNC_STATES = frozenset(s for s in NmtState if s.allows_emcy_and_sync)

#: Status objects: neither saved by 0x1010 nor brought back by reset communication.
_STATUS_OBJECTS = frozenset({0x1001, 0x1002, 0x1003, STORE_INDEX, RESTORE_INDEX})
_MAX_PDOS = 512


class EmulatedNode:
    """A CiA 301 slave on a :class:`FrameHub` (see the module docstring for the hooks).

    ``eds`` is a path or a canopen ``ObjectDictionary`` (already resolved for ``node_id``).
    ``store`` keeps saved parameters across resets and power cycles; the bench passes the
    same one to every node (a private one is made when omitted). Class attributes
    ``device_type`` (0x1000) and ``identity`` (0x1018 sub → value) override the EDS.
    Nothing happens on the bus until :meth:`power_on`.
    """

    device_type: ClassVar[int | None] = None
    identity: ClassVar[Mapping[int, int]] = {}

    def __init__(
        self,
        eds: str | Path | ObjectDictionary,
        node_id: int,
        hub: FrameHub,
        clock: BenchClock,
        store: ParameterStore | None = None,
        name: str | None = None,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id must be 1..127, not {node_id}")
        od = eds if isinstance(eds, ObjectDictionary) else load_od(eds, node_id)
        self.node_id = node_id
        self.hub = hub
        self.clock = clock
        self.params = store if store is not None else ParameterStore()
        self.name = name or f"node{node_id}"
        self.od = ObjectStore(od)
        self.state = NmtState.INITIALISING
        #: Last SYNC counter seen (None: SYNC without counter) and SYNCs seen since boot.
        self.sync_counter: int | None = None
        self.syncs_seen = 0

        self._powered = False
        self._bus_off = False
        self._bus_off_timer: Timer | None = None
        self._power_timer: Timer | None = None
        self._hb_silent = False
        self._tpdo_silent = False
        self._heartbeat_id = HEARTBEAT_BASE + node_id
        self._sdo_tx_id = SDO_TX_BASE + node_id

        self.emcy = EmcyProducer(self.od, clock, self._send_emcy)
        self.heartbeat = HeartbeatProducer(clock, self._beat)
        self.hb_consumer = HeartbeatConsumer(clock, self._peer_lost, self._peer_restored)
        self.sync_producer = SyncProducer(clock, self._produce_sync)
        self._sync_config = SyncConfig()
        indices = set(self.od.indices())
        self.tpdos: dict[int, Tpdo] = {
            n: Tpdo(n, self.od, clock, self._transmit_tpdo)
            for n in range(1, _MAX_PDOS + 1)
            if TPDO_COMM_BASE + n - 1 in indices
        }
        self.rpdos: dict[int, Rpdo] = {
            n: Rpdo(n, self.od, clock, self._apply_rpdo, self._rpdo_length_error)
            for n in range(1, _MAX_PDOS + 1)
            if RPDO_COMM_BASE + n - 1 in indices
        }
        self.sdo = SdoServer(node_id, self, self._send_sdo, clock)

        # Hot-path dispatch tables, rebuilt whenever PDO parameters or the state change.
        self._sync_tpdos: tuple[Tpdo, ...] = ()
        self._sync_rpdos: tuple[Rpdo, ...] = ()
        self._event_watch: dict[tuple[int, int], tuple[Tpdo, ...]] = {}
        self._layouts: dict[int, list[MappedField]] = {}

        self._fixed_subs: list[Subscription] = []
        self._sync_sub: Subscription | None = None
        self._rpdo_subs: dict[int, Subscription] = {}
        self._hb_subs: dict[int, Subscription] = {}

    # ================================================================== device hooks

    def on_od_read(self, index: int, sub: int) -> None:
        """Refresh (index, sub) before an SDO upload reads it (default: nothing)."""

    def on_od_write(self, index: int, sub: int, value: Any) -> None:
        """An SDO/RPDO write of ``value`` is about to be stored; raise SdoAbort to refuse."""

    def on_sync(self, counter: int | None) -> None:
        """A SYNC arrived (runs before the synchronous TPDOs are sampled)."""

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        """The NMT state changed from ``old`` to ``new``."""

    def on_rpdo(self, number: int) -> None:
        """RPDO ``number``'s data has just been written to the object dictionary."""

    def on_heartbeat_lost(self, node_id: int) -> None:
        """The heartbeat of watched node ``node_id`` is missing."""

    def on_reset(self, kind: ResetKind) -> None:
        """The object dictionary has just been restored for a reset of ``kind``."""

    def heartbeat_emcy_data(self, node_id: int) -> bytes:
        """Manufacturer bytes of the EMCY 0x8130 for a lost peer (default: its node id)."""
        return bytes((node_id,))

    # ================================================================== lifecycle

    def power_on(self) -> None:
        """Boot: INITIALISING → boot-up frame (0x700+id, [0x00]) → PRE-OPERATIONAL."""
        if self._power_timer is not None:
            self._power_timer.cancel()
            self._power_timer = None
        if not self._fixed_subs:
            self._fixed_subs = [
                self.hub.subscribe(NMT_COB_ID, self._on_nmt, self.name),
                self.hub.subscribe(SDO_RX_BASE + self.node_id, self._on_sdo, self.name),
            ]
        self._powered = True
        self._boot(ResetKind.POWER)

    def power_off(self) -> None:
        """Unplugged: no frames in or out, every timer stopped, volatile state gone."""
        old = self.state
        self._stop_runtime()
        self._powered = False
        self._bus_off = False
        for timer in (self._bus_off_timer, self._power_timer):
            if timer is not None:
                timer.cancel()
        self._bus_off_timer = self._power_timer = None
        for sub in self._fixed_subs:
            self.hub.unsubscribe(sub)
        self._fixed_subs = []
        self.state = NmtState.INITIALISING
        if old is not NmtState.INITIALISING:
            self.on_nmt_state(old, NmtState.INITIALISING)

    @property
    def powered(self) -> bool:
        """True between :meth:`power_on` and :meth:`power_off`."""
        return self._powered

    @property
    def online(self) -> bool:
        """True while the node can send and receive (powered and not bus-off)."""
        return self._powered and not self._bus_off

    # ================================================================== device API

    def od_set_by_device(self, index: int, sub: int, value: Any) -> None:
        """Device-side write (no SDO checks); a changed value mapped into an event-driven
        TPDO is an application event for it (CiA 301 types 254/255)."""
        watchers = self._event_watch.get((index, sub))
        if watchers is None:
            self.od.set(index, sub, value)
            return
        before = self.od.get_raw(index, sub)
        self.od.set(index, sub, value)
        if self.od.get_raw(index, sub) != before:
            for tpdo in watchers:
                tpdo.signal()

    def tpdo_event(self, number: int) -> None:
        """Signal an application event for TPDO ``number`` (types 0, 254, 255)."""
        self.tpdos[number].signal()

    def raise_error(self, code: int, register_bits: int, manufacturer: bytes = b"") -> bool:
        """Make an error active: EMCY frame, 0x1001, 0x1003 (see :class:`EmcyProducer`)."""
        return self.emcy.raise_error(code, register_bits, manufacturer)

    def clear_error(self, code: int) -> bool:
        """Make an error inactive; error-reset EMCY when none is left."""
        return self.emcy.clear_error(code)

    @property
    def active_errors(self) -> dict[int, ActiveError]:
        """Active errors by EMCY code."""
        return self.emcy.active

    def pdo_layout(self, cob_id: int) -> list[MappedField] | None:
        """Current mapping of the valid PDO on ``cob_id`` (for the decoder), else None."""
        fields = self._layouts.get(cob_id)
        return None if fields is None else list(fields)

    # ================================================================== node-level faults

    def silence_heartbeat(self, on: bool) -> None:
        """Stop (True) or resume (False) sending heartbeats; everything else goes on."""
        self._hb_silent = bool(on)

    def freeze_tpdos(self, on: bool, *, silent: bool = False) -> None:
        """Freeze TPDO data (True) or let it follow the dictionary again (False).

        Frozen TPDOs keep their schedule but repeat the data of the moment of freezing (a
        hung application behind a live CAN stack); ``silent=True`` sends no TPDO at all.
        """
        self._tpdo_silent = bool(on) and silent
        for tpdo in self.tpdos.values():
            tpdo.freeze(bool(on))

    def force_emcy(self, code: int, register_bits: int = 0x01, manufacturer: bytes = b"") -> None:
        """Send an EMCY now, as if the error had occurred (it becomes active; clear it with
        :meth:`clear_error`)."""
        self.emcy.raise_error(code, register_bits, manufacturer, force=True)

    def power_cycle(self, off_us: int = 0) -> None:
        """Power off, then boot again after ``off_us`` µs of bench time (saved sets kept)."""
        self.power_off()
        if off_us <= 0:
            self.power_on()
        else:
            self._power_timer = self.clock.call_later(off_us, self.power_on, name="power-on")

    def bus_off(self, duration_us: int) -> None:
        """CAN controller bus-off for ``duration_us``: nothing in or out, then error-active
        again with the state kept (no boot-up), as a controller's automatic recovery does."""
        if not self._powered:
            return
        self._bus_off = True
        if self._bus_off_timer is not None:
            self._bus_off_timer.cancel()
        self._bus_off_timer = self.clock.call_later(duration_us, self._bus_on, name="bus-off")

    def _bus_on(self) -> None:
        self._bus_off = False
        self._bus_off_timer = None

    # ================================================================== ObjectAccess

    def read(self, index: int, sub: int) -> bytes:
        """SDO upload: device hook, then the dictionary's checks."""
        self.on_od_read(index, sub)
        return self.od.sdo_read(index, sub)

    def write(self, index: int, sub: int, data: bytes) -> None:
        """SDO download: dictionary checks, node rules, device hook, store, live effects."""
        value = self.od.sdo_check_write(index, sub, data)
        store = self._check_rules(index, sub, value)
        self.on_od_write(index, sub, value)
        if store:
            self.od.set_raw(index, sub, data)
        self._apply_write(index, sub, value)

    def size_of(self, index: int, sub: int) -> int | None:
        """Size of a fixed-size entry (expedited downloads without size indication)."""
        return self.od.size_of(index, sub)

    # -- the node's own write rules -------------------------------------------------------

    def _check_rules(self, index: int, sub: int, value: Any) -> bool:
        """Raise SdoAbort if CiA 301 forbids the write; False if it must not be stored."""
        if index < 0x1000 or index > 0x1BFF:
            return True
        if index in (STORE_INDEX, RESTORE_INDEX):
            signature = SAVE_SIGNATURE if index == STORE_INDEX else LOAD_SIGNATURE
            if value != signature or not ParamArea.for_subindex(sub):
                raise SdoAbort(CANNOT_STORE, "wrong signature or sub-index")
            return False
        if index in (0x1003, 0x1014):
            self.emcy.check_write(index, sub, value)
            return index != 0x1003
        if index in (COB_ID_INDEX, OVERFLOW_INDEX):
            check_sync_write(index, value, self._sync_config)
        elif index == CONSUMER_INDEX and sub > 0:
            entries = {s: self.od.get(CONSUMER_INDEX, s) for s in self._consumer_subs()}
            HeartbeatConsumer.check_entry(entries, sub, value)
        else:
            pdo = self._pdo_for(index)
            if pdo is not None:
                pdo.check_write(index, sub, value)
        return True

    def _apply_write(self, index: int, sub: int, value: Any) -> None:
        """Live effect of a stored write (CiA 301: communication changes act at once)."""
        if index < 0x1000 or index > 0x1BFF:
            return
        if index == STORE_INDEX:
            self._save(ParamArea.for_subindex(sub))
        elif index == RESTORE_INDEX:
            self.params.clear(self.node_id, ParamArea.for_subindex(sub))
        elif index == 0x1003:
            self.emcy.clear_history()
        elif index in (0x1014, 0x1015):
            self.emcy.reload()
        elif index in (COB_ID_INDEX, PERIOD_INDEX, OVERFLOW_INDEX):
            self._load_sync()
        elif index == CONSUMER_INDEX and sub > 0:
            self.hb_consumer.set_entry(sub, value)
            self._refresh_hb_subs()
        elif index == PRODUCER_INDEX:
            self.heartbeat.set_time_ms(value)
        else:
            pdo = self._pdo_for(index)
            if pdo is not None:
                self._reload_pdo(pdo)

    def _pdo_for(self, index: int) -> Tpdo | Rpdo | None:
        if RPDO_COMM_BASE <= index < RPDO_MAP_BASE:
            return self.rpdos.get(index - RPDO_COMM_BASE + 1)
        if RPDO_MAP_BASE <= index < TPDO_COMM_BASE:
            return self.rpdos.get(index - RPDO_MAP_BASE + 1)
        if TPDO_COMM_BASE <= index < TPDO_MAP_BASE:
            return self.tpdos.get(index - TPDO_COMM_BASE + 1)
        if TPDO_MAP_BASE <= index < TPDO_MAP_BASE + 0x200:
            return self.tpdos.get(index - TPDO_MAP_BASE + 1)
        return None

    # -- 0x1010 / 0x1011 ------------------------------------------------------------------

    def _save(self, areas: tuple[ParamArea, ...]) -> None:
        values = self.od.snapshot()
        for area in areas:
            chosen = {
                key: raw
                for key, raw in values.items()
                if area_of(key[0]) is area
                and key[0] not in _STATUS_OBJECTS
                and "w" in (self.od.entry(*key).access_type or "").lower()
            }
            self.params.save(self.node_id, area, chosen)

    def _restore_area(self, area: ParamArea, kind: ResetKind) -> None:
        """Defaults of ``area`` (status objects kept on reset communication), then its saved set."""
        keep_status = kind is ResetKind.COMMUNICATION
        defaults = {
            key: raw
            for key, raw in self.od.defaults().items()
            if area_of(key[0]) is area and not (keep_status and key[0] in _STATUS_OBJECTS)
        }
        self.od.restore(defaults)
        saved = self.params.load(self.node_id, area)
        self.od.restore({k: v for k, v in saved.items() if k in self.od})

    def _apply_overrides(self) -> None:
        if self.device_type is not None and self.od.has(DEVICE_TYPE_INDEX, 0):
            self.od.set(DEVICE_TYPE_INDEX, 0, self.device_type)
        for sub, value in self.identity.items():
            if self.od.has(IDENTITY_INDEX, sub):
                self.od.set(IDENTITY_INDEX, sub, value)

    # ================================================================== resets

    def _boot(self, kind: ResetKind) -> None:
        """The reset sequence shared by power-on, reset node and reset communication."""
        old = self.state
        self._stop_runtime()
        self.state = NmtState.INITIALISING
        if old is not NmtState.INITIALISING:
            self.on_nmt_state(old, NmtState.INITIALISING)
        if kind is not ResetKind.COMMUNICATION:
            other = {k: v for k, v in self.od.defaults().items() if area_of(k[0]) is None}
            self.od.restore(other)
            self._restore_area(ParamArea.APPLICATION, kind)
        self._restore_area(ParamArea.COMMUNICATION, kind)
        self._apply_overrides()
        self.emcy.reset(clear_errors=kind is not ResetKind.COMMUNICATION)
        self.sync_counter = None
        self.syncs_seen = 0
        self.on_reset(kind)
        self._start_runtime()
        self._send(self._heartbeat_id, b"\x00")  # boot-up
        self.state = NmtState.PRE_OPERATIONAL
        self.on_nmt_state(NmtState.INITIALISING, NmtState.PRE_OPERATIONAL)

    def _stop_runtime(self) -> None:
        """Cancel every timer and transfer; drop dynamic subscriptions."""
        self.heartbeat.stop()
        self.hb_consumer.stop()
        self.sync_producer.stop()
        self.emcy.reset(clear_errors=False)
        self.sdo.cancel()
        for tpdo in self.tpdos.values():
            tpdo.deactivate()
        for rpdo in self.rpdos.values():
            rpdo.discard()
        for sub in (*self._rpdo_subs.values(), *self._hb_subs.values()):
            self.hub.unsubscribe(sub)
        self._rpdo_subs.clear()
        self._hb_subs.clear()
        if self._sync_sub is not None:
            self.hub.unsubscribe(self._sync_sub)
            self._sync_sub = None
        self._sync_tpdos = ()
        self._sync_rpdos = ()
        self._event_watch = {}
        self._layouts = {}

    def _start_runtime(self) -> None:
        """Everything the restored dictionary says: PDOs, SYNC, heartbeat, EMCY."""
        for pdo in (*self.tpdos.values(), *self.rpdos.values()):
            pdo.load()
            if pdo.load_problem:
                log.warning("%s: %s", self.name, pdo.load_problem)
        for rpdo in self.rpdos.values():
            self._refresh_rpdo_sub(rpdo)
        self._rebuild_tables()
        self._load_sync()
        self.hb_consumer.configure(
            {s: self.od.get(CONSUMER_INDEX, s) for s in self._consumer_subs()}
        )
        self._refresh_hb_subs()
        if self.od.has(PRODUCER_INDEX, 0):
            self.heartbeat.set_time_ms(self.od.get(PRODUCER_INDEX, 0))
        self.emcy.reload()

    # ================================================================== NMT

    def _on_nmt(self, msg: can.Message) -> None:
        if not self.online or self.state is NmtState.INITIALISING or msg.is_remote_frame:
            return
        command = parse_nmt_command(msg.data, self.node_id)
        if command is None:
            return
        if command is NmtCommand.RESET_NODE:
            self._boot(ResetKind.NODE)
        elif command is NmtCommand.RESET_COMMUNICATION:
            self._boot(ResetKind.COMMUNICATION)
        else:
            new = target_state(command)
            assert new is not None
            self.set_state(new)

    def set_state(self, new: NmtState) -> None:
        """Enter STOPPED, PRE-OPERATIONAL or OPERATIONAL (as the NMT command would)."""
        old = self.state
        if new is old or new is NmtState.INITIALISING or not self._powered:
            return
        self.state = new
        if old is NmtState.OPERATIONAL:
            for tpdo in self.tpdos.values():
                tpdo.deactivate()
            for rpdo in self.rpdos.values():
                rpdo.discard()
        if not new.allows_sdo:
            self.sdo.cancel()
        self.on_nmt_state(old, new)
        if new is NmtState.OPERATIONAL and self.state is NmtState.OPERATIONAL:
            for tpdo in self.tpdos.values():
                if tpdo.params.valid:
                    tpdo.activate()
        self._rebuild_tables()

    # ================================================================== SDO

    def _on_sdo(self, msg: can.Message) -> None:
        if self.online and self.state.allows_sdo and not msg.is_remote_frame:
            self.sdo.on_request(msg.data)

    def _send_sdo(self, data: bytes) -> None:
        if self.state.allows_sdo:
            self._send(self._sdo_tx_id, data)

    # ================================================================== SYNC

    def _load_sync(self) -> None:
        od = self.od
        self._sync_config = SyncConfig.from_values(
            od.get(COB_ID_INDEX, 0) if od.has(COB_ID_INDEX, 0) else 0x80,
            od.get(PERIOD_INDEX, 0) if od.has(PERIOD_INDEX, 0) else 0,
            od.get(OVERFLOW_INDEX, 0) if od.has(OVERFLOW_INDEX, 0) else 0,
        )
        cob = self._sync_config.cob_id
        if self._sync_sub is None or self._sync_sub.cob_id != cob:
            if self._sync_sub is not None:
                self.hub.unsubscribe(self._sync_sub)
            self._sync_sub = self.hub.subscribe(cob, self._on_sync_frame, self.name)
        self.sync_producer.configure(self._sync_config)

    def _on_sync_frame(self, msg: can.Message) -> None:
        if not self.online or self.state not in _EMCY_AND_SYNC_STATES or msg.is_remote_frame:
            return
        data = msg.data
        if len(data) > 1:
            return  # not a SYNC (CiA 301: 0 or 1 data byte)
        self._process_sync(data[0] if data else None)

    def _produce_sync(self, counter: int | None) -> None:
        if not self.online or self.state not in _EMCY_AND_SYNC_STATES:
            return
        self._send(self._sync_config.cob_id, b"" if counter is None else bytes((counter,)))
        self._process_sync(counter)  # the hub never hands a node its own frames

    def _process_sync(self, counter: int | None) -> None:
        self.sync_counter = counter
        self.syncs_seen += 1
        for rpdo in self._sync_rpdos:
            rpdo.on_sync()
        self.on_sync(counter)
        for tpdo in self._sync_tpdos:
            tpdo.on_sync(counter)

    # ================================================================== PDOs

    def _reload_pdo(self, pdo: Tpdo | Rpdo) -> None:
        """A PDO parameter was written: reread it and apply the change live."""
        was = pdo.params
        pdo.load()
        now = pdo.params
        if isinstance(pdo, Tpdo):
            operational = self.state is NmtState.OPERATIONAL
            if not now.valid or not operational:
                pdo.deactivate()
            elif not was.valid or not pdo.active:
                pdo.activate()
            elif (was.trans_type, was.event_us) != (now.trans_type, now.event_us):
                pdo.retune()
        else:
            if not pdo.synchronous or not now.valid:
                pdo.discard()
            self._refresh_rpdo_sub(pdo)
        self._rebuild_tables()

    def _refresh_rpdo_sub(self, rpdo: Rpdo) -> None:
        current = self._rpdo_subs.get(rpdo.number)
        wanted = rpdo.params.cob_id if rpdo.params.valid else None
        if current is not None and current.cob_id == wanted:
            return
        if current is not None:
            self.hub.unsubscribe(current)
            del self._rpdo_subs[rpdo.number]
        if wanted is not None:
            self._rpdo_subs[rpdo.number] = self.hub.subscribe(
                wanted, functools.partial(self._on_rpdo_frame, rpdo), self.name
            )

    def _rebuild_tables(self) -> None:
        """Precompute what SYNC, device events and the decoder look at."""
        tpdos = [t for t in self.tpdos.values() if t.active]
        self._sync_tpdos = tuple(t for t in tpdos if t.cyclic or t.acyclic)
        operational = self.state is NmtState.OPERATIONAL
        self._sync_rpdos = tuple(
            r for r in self.rpdos.values() if operational and r.params.valid and r.synchronous
        )
        watch: dict[tuple[int, int], list[Tpdo]] = {}
        for tpdo in self.tpdos.values():
            if tpdo.params.valid and tpdo.event_driven:
                for key in tpdo.layout.keys:
                    watch.setdefault(key, []).append(tpdo)
        self._event_watch = {k: tuple(v) for k, v in watch.items()}
        layouts: dict[int, list[MappedField]] = {}
        for pdo in (*self.rpdos.values(), *self.tpdos.values()):
            if pdo.params.valid:
                layouts.setdefault(pdo.params.cob_id, pdo.fields)
        self._layouts = layouts

    def _transmit_tpdo(self, tpdo: Tpdo, data: bytes) -> None:
        if not self._tpdo_silent:
            self._send(tpdo.params.cob_id, data)

    def _on_rpdo_frame(self, rpdo: Rpdo, msg: can.Message) -> None:
        if not self.online or self.state is not _OPERATIONAL or msg.is_remote_frame:
            return
        if rpdo.on_frame(bytes(msg.data)) and self.emcy.is_active(EMCY_RPDO_LENGTH):
            self.emcy.clear_error(EMCY_RPDO_LENGTH)

    def _apply_rpdo(self, rpdo: Rpdo, data: bytes) -> None:
        on_write = self.on_od_write
        data = bytes(data)  # the dictionary holds bytes (a no-op for the node's own frames)
        # The compiled mapping stands for the SDO checks of existence, access and length:
        # only the value is checked (range), as an SDO download of the field would.
        for index, sub, start, end, check, store in rpdo.layout.writes:
            raw = data[start:end]
            try:
                value = check(raw)
                on_write(index, sub, value)
            except SdoAbort:
                continue  # refused field (range, device): the others still apply
            store(raw)
        self.on_rpdo(rpdo.number)

    def _rpdo_length_error(self, rpdo: Rpdo, data: bytes) -> None:
        self.emcy.raise_error(EMCY_RPDO_LENGTH, ErrorRegister.COMMUNICATION)

    # ================================================================== heartbeat

    def _consumer_subs(self) -> list[int]:
        return [
            s for s in range(1, 128) if self.od.has(CONSUMER_INDEX, s)
        ] if self.od.has(CONSUMER_INDEX, 0) else []

    def _refresh_hb_subs(self) -> None:
        peers = self.hb_consumer.peers
        for peer in [p for p in self._hb_subs if p not in peers]:
            self.hub.unsubscribe(self._hb_subs.pop(peer))
        for peer in peers:
            if peer not in self._hb_subs:
                self._hb_subs[peer] = self.hub.subscribe(
                    HEARTBEAT_BASE + peer, functools.partial(self._on_peer_heartbeat, peer),
                    self.name,
                )

    def _on_peer_heartbeat(self, peer: int, msg: can.Message) -> None:
        if self.online and self._powered and len(msg.data) == 1 and not msg.is_remote_frame:
            self.hb_consumer.on_heartbeat(peer)

    def _peer_lost(self, peer: int) -> None:
        self.emcy.raise_error(
            EMCY_HEARTBEAT, ErrorRegister.COMMUNICATION, self.heartbeat_emcy_data(peer)
        )
        self.on_heartbeat_lost(peer)
        self._communication_error()

    def _communication_error(self) -> None:
        """CiA 301 error behaviour 0x1029:1 — 0: OPERATIONAL → PRE-OP, 1: none, 2: STOPPED."""
        if not self.od.has(ERROR_BEHAVIOUR_INDEX, 1):
            return
        behaviour = self.od.get(ERROR_BEHAVIOUR_INDEX, 1)
        if behaviour == 0 and self.state is NmtState.OPERATIONAL:
            self.set_state(NmtState.PRE_OPERATIONAL)
        elif behaviour == 2:
            self.set_state(NmtState.STOPPED)

    def _peer_restored(self, peer: int) -> None:
        if not self.hb_consumer.lost_peers():
            self.emcy.clear_error(EMCY_HEARTBEAT)

    def _beat(self) -> None:
        if not self._hb_silent and self.state is not NmtState.INITIALISING:
            self._send(self._heartbeat_id, bytes((self.state,)))

    # ================================================================== sending

    def _send_emcy(self, cob_id: int, data: bytes) -> None:
        if self.state in _EMCY_AND_SYNC_STATES:
            self._send(cob_id, data)

    def _send(self, cob_id: int, data: bytes) -> None:
        """Every frame of the node leaves here: dropped while powered off or bus-off."""
        if self._powered and not self._bus_off:
            self.hub.send(
                can.Message(arbitration_id=cob_id, data=data, is_extended_id=False), self.name
            )

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} id={self.node_id} {self.state.name}>"
