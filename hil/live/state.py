"""What a CANopen bus says about its nodes, kept up to date frame by frame: `LiveBusState`.

Why a passive observer: a monitor must show the bus as the controller sees it, without
asking anything of the nodes. So it learns everything from the frames that pass:

* NMT states from heartbeats and boot-ups, with the age of the last heartbeat and a
  period estimate (a silenced node shows up as "lost").
* PDO contents through the node's PDO mapping *as it stands now*: the EDS defaults of the
  node's kind (hil/devices.py), then every SDO download to 0x1400–0x1BFF that the node
  confirmed (a master's remap at boot: COB-ID bit 31, mapping :0 = 0, entries
  0xIIIISSLL, :0 = count, bit 31 clear) and every SDO upload of those objects (a master
  reading the mapping back). A boot-up falls back to the EDS defaults, or to what a
  "save" to 0x1010 kept. `decode.py` has no such tracking (its `LayoutProvider` is a
  plain callable), so it is composed here: `LiveBusState.layout` is a LayoutProvider.
* Object values from PDOs and expedited SDO transfers alike (a master that polls the
  statusword by SDO updates the view as a TPDO would): CiA 402 axes (Maestro axis k at
  +0x800·(k−1), SPEC §5), F/T readings in N and N·m (counts per unit from 0x2021:37/38,
  the EDS default or an observed upload), status bits and sample counter.
* Bus load over the last second at a nominal bitrate (SPEC §6: virtual buses model no
  timing), frames/s, SYNC count and period, the last EMCYs.

Pure logic: no thread, no clock, no terminal. Time is whatever the caller passes with each
frame (message timestamps, or bench seconds), so a test feeds frames and asserts.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.canopen.busload import BusLoad, BusLoadMeter
from hil.canopen.decode import DecodedFrame, FrameDecoder, MappedField, unpack_pdo
from hil.canopen.eds import load_od
from hil.canopen.od import start_value
from hil.canopen.pdo import (
    PDO_NOT_VALID,
    RPDO_COMM_BASE,
    RPDO_MAP_BASE,
    TPDO_COMM_BASE,
    TPDO_MAP_BASE,
    split_mapping_entry,
)
from hil.devices import DEVICE_KINDS
from hil.topology import NodeSpec, Topology

__all__ = [
    "CIA402_STATES",
    "DEFAULT_BITRATE",
    "MODE_NAMES",
    "AxisView",
    "DeviceProfile",
    "EmcyRecord",
    "FtView",
    "LiveBusState",
    "NmtRecord",
    "NodeState",
    "ObservedPdo",
    "PdoMapTracker",
    "SyncStats",
    "cia402_state",
    "controlword_command",
    "ft_status_flags",
    "profile_for_kind",
]

log = logging.getLogger(__name__)

#: Nominal bitrate when neither the bus configuration nor the topology gives one (sra7).
DEFAULT_BITRATE = 1_000_000

# -- CiA 402 (SPEC §5) ------------------------------------------------------------------------

#: (mask, value, state) of the CiA 402 power state machine, as SPEC §5 tabulates it.
CIA402_STATES: tuple[tuple[int, int, str], ...] = (
    (0x4F, 0x00, "not ready to switch on"),
    (0x4F, 0x40, "switch on disabled"),
    (0x6F, 0x21, "ready to switch on"),
    (0x6F, 0x23, "switched on"),
    (0x6F, 0x27, "operation enabled"),
    (0x6F, 0x07, "quick stop active"),
    (0x4F, 0x0F, "fault reaction active"),
    (0x4F, 0x08, "fault"),
)

#: Modes of operation (0x6060 / 0x6061), SPEC §5 "supported modes".
MODE_NAMES: dict[int, str] = {1: "PP", 3: "PV", 4: "PT", 6: "HM", 7: "IP", 8: "CSP", 9: "CSV",
                              10: "CST"}

CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODE_DISPLAY, POSITION_DEMAND, POSITION_ACTUAL = 0x6061, 0x6062, 0x6064
FOLLOWING_ERROR = 0x60F4
AXIS_SPAN = 0x800  # Maestro axis k: objects at +0x800·(k−1)
MAX_AXES = 4
_AXIS_OBJECTS = frozenset({CONTROLWORD, STATUSWORD, MODE_DISPLAY, POSITION_DEMAND,
                           POSITION_ACTUAL, FOLLOWING_ERROR})


def cia402_state(statusword: int) -> str:
    """The power state a statusword reports (SPEC §5 table), "unknown" if none matches."""
    for mask, value, name in CIA402_STATES:
        if statusword & mask == value:
            return name
    return "unknown"


def controlword_command(controlword: int) -> str:
    """The CiA 402 command a controlword carries (short names, for a table cell)."""
    if controlword & 0x80:
        return "fault rst"  # bit 7: its rising edge resets a fault
    if controlword & 0x8F == 0x0F:
        return "enable op"
    if controlword & 0x8F == 0x07:
        return "switch on"  # also "disable operation" from operation enabled
    if controlword & 0x87 == 0x06:
        return "shutdown"
    if controlword & 0x86 == 0x02:
        return "quick stop"
    if controlword & 0x82 == 0x00:
        return "dis. volt"
    return "?"


# -- F/T sensor (SPEC §5, sensor/ft_sensor.py) ------------------------------------------------

FT_READING, FT_STATUS, FT_COUNTER, FT_CALIBRATION = 0x6000, 0x6010, 0x6020, 0x2021
CAL_COUNTS_PER_N, CAL_COUNTS_PER_NM = 0x37, 0x38
_FT_FLAG_BITS: tuple[tuple[int, str], ...] = (
    (31, "error"), (30, "range"), (27, "fault"), (26, "stalled"), (29, "tare"), (28, "filter"),
)
_FT_KEYS = frozenset({(FT_READING, s) for s in range(1, 7)} | {(FT_STATUS, 0), (FT_COUNTER, 0)})


def ft_status_flags(status: int) -> tuple[str, ...]:
    """Names of the set bits of an F/T status word 0x6010 (bits 0–5: axes over range)."""
    flags = [name for bit, name in _FT_FLAG_BITS if status >> bit & 1]
    over = [axis for bit, axis in enumerate(("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"))
            if status >> bit & 1]
    if over:
        flags.append("over " + "/".join(over))
    return tuple(flags)


# -- data types of objects that may be mapped, for nodes without an EDS ----------------------

_INTEGER8, _INTEGER16, _INTEGER32, _UNSIGNED32 = 0x02, 0x03, 0x04, 0x07
_SIGNED_AXIS_OBJECTS: dict[tuple[int, int], int] = {
    (0x6060, 0): _INTEGER8, (MODE_DISPLAY, 0): _INTEGER8, (POSITION_DEMAND, 0): _INTEGER32,
    (0x6063, 0): _INTEGER32, (POSITION_ACTUAL, 0): _INTEGER32, (0x606C, 0): _INTEGER32,
    (0x6077, 0): _INTEGER16, (0x607A, 0): _INTEGER32, (0x60C1, 1): _INTEGER32,
    (0x60C1, 2): _INTEGER32, (FOLLOWING_ERROR, 0): _INTEGER32,
}
_SIGNED_FT_OBJECTS = {(FT_READING, s): _INTEGER32 for s in range(1, 7)}

SAVE_SIGNATURE, LOAD_SIGNATURE = 0x65766173, 0x64616F6C  # "save", "load" (CiA 301)
_IDENTITY_KEYS = frozenset({(0x1000, 0), (0x1018, 1), (0x1018, 2), (0x1018, 3), (0x1018, 4)})


def _fallback_type(index: int, sub: int) -> int:
    """Data type of an object a node without EDS maps: signed where CiA 402/F/T say so."""
    if (index, sub) in _SIGNED_FT_OBJECTS:
        return _SIGNED_FT_OBJECTS[(index, sub)]
    if 0x6000 <= index < 0x6000 + MAX_AXES * AXIS_SPAN:
        base = 0x6000 + (index - 0x6000) % AXIS_SPAN
        return _SIGNED_AXIS_OBJECTS.get((base, sub), _UNSIGNED32)
    return _UNSIGNED32


# ============================================================================ device profiles


@dataclass(frozen=True)
class DeviceProfile:
    """What a node's EDS says that a passive observer needs: PDO parameter defaults, data
    types and names of every object, and default values (calibration, identity)."""

    kind: str | None
    pdo_defaults: Mapping[tuple[int, int], int] = field(default_factory=dict)
    types: Mapping[tuple[int, int], int] = field(default_factory=dict)
    names: Mapping[tuple[int, int], str] = field(default_factory=dict)
    defaults: Mapping[tuple[int, int], Any] = field(default_factory=dict)

    def type_of(self, index: int, sub: int) -> int:
        """The object's data type (CiA 301 code); a CiA 402/F/T guess without an EDS."""
        found = self.types.get((index, sub))
        return found if found is not None else _fallback_type(index, sub)

    def name_of(self, index: int, sub: int) -> str:
        return self.names.get((index, sub)) or f"0x{index:04X}:{sub:02X}"


EMPTY_PROFILE = DeviceProfile(None)


def _is_pdo_parameter(index: int) -> bool:
    return RPDO_COMM_BASE <= index < TPDO_MAP_BASE + 0x200


@functools.lru_cache(maxsize=128)
def _load_profile(eds: str, node_id: int, kind: str | None) -> DeviceProfile:
    od = load_od(eds, node_id)
    pdo: dict[tuple[int, int], int] = {}
    types: dict[tuple[int, int], int] = {}
    names: dict[tuple[int, int], str] = {}
    defaults: dict[tuple[int, int], Any] = {}
    for obj in od.values():
        variables = (list(obj.subindices.values()) if hasattr(obj, "subindices") else [obj])
        for var in variables:
            key = (int(var.index), int(var.subindex))
            if var.data_type is not None:
                types[key] = int(var.data_type)
            names[key] = str(var.qualname)
            default = start_value(var)
            if default is None:
                continue
            if _is_pdo_parameter(key[0]) and isinstance(default, int):
                pdo[key] = default
            else:
                defaults[key] = default
    return DeviceProfile(kind, pdo, types, names, defaults)


def profile_for_kind(
    kind: str | None, node_id: int, eds: Path | str | None = None
) -> DeviceProfile:
    """The profile of a node of `kind` (its packaged EDS unless `eds` is given); an empty
    profile if the kind is unknown or its EDS cannot be read (the view then learns only
    from what the bus shows)."""
    if eds is None:
        spec = DEVICE_KINDS.get(kind) if kind is not None else None
        if spec is None:
            return EMPTY_PROFILE
        eds = spec.default_eds()
    try:
        return _load_profile(str(eds), node_id, kind)
    except Exception as exc:  # a broken install or EDS must not stop a monitor
        log.warning("cannot read EDS %s for node %d: %s", eds, node_id, exc)
        return EMPTY_PROFILE


# ============================================================================ PDO mapping


@dataclass(frozen=True)
class ObservedPdo:
    """One valid PDO of a node: direction, number, COB-ID and (index, sub, bits) entries."""

    is_tpdo: bool
    number: int
    cob_id: int
    entries: tuple[tuple[int, int, int], ...]


def _predefined_cob(is_tpdo: bool, number: int, node_id: int) -> int | None:
    """COB-ID of PDO 1–4 in the pre-defined connection set (CiA 301); None beyond."""
    if not 1 <= number <= 4:
        return None
    return (0x180 if is_tpdo else 0x200) + 0x100 * (number - 1) + node_id


class PdoMapTracker:
    """PDO communication and mapping parameters of one node as seen on the bus.

    Effective value = the last value an SDO transfer showed (confirmed download or upload),
    else the EDS default. A boot-up drops what was shown, back to the defaults or to what
    a "save" (0x1010) kept. A node without EDS still gets the pre-defined COB-IDs of
    PDO 1–4, so a remap it is given is enough to decode it.
    """

    def __init__(self, node_id: int, defaults: Mapping[tuple[int, int], int] | None = None
                 ) -> None:
        self.node_id = node_id
        self.defaults: dict[tuple[int, int], int] = dict(defaults or {})
        self.written: dict[tuple[int, int], int] = {}
        self.saved: dict[tuple[int, int], int] = {}

    def set_defaults(self, defaults: Mapping[tuple[int, int], int]) -> None:
        """Defaults learnt late (a node's kind recognised from its identity)."""
        self.defaults = dict(defaults)

    def observe(self, index: int, sub: int, value: int) -> None:
        """A value of a PDO parameter the node has confirmed or reported."""
        self.written[(index, sub)] = value & 0xFFFFFFFF

    def save(self) -> None:
        """The node stored its parameters (0x1010 "save"): a boot-up keeps them."""
        self.saved = dict(self.written)

    def forget_saved(self) -> None:
        """0x1011 "load": the next boot-up restores the EDS defaults."""
        self.saved = {}

    def reset(self) -> None:
        """Boot-up: parameters are the stored ones again."""
        self.written = dict(self.saved)

    def value(self, index: int, sub: int) -> int | None:
        found = self.written.get((index, sub))
        return found if found is not None else self.defaults.get((index, sub))

    def pdos(self) -> list[ObservedPdo]:
        """The valid, non-empty PDOs (TPDOs and RPDOs), by direction and number."""
        numbers: set[tuple[bool, int]] = {(d, n) for d in (True, False) for n in range(1, 5)}
        for index, _sub in (*self.defaults, *self.written):
            if TPDO_COMM_BASE <= index < TPDO_COMM_BASE + 0x200:
                numbers.add((True, index - TPDO_COMM_BASE + 1))
            elif TPDO_MAP_BASE <= index < TPDO_MAP_BASE + 0x200:
                numbers.add((True, index - TPDO_MAP_BASE + 1))
            elif RPDO_COMM_BASE <= index < RPDO_COMM_BASE + 0x200:
                numbers.add((False, index - RPDO_COMM_BASE + 1))
            elif RPDO_MAP_BASE <= index < RPDO_MAP_BASE + 0x200:
                numbers.add((False, index - RPDO_MAP_BASE + 1))
        out: list[ObservedPdo] = []
        for is_tpdo, number in sorted(numbers, key=lambda p: (not p[0], p[1])):
            pdo = self._pdo(is_tpdo, number)
            if pdo is not None:
                out.append(pdo)
        return out

    def _pdo(self, is_tpdo: bool, number: int) -> ObservedPdo | None:
        comm = (TPDO_COMM_BASE if is_tpdo else RPDO_COMM_BASE) + number - 1
        mapping = (TPDO_MAP_BASE if is_tpdo else RPDO_MAP_BASE) + number - 1
        cob_raw = self.value(comm, 1)
        if cob_raw is None:
            cob_raw = _predefined_cob(is_tpdo, number, self.node_id)
        if cob_raw is None or cob_raw & PDO_NOT_VALID:
            return None
        count = self.value(mapping, 0) or 0
        if not 0 < count <= 64:
            return None
        entries: list[tuple[int, int, int]] = []
        for k in range(1, count + 1):
            raw = self.value(mapping, k) or 0
            index, sub, bits = split_mapping_entry(raw)
            if raw == 0 or bits == 0:
                return None  # an empty entry below the count: the node would refuse it
            entries.append((index, sub, bits))
        return ObservedPdo(is_tpdo, number, cob_raw & 0x7FF, tuple(entries))


# ============================================================================ per-node views


@dataclass(frozen=True)
class AxisView:
    """One CiA 402 axis as the bus shows it (None: not seen yet)."""

    axis: int
    label: str
    statusword: int | None
    position: int | None
    following_error: int | None
    controlword: int | None
    mode: int | None

    @property
    def state(self) -> str:
        return "" if self.statusword is None else cia402_state(self.statusword)

    @property
    def mode_name(self) -> str:
        if self.mode is None:
            return ""
        return MODE_NAMES.get(self.mode, str(self.mode))

    @property
    def controlword_name(self) -> str:
        return "" if self.controlword is None else controlword_command(self.controlword)


@dataclass(frozen=True)
class FtView:
    """One F/T sensor: raw counts, forces (N) and torques (N·m), status and counter."""

    counts: tuple[int | None, ...]
    forces: tuple[float | None, float | None, float | None]
    torques: tuple[float | None, float | None, float | None]
    status: int | None
    counter: int | None
    counts_per_n: float | None
    counts_per_nm: float | None

    @property
    def flags(self) -> tuple[str, ...]:
        return () if self.status is None else ft_status_flags(self.status)


@dataclass(frozen=True)
class EmcyRecord:
    """One EMCY as it passed: when, from whom, what."""

    t: float
    node_id: int | None
    node: str
    code: int
    name: str
    register: int
    elmo_error: int | None = None
    elmo_error_name: str | None = None


@dataclass(frozen=True)
class NmtRecord:
    """The last NMT command the master sent."""

    t: float
    command: str
    target: int | None  # None: all nodes


@dataclass
class SyncStats:
    """SYNC frames seen: count, last counter, period estimate (mean of recent intervals)."""

    count: int = 0
    counter: int | None = None
    last_t: float | None = None
    intervals: deque[float] = field(default_factory=lambda: deque(maxlen=32))

    @property
    def period(self) -> float | None:
        return sum(self.intervals) / len(self.intervals) if self.intervals else None

    def add(self, t: float, counter: int | None) -> None:
        if self.last_t is not None and t > self.last_t:
            self.intervals.append(t - self.last_t)
        self.last_t = t
        self.count += 1
        self.counter = counter


@dataclass
class NodeState:
    """Everything the bus has said about one node."""

    node_id: int
    name: str
    kind: str | None = None
    kind_guessed: bool = False
    axis_count: int | None = None
    axis_labels: dict[int, str] = field(default_factory=dict)
    in_topology: bool = False
    profile: DeviceProfile = EMPTY_PROFILE
    pdo: PdoMapTracker = field(init=False)
    nmt: str | None = None
    last_heartbeat: float | None = None
    heartbeat_period: float | None = None
    boots: int = 0
    last_seen: float | None = None
    objects: dict[tuple[int, int], Any] = field(default_factory=dict)
    emcy_code: int | None = None
    emcy_count: int = 0

    def __post_init__(self) -> None:
        self.pdo = PdoMapTracker(self.node_id, self.profile.pdo_defaults)

    # -- heartbeat ----------------------------------------------------------------------

    def heartbeat_age(self, now: float) -> float | None:
        """Seconds since the last heartbeat (or boot-up), None if none was seen."""
        if self.last_heartbeat is None:
            return None
        return max(0.0, now - self.last_heartbeat)

    def heartbeat_lost(self, now: float, factor: float = 3.0) -> bool:
        """No heartbeat for `factor` periods (of the estimated producer period)."""
        age = self.heartbeat_age(now)
        if age is None or self.heartbeat_period is None:
            return False
        return age > factor * self.heartbeat_period

    # -- values -------------------------------------------------------------------------

    def value(self, index: int, sub: int = 0) -> Any:
        """The last value the bus showed for an object (PDO or SDO), else None."""
        return self.objects.get((index, sub))

    def is_ft_sensor(self) -> bool:
        if self.kind is not None:
            return self.kind == "ft-sensor"
        return any(key in self.objects for key in _FT_KEYS)

    def axis_numbers(self) -> list[int]:
        """Axes to show: all of an Elmo / a Maestro of the topology, else the ones seen."""
        if self.kind == "ft-sensor" or self.kind == "generic":
            return []
        seen: set[int] = set()
        for index, _sub in self.objects:
            offset = index - 0x6000
            if 0 <= offset < MAX_AXES * AXIS_SPAN and 0x6000 + offset % AXIS_SPAN in _AXIS_OBJECTS:
                seen.add(offset // AXIS_SPAN + 1)
        if self.kind == "elmo":
            return [1]
        if self.kind == "maestro" and self.axis_count:
            seen.update(range(1, self.axis_count + 1))
        return sorted(seen)

    def axes(self) -> list[AxisView]:
        """The CiA 402 axes of the node with what the bus said about each."""
        return [self.axis(k) for k in self.axis_numbers()]

    def axis(self, k: int) -> AxisView:
        off = AXIS_SPAN * (k - 1)
        position = self.value(POSITION_ACTUAL + off)
        following = self.value(FOLLOWING_ERROR + off)
        demand = self.value(POSITION_DEMAND + off)
        if following is None and demand is not None and position is not None:
            following = demand - position
        return AxisView(k, self.axis_labels.get(k, ""), self.value(STATUSWORD + off), position,
                        following, self.value(CONTROLWORD + off), self.value(MODE_DISPLAY + off))

    def calibration(self, sub: int) -> float | None:
        """Counts per N (0x37) / per N·m (0x38): observed, else the EDS default."""
        value = self.value(FT_CALIBRATION, sub)
        if value is None:
            value = self.profile.defaults.get((FT_CALIBRATION, sub))
        if value is None and self.kind is None:
            value = profile_for_kind("ft-sensor", self.node_id).defaults.get((FT_CALIBRATION, sub))
        return float(value) if isinstance(value, int | float) and value > 0 else None

    def ft(self) -> FtView | None:
        """The F/T reading of a sensor node (None for other nodes)."""
        if not self.is_ft_sensor():
            return None
        counts = tuple(self.value(FT_READING, s) for s in range(1, 7))
        cpf = self.calibration(CAL_COUNTS_PER_N)
        cpt = self.calibration(CAL_COUNTS_PER_NM)

        def scaled(c: int | None, per: float | None) -> float | None:
            return None if c is None or per is None else c / per

        forces = (scaled(counts[0], cpf), scaled(counts[1], cpf), scaled(counts[2], cpf))
        torques = (scaled(counts[3], cpt), scaled(counts[4], cpt), scaled(counts[5], cpt))
        return FtView(counts, forces, torques, self.value(FT_STATUS), self.value(FT_COUNTER),
                      cpf, cpt)

    # -- updates (by LiveBusState) --------------------------------------------------------

    def boot(self, t: float) -> None:
        """Boot-up: pre-operational, PDO parameters as stored, device values unknown."""
        self.boots += 1
        self.nmt = "pre-operational"
        self.pdo.reset()
        self.objects = {k: v for k, v in self.objects.items()
                        if k in _IDENTITY_KEYS or k[0] == FT_CALIBRATION}
        self.emcy_code = None

    def use_kind(self, kind: str, guessed: bool) -> None:
        self.kind, self.kind_guessed = kind, guessed
        self.profile = profile_for_kind(kind, self.node_id)
        self.pdo.set_defaults(self.profile.pdo_defaults)


# ============================================================================ the bus


@dataclass(frozen=True)
class _CobRoute:
    """A valid PDO on one COB-ID: whose, which way, how to unpack it."""

    node_id: int
    pdo: ObservedPdo
    keyed: tuple[MappedField, ...]  # fields named "IIIISS" for the state's own unpacking
    named: tuple[MappedField, ...]  # fields named as the EDS names them, for decoders
    keys: Mapping[str, tuple[int, int]]


class LiveBusState:
    """The decoded state of one bus, fed every frame with `feed(msg, t)`.

    `topology` (optional) names the nodes of bus `bus` (default: its host bus) with their
    kinds, joints and EDS files; without it nodes are "node N" and a kind is recognised
    from an observed identity upload (0x1000 / 0x1018:2), if any. `bitrate` is the nominal
    bitrate of the bus-load figure.
    """

    def __init__(
        self,
        topology: Topology | None = None,
        *,
        bus: str | None = None,
        bitrate: int | None = None,
        label: str = "",
        emcy_history: int = 10,
        load_window_s: float = 1.0,
    ) -> None:
        self.topology = topology
        self.bus_name = bus if bus is not None or topology is None else topology.host_bus
        if bitrate is None:
            bitrate = DEFAULT_BITRATE
            if topology is not None and self.bus_name is not None:
                bitrate = topology.bus(self.bus_name).bitrate
        self.bitrate = int(bitrate)
        self.label = label
        self.load_window_s = load_window_s
        self.nodes: dict[int, NodeState] = {}
        self.emcys: deque[EmcyRecord] = deque(maxlen=max(1, emcy_history))
        self.sync = SyncStats()
        self.last_nmt: NmtRecord | None = None
        self.frames_total = 0
        self.error_frames = 0
        self.unknown_frames = 0
        self.unmapped_pdos = 0
        self.first_t: float | None = None
        self.last_t: float | None = None
        self._meter = BusLoadMeter(self.bitrate, horizon_s=max(5.0, 2 * load_window_s))
        self._decoder = FrameDecoder()
        self._routes: dict[int, _CobRoute] = {}
        self._routes_dirty = True
        self._pending_download: dict[int, tuple[int, int, bytes]] = {}
        self._pending_upload: dict[int, tuple[int, int]] = {}
        self._by_id: dict[int, NodeSpec] = {}
        if topology is not None:
            self._by_id = self._topology_names(topology)
            for spec in topology.nodes:
                if spec.bus == self.bus_name:
                    self.node(spec.node_id)

    # -- nodes ------------------------------------------------------------------------------

    def _topology_names(self, topology: Topology) -> dict[int, NodeSpec]:
        """Node id → spec: the nodes of the watched bus, then ids unique elsewhere."""
        out: dict[int, NodeSpec] = {}
        elsewhere: dict[int, list[NodeSpec]] = {}
        for spec in topology.nodes:
            if spec.bus == self.bus_name:
                out[spec.node_id] = spec
            else:
                elsewhere.setdefault(spec.node_id, []).append(spec)
        for node_id, specs in elsewhere.items():
            if node_id not in out and len(specs) == 1:
                out[node_id] = specs[0]
        return out

    def node(self, node_id: int) -> NodeState:
        """The record of node `node_id`, created on first mention."""
        found = self.nodes.get(node_id)
        if found is not None:
            return found
        spec = self._by_id.get(node_id)
        if spec is None:
            node = NodeState(node_id, f"node {node_id}")
        else:
            node = NodeState(node_id, spec.name, spec.kind, in_topology=spec.bus == self.bus_name,
                             profile=profile_for_kind(spec.kind, node_id, spec.eds))
            self._describe_axes(node, spec)
        self.nodes[node_id] = node
        self._routes_dirty = True
        return node

    def _describe_axes(self, node: NodeState, spec: NodeSpec) -> None:
        """Axis count and joint labels from the topology (a Maestro's drive_ids)."""
        if spec.joint is not None:
            node.axis_labels[1] = f"J{spec.joint}"
        drive_ids = spec.options.get("drive_ids")
        if spec.kind == "maestro" and drive_ids and self.topology is not None:
            node.axis_count = len(drive_ids)
            drive_bus = spec.options.get("drive_bus")
            for k, drive_id in enumerate(drive_ids, start=1):
                for other in self.topology.nodes:
                    if (other.node_id == drive_id and other.bus == drive_bus
                            and other.joint is not None):
                        node.axis_labels[k] = f"J{other.joint}"

    # -- PDO routing ------------------------------------------------------------------------

    def _route_table(self) -> dict[int, _CobRoute]:
        if self._routes_dirty:
            routes: dict[int, _CobRoute] = {}
            for node_id in sorted(self.nodes):
                node = self.nodes[node_id]
                for pdo in node.pdo.pdos():
                    if pdo.cob_id in routes:
                        continue  # two nodes claim one COB-ID: the lower id keeps it
                    routes[pdo.cob_id] = self._route(node, pdo)
            self._routes = routes
            self._routes_dirty = False
        return self._routes

    @staticmethod
    def _route(node: NodeState, pdo: ObservedPdo) -> _CobRoute:
        keyed: list[MappedField] = []
        named: list[MappedField] = []
        keys: dict[str, tuple[int, int]] = {}
        for index, sub, bits in pdo.entries:
            dtype = node.profile.type_of(index, sub)
            key = f"{index:04X}{sub:02X}"
            keys[key] = (index, sub)
            keyed.append(MappedField(key, index, sub, bits, dtype))
            named.append(MappedField(node.profile.name_of(index, sub), index, sub, bits, dtype))
        return _CobRoute(node.node_id, pdo, tuple(keyed), tuple(named), keys)

    def layout(self, cob_id: int) -> list[MappedField] | None:
        """LayoutProvider for `decode.FrameDecoder`: the PDO on `cob_id` as now mapped."""
        route = self._route_table().get(cob_id)
        return None if route is None else list(route.named)

    def pdos(self, node_id: int) -> list[ObservedPdo]:
        """The valid PDOs of a node as the bus has shown them."""
        node = self.nodes.get(node_id)
        return [] if node is None else node.pdo.pdos()

    # -- feeding ----------------------------------------------------------------------------

    def feed(self, msg: can.Message, t: float | None = None) -> None:
        """Take one frame seen at time `t` (seconds; default: its timestamp)."""
        t = float(msg.timestamp if t is None else t)
        self.frames_total += 1
        if self.first_t is None:
            self.first_t = t
        if self.last_t is None or t > self.last_t:
            self.last_t = t
        if msg.is_error_frame:
            self.error_frames += 1
            return
        # CAN FD: nothing on these buses sends it; not counted as load.
        with contextlib.suppress(ValueError):
            self._meter.add(msg, t)
        if not msg.is_extended_id and not msg.is_remote_frame:
            route = self._route_table().get(msg.arbitration_id)
            if route is not None:
                self._pdo(route, bytes(msg.data), t)
                return
        decoded = self._decoder.decode(msg)
        handler = _HANDLERS.get(decoded.kind)
        if handler is not None:
            handler(self, decoded, t)
        elif decoded.kind.startswith(("TPDO", "RPDO")) and decoded.node_id is not None:
            self.unmapped_pdos += 1
            self.node(decoded.node_id).last_seen = t
        else:
            self.unknown_frames += 1

    def _pdo(self, route: _CobRoute, data: bytes, t: float) -> None:
        node = self.nodes[route.node_id]
        node.last_seen = t
        values, _problem = unpack_pdo(data, route.keyed)
        for name, value in values.items():
            key = route.keys.get(name)
            if key is not None:
                node.objects[key] = value

    def _on_heartbeat(self, decoded: DecodedFrame, t: float) -> None:
        if decoded.node_id is None or "state" not in decoded.fields:
            return  # a node-guarding request or a malformed frame: nothing to learn
        node = self.node(decoded.node_id)
        node.last_seen = t
        state = decoded.fields["state"]
        if state == "boot-up":
            node.boot(t)
            self._routes_dirty = True
            self._pending_download.pop(node.node_id, None)
            self._pending_upload.pop(node.node_id, None)
        else:
            if node.last_heartbeat is not None and t > node.last_heartbeat:
                interval = t - node.last_heartbeat
                p = node.heartbeat_period
                node.heartbeat_period = interval if p is None else 0.75 * p + 0.25 * interval
            node.nmt = state
        node.last_heartbeat = t

    def _on_nmt(self, decoded: DecodedFrame, t: float) -> None:
        if "command" not in decoded.fields:
            return
        target = decoded.fields.get("target")
        node_id = target if isinstance(target, int) else None
        self.last_nmt = NmtRecord(t, str(decoded.fields["command"]), node_id)
        # A node without heartbeat (0x1017 = 0) says its state only at boot-up: take the
        # master's word for it until a heartbeat says otherwise.
        new_state = _NMT_RESULT.get(decoded.fields.get("cs", -1))
        if new_state is None:
            return
        if node_id is None:
            targets = [n for n in self.nodes.values() if n.nmt is not None or n.last_seen]
        else:
            targets = [self.node(node_id)]
        for node in targets:
            node.nmt = new_state

    def _on_sync(self, decoded: DecodedFrame, t: float) -> None:
        if "error" not in decoded.fields:
            self.sync.add(t, decoded.fields.get("counter"))

    def _on_emcy(self, decoded: DecodedFrame, t: float) -> None:
        fields = decoded.fields
        if decoded.node_id is None or "code" not in fields:
            return
        node = self.node(decoded.node_id)
        node.last_seen = t
        code = int(fields["code"])
        node.emcy_code = code or None  # 0x0000: error reset, nothing active
        node.emcy_count += 1
        self.emcys.append(EmcyRecord(t, node.node_id, node.name, code, str(fields["code_name"]),
                                     int(fields["error_register"]), fields.get("elmo_error"),
                                     fields.get("elmo_error_name")))

    def _on_sdo_request(self, decoded: DecodedFrame, t: float) -> None:
        node_id = decoded.node_id
        if node_id is None:
            return
        self.node(node_id)
        fields = decoded.fields
        command = fields.get("command", "")
        self._pending_download.pop(node_id, None)
        self._pending_upload.pop(node_id, None)
        if command == "initiate download request" and fields.get("expedited"):
            self._pending_download[node_id] = (fields["index"], fields["sub"],
                                               bytes.fromhex(fields["data"]))
        elif command == "initiate upload request":
            self._pending_upload[node_id] = (fields["index"], fields["sub"])

    def _on_sdo_response(self, decoded: DecodedFrame, t: float) -> None:
        node_id = decoded.node_id
        if node_id is None:
            return
        node = self.node(node_id)
        node.last_seen = t
        fields = decoded.fields
        command = fields.get("command", "")
        if command == "initiate download response":
            pending = self._pending_download.pop(node_id, None)
            if pending is not None and pending[:2] == (fields["index"], fields["sub"]):
                self._observe(node, pending[0], pending[1], pending[2], written=True)
        elif command == "initiate upload response":
            asked = self._pending_upload.pop(node_id, None)
            mux = (fields["index"], fields["sub"])
            if fields.get("expedited") and (asked is None or asked == mux):
                self._observe(node, mux[0], mux[1], bytes.fromhex(fields["data"]),
                              written=False)
        elif command == "abort":
            self._pending_download.pop(node_id, None)
            self._pending_upload.pop(node_id, None)

    def _observe(self, node: NodeState, index: int, sub: int, data: bytes, written: bool
                 ) -> None:
        """An object value the node confirmed (download) or reported (upload)."""
        if not data:
            return
        raw = int.from_bytes(data, "little")
        if _is_pdo_parameter(index):
            node.pdo.observe(index, sub, raw)
            self._routes_dirty = True
            return
        if written and index == 0x1010 and sub in (1, 2) and raw == SAVE_SIGNATURE:
            node.pdo.save()
            return
        if written and index == 0x1011 and sub in (1, 2) and raw == LOAD_SIGNATURE:
            node.pdo.forget_saved()
            return
        field_ = MappedField("v", index, sub, 8 * len(data), node.profile.type_of(index, sub))
        values, _ = unpack_pdo(data, (field_,))
        if "v" in values:
            node.objects[(index, sub)] = values["v"]
        if (index, sub) in ((0x1000, 0), (0x1018, 2)) and (node.kind is None or node.kind_guessed):
            self._recognise(node)

    def _recognise(self, node: NodeState) -> None:
        """Kind of a node outside the topology, from its device type or product code."""
        product = node.value(0x1018, 2)
        vendor = node.value(0x1018, 1)
        if product is not None:
            for name in DEVICE_KINDS:
                defaults = profile_for_kind(name, node.node_id).defaults
                if (defaults.get((0x1018, 2)) == product
                        and vendor in (None, defaults.get((0x1018, 1)))):
                    if name != node.kind:
                        node.use_kind(name, guessed=True)
                        self._routes_dirty = True
                    return
        device_type = node.value(0x1000)
        if isinstance(device_type, int) and device_type & 0xFFFF == 402:
            name = "maestro" if device_type >> 16 == 0xFFFF else "elmo"
            if name != node.kind:
                node.use_kind(name, guessed=True)
                self._routes_dirty = True

    # -- queries ----------------------------------------------------------------------------

    def load(self, now: float | None = None) -> BusLoad:
        """Bus load and frames/s over the last `load_window_s` up to `now`."""
        end = self.last_t if now is None else now
        if end is None:
            return BusLoad(self.load_window_s, 0, 0, self.bitrate)
        return self._meter.load(self.load_window_s, end)

    def elapsed(self, now: float | None = None) -> float:
        """Seconds since the first frame."""
        if self.first_t is None:
            return 0.0
        return max(0.0, (self.last_t if now is None else now) - self.first_t)


#: NMT command specifier → the state it puts a node in (resets: the boot-up will tell).
_NMT_RESULT: dict[int, str] = {0x01: "operational", 0x02: "stopped", 0x80: "pre-operational"}

_HANDLERS: dict[str, Any] = {
    "HEARTBEAT": LiveBusState._on_heartbeat,
    "NMT": LiveBusState._on_nmt,
    "SYNC": LiveBusState._on_sync,
    "EMCY": LiveBusState._on_emcy,
    "SDO_RX": LiveBusState._on_sdo_request,
    "SDO_TX": LiveBusState._on_sdo_response,
    "TIME": lambda self, decoded, t: None,
}
