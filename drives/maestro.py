"""The emulated Elmo Maestro multi-axis motion controller: ``Maestro``.

Toward the host bus the Maestro is a CiA 402 multi-axis device (drives/data/maestro.eds,
whose header documents the objects, the PDO scheme and the EMCY codes): axis k's objects
sit at 0x6000–0x67FF + (k−1)·0x800 and each axis proxies one Elmo drive on the Maestro's
own drive bus, of which it is NMT master and SYNC producer (drives/maestro_master.py:
boot by the canopen master API in a worker thread, cyclic part in the loop thread).

One host SYNC = one drive-bus cycle, all in the loop thread, inside ``on_sync`` (which
EmulatedNode runs after the host's synchronous RPDOs were applied and before its TPDOs
are sampled):

1. per fitted axis: the set-point the host wrote since the last SYNC (0x60C1+off:1 with
   :2, or 0x607A+off) enters the axis's :class:`~drives.maestro_queue.SetpointQueue`
   (depth 0x2000 SYNC periods) and the set-point ``depth`` cycles old comes out;
2. the drive RPDOs go out (controlword + mode every cycle, the IP record or CSP target
   that came out of the queue), then the drive-bus SYNC with a counter;
3. the drives' TPDOs (in-process drives answer within step 2) are copied into the axis
   objects (statusword, position, mode display, velocity, following error), so this
   SYNC's host TPDOs carry the drives' state of this SYNC.

So a set-point that takes effect at host SYNC n (its synchronous RPDO was sent after SYNC
n−1) is in the drive RPDO sent at host SYNC n + depth: the queue delay is exactly
depth × SYNC period, and the drive interpolates to it over the next period (0x60C2 = the
SYNC period).

Decisions (where the brief, CiA 402 or the real product leave room):

* Controlwords are *not* delayed: a quick stop or disable must act at once. Only
  set-points wait in the queue. An IP record enters the queue only in mode 7 with the
  host's controlword bit 4 (enable interpolation) set in the same cycle (with the usual
  RPDO [controlword, record] the host writes a record every cycle, also while enabling;
  those are not a stream). The drive's bit 4 is held at 0 until the first queued record
  comes out, so the drive does not underflow while the queue fills; bit 4 falling (host)
  acts at once and empties the queue (the rest of a stopped stream is dropped). So does
  the drive leaving operation enabled under a running stream (a fault, a quick stop):
  records then stop until the host clears and sets bit 4 again, instead of filling the
  drive's IP buffer. A host that leaves a gap in a running stream gets the drive's
  underflow EMCY, forwarded.
  CSP targets enter the queue in mode 8 only.
* CSP: a target goes to the drive every cycle while the axis is in mode 8: the one due
  from the queue, else the last one sent, else (before the first one, or while the drive
  is not in operation enabled) the drive's own position actual, so enabling never jumps.
* IP period: the drives' 0x60C2 is set from 0x1006 at boot and whenever 0x1006 is
  written (ms when it divides, else finer units); with 0x1006 = 0 (a SYNC consumer whose
  master did not say) 0x60C2:1 = 0, i.e. the drives use the SYNC interval they measure.
  0x60C2+off reads what the drives were given.
* Modes toward the host: 0 (none), 7 (IP), 8 (CSP); others abort 0x06090030. 0x6060+off
  goes to the drive in RPDO1 every cycle; 0x60C0+off is forwarded by SDO (worker).
* 0x2000 may change only while no axis is in operation enabled (else 0x08000022); the
  queues are emptied. 0x60C4+off:6 = 0 clears and disables an axis's queue, 1 enables it.
* Faults: every drive EMCY is forwarded as a Maestro EMCY with the drive's code and error
  register, manufacturer bytes [axis, drive id, code LE, Elmo code]; the drive's error
  reset (0x0000) clears what it forwarded. The Maestro's own findings (0x8130 drive
  heartbeat lost, 0xFF11 no boot-up, 0xFF12 configuration failed, 0xFF13 drive reset,
  0xFF10 statusword fault without a drive EMCY) carry [axis, drive id, ...]. A lost,
  missing, unconfigured or reset drive latches a fault on its axis: the host statusword
  shows FAULT (0x4F → 0x08) until a fault reset (controlword bit 7 rising) while the
  drive is operational again. Several axes may hold one EMCY code; it is cleared when the
  last of them clears it.
* The host master's lost heartbeat (0x1016 of the Maestro) is EMCY 0x8130 with axis 0;
  every axis then gets controlword "quick stop" (0x0002, CiA 402 abort-connection option
  3) and an empty queue, until the host writes that axis's controlword again after its
  heartbeat is back.
* Host NMT: the drive bus runs from the Maestro's power-on whatever its host NMT state;
  reset node (and power-on) boot the drive bus again, reset communication does not.
  Drive-bus cycles follow the host SYNC, which the Maestro also processes in
  PRE-OPERATIONAL (not in STOPPED).

Threads: everything here runs in the loop thread; from elsewhere use ``loop.call``.
"""

from __future__ import annotations

import argparse
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
from canopen.objectdictionary import ObjectDictionary

from hil.canopen.busconfig import BusConfig, open_bus, unique_virtual_channel
from hil.canopen.eds import load_od
from hil.canopen.emcy import ErrorRegister
from hil.canopen.nmt import NmtState, ResetKind
from hil.canopen.node import EMCY_HEARTBEAT, EmulatedNode
from hil.canopen.sdo_abort import DEVICE_STATE, VALUE_RANGE, SdoAbort

from .maestro_master import (
    ELMO_EDS,
    AxisLink,
    BootPlan,
    BusState,
    DriveBusMaster,
    DriveCommand,
    DriveConfig,
    bus_factory_for,
)
from .maestro_queue import CSP, IP, Setpoint, SetpointQueue

if TYPE_CHECKING:
    from hil.canopen.clock import BenchClock
    from hil.canopen.hub import FrameHub
    from hil.canopen.loop import EmulationLoop
    from hil.canopen.store import ParameterStore

__all__ = [
    "AXES",
    "AXIS_STRIDE",
    "EDS_PATH",
    "EMCY_AXIS_FAULT",
    "EMCY_CONFIG_FAILED",
    "EMCY_DRIVE_RESET",
    "EMCY_NO_BOOTUP",
    "AxisLink",
    "BusState",
    "Maestro",
    "build_standalone",
    "default_drive_ids",
    "ip_period_fields",
]

EDS_PATH = Path(__file__).resolve().parent / "data" / "maestro.eds"
AXES = 4
AXIS_STRIDE = 0x800
MODES = frozenset({0, IP, CSP})

EMCY_AXIS_FAULT = 0xFF10
EMCY_NO_BOOTUP = 0xFF11
EMCY_CONFIG_FAILED = 0xFF12
EMCY_DRIVE_RESET = 0xFF13

QUEUE_DEPTH = 0x2000
DRIVE_IDS = 0x2001
DRIVE_BUS = 0x2002
LINK_STATE = 0x2003
QUEUE_FILL = 0x2004
LAST_EMCY = 0x2005
PERIOD_INDEX = 0x1006

#: 0x60C2 when 0x1006 is 0 (the SYNC period is not known): value 0 makes the drive use
#: the SYNC interval it measures (drives/elmo.py).
MEASURED_PERIOD = (0, -3)
CW_IP_ENABLE = 0x0010
CW_FAULT_RESET = 0x0080
QUICK_STOP_CW = 0x0002
_SW_STATE_MASK = 0x006F
_SW_ENABLED = 0x0027
_SW_FAULT_BIT = 0x0008

#: Links that latch a fault on their axis, with the EMCY each raises.
_LINK_FAULTS: dict[AxisLink, tuple[int, int]] = {
    AxisLink.NO_BOOTUP: (EMCY_NO_BOOTUP, ErrorRegister.COMMUNICATION),
    AxisLink.CONFIG_FAILED: (EMCY_CONFIG_FAILED, ErrorRegister.MANUFACTURER),
    AxisLink.HEARTBEAT_LOST: (EMCY_HEARTBEAT, ErrorRegister.COMMUNICATION),
    AxisLink.DRIVE_RESET: (EMCY_DRIVE_RESET, ErrorRegister.COMMUNICATION),
}
_DRIVE = "drive"  # an EMCY the drive sent, forwarded
_OWN = "maestro"  # an EMCY of the Maestro's own finding about the axis


def ip_period_fields(period_us: int) -> tuple[int, int] | None:
    """0x60C2 (:1 value U8, :2 index I8) for a period in µs; ms preferred; None if 0."""
    if period_us <= 0:
        return None
    for index in (-3, -4, -5, -6, -2, -1, 0):
        unit = 10 ** (index + 6)
        if period_us % unit == 0 and period_us // unit <= 0xFF:
            return period_us // unit, index
    return None


def default_drive_ids(node_id: int, axes: int | None = None) -> tuple[int, ...]:
    """Drive ids by the sra7 convention: Maestro 1 → 11–14, Maestro 2 → 15–17, Maestro n
    → 4 ids from 11 + 4·(n−1). Default axes: 3 for node 2, else 4."""
    count = axes if axes is not None else (3 if node_id == 2 else 4)
    first = 11 + 4 * (node_id - 1)
    ids = tuple(range(first, first + count))
    if not 1 <= count <= AXES or ids[-1] > 127:
        raise ValueError(f"no default drive ids for node {node_id} with {count} axes; "
                         "give them explicitly")
    return ids


@dataclass(slots=True, eq=False)
class _Axis:
    """Host-side state of one axis (loop thread)."""

    number: int
    drive_id: int  # 0: not fitted
    queue: SetpointQueue
    offset: int = 0
    pending_ip: int | None = None
    pending_csp: int | None = None
    prev_cw: int = 0
    ip_gate: bool = False
    ip_blocked: bool = False
    last_csp: int | None = None
    cw_override: int | None = None
    fault_latched: bool = False
    sw_fault_emcy: bool = False
    forwarded: set[int] = field(default_factory=set)
    #: What the axis objects hold (statusword, position, mode, velocity, FE, fill).
    published: tuple[int, ...] | None = None

    def reset(self, depth: int) -> None:
        self.queue.resize(depth)
        self.queue.enabled = True
        self.pending_ip = self.pending_csp = self.last_csp = self.cw_override = None
        self.prev_cw = 0
        self.published = None
        self.ip_gate = self.ip_blocked = self.fault_latched = self.sw_fault_emcy = False
        self.forwarded.clear()


class Maestro(EmulatedNode):
    """An Elmo Maestro on the host hub with its drive bus on ``drive_hub`` (module doc).

    ``drive_ids[k-1]`` is the node id of axis k's drive (1–4 axes). ``drive_bus`` opens a
    second instance of the drive-bus channel for the boot task's canopen Network: a
    :class:`BusConfig`, a callable returning a python-can bus, or ``None`` to derive it from
    ``drive_hub.bus`` (virtual or socketcan). ``sync_producer`` / ``sync_period_us`` /
    ``queue_depth`` replace the EDS defaults of 0x1005 bit 30, 0x1006 and 0x2000 (a saved
    parameter set still wins). Without ``drive_hub`` the Maestro has no axes fitted.
    """

    def __init__(
        self,
        eds: str | Path | ObjectDictionary,
        node_id: int,
        hub: FrameHub,
        clock: BenchClock,
        store: ParameterStore | None = None,
        name: str | None = None,
        *,
        drive_hub: FrameHub | None = None,
        drive_ids: Sequence[int] = (),
        drive_bus: BusConfig | Callable[[], can.BusABC] | None = None,
        drive_eds: str | Path = ELMO_EDS,
        sync_producer: bool | None = None,
        sync_period_us: int | None = None,
        queue_depth: int | None = None,
        sdo_timeout_s: float = 0.5,
    ) -> None:
        od = eds if isinstance(eds, ObjectDictionary) else load_od(eds, node_id)
        if sync_producer is not None:
            od[0x1005].default = 0x80 | (1 << 30 if sync_producer else 0)
        if sync_period_us is not None:
            od[PERIOD_INDEX].default = int(sync_period_us)
        if queue_depth is not None:
            od[QUEUE_DEPTH].default = int(queue_depth)
        if drive_hub is hub:
            raise ValueError("the drive bus must be a bus of its own: the Maestro is its SYNC "
                             "producer and NMT master")
        ids = tuple(int(i) for i in drive_ids) if drive_hub is not None else ()
        if len(ids) > AXES or len(set(ids)) != len(ids) or not all(1 <= i <= 127 for i in ids):
            raise ValueError(f"drive ids {ids}: 1 to {AXES} distinct node ids 1..127")
        super().__init__(od, node_id, hub, clock, store, name)
        self.sdo_timeout_s = sdo_timeout_s
        depth = int(self.od.get(QUEUE_DEPTH, 0))
        self.axes = [
            _Axis(k, ids[k - 1] if k <= len(ids) else 0, SetpointQueue(depth),
                  offset=(k - 1) * AXIS_STRIDE)
            for k in range(1, AXES + 1)
        ]
        self._fitted = tuple(ax for ax in self.axes if ax.drive_id)
        self._axis_objects: dict[int, tuple[_Axis, int]] = {
            base + ax.offset: (ax, base)
            for ax in self.axes
            for base in (0x6040, 0x6060, 0x60C0, 0x60C1, 0x607A, 0x60C4)
        }
        self._axis_errors: dict[int, set[tuple[int, str]]] = {}
        self._host_lost = False
        self.host_syncs = 0
        self.master: DriveBusMaster | None = None
        if drive_hub is not None:
            if isinstance(drive_bus, BusConfig):
                config = drive_bus
                factory: Callable[[], can.BusABC] = lambda: open_bus(config)  # noqa: E731
            else:
                factory = drive_bus or bus_factory_for(drive_hub.bus)
            self.master = DriveBusMaster(
                drive_hub, clock, ids, self, open_bus=factory,
                beat_state=lambda: int(self.state), drive_eds=drive_eds, name=self.name,
            )
        self._s16 = struct.Struct("<H")

    # ================================================================== public API

    @property
    def drive_bus_state(self) -> BusState:
        """OFF, BOOTING or RUNNING (0x2002:2)."""
        return self.master.state if self.master is not None else BusState.OFF

    @property
    def boot_complete(self) -> bool:
        """The drive bus runs and no configuration task is pending (loop thread)."""
        master = self.master
        return master is not None and master.state is BusState.RUNNING and not master.busy

    def link(self, axis: int) -> AxisLink:
        """What the Maestro knows of axis ``axis``'s drive (0x2003:axis)."""
        ax = self.axes[axis - 1]
        if not ax.drive_id or self.master is None:
            return AxisLink.NOT_FITTED
        return self.master.links[axis - 1]

    def queue(self, axis: int) -> SetpointQueue:
        """The set-point queue of axis ``axis`` (for tests and monitors)."""
        return self.axes[axis - 1].queue

    # ================================================================== EmulatedNode hooks

    def on_reset(self, kind: ResetKind) -> None:
        od = self.od
        depth = int(od.get(QUEUE_DEPTH, 0))
        od.set(DRIVE_BUS, 1, len(self._fitted))
        for ax in self.axes:
            off = ax.offset
            od.set(DRIVE_IDS, ax.number, ax.drive_id)
            od.set(LINK_STATE, ax.number, int(self.link(ax.number)))
            od.set(0x60C4 + off, 2, depth)
            if not ax.drive_id:
                od.set(0x67FF + off, 0, 0)
                for n in (ax.number, ax.number + AXES):  # this axis's PDOs: invalid
                    for comm in (0x1400 + n - 1, 0x1800 + n - 1):
                        if od.has(comm, 1):
                            od.set(comm, 1, od.get(comm, 1) | 0x80000000)
        self._publish_ip_period()
        if kind is ResetKind.COMMUNICATION:
            return
        for ax in self.axes:
            ax.reset(depth)
        self._axis_errors.clear()
        self._host_lost = False
        self.host_syncs = 0
        if self.master is not None:
            self.master.start(self._boot_plan(), int(od.get(DRIVE_BUS, 5)),
                              int(od.get(DRIVE_BUS, 6)))

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        if new is NmtState.INITIALISING and not self.powered and self.master is not None:
            self.master.stop()  # power off: the drive bus goes with it

    def on_od_write(self, index: int, sub: int, value: Any) -> None:
        if index >= 0x6000:
            entry = self._axis_objects.get(index)
            if entry is None:
                return
            ax, base = entry
            if base == 0x6040:
                if not self._host_lost:
                    ax.cw_override = None
            elif base == 0x60C1:
                if sub == 1:
                    ax.pending_ip = value
            elif base == 0x607A:
                ax.pending_csp = value
            elif base == 0x6060:
                if value not in MODES:
                    raise SdoAbort(VALUE_RANGE, f"mode {value}: the Maestro offers 0, 7, 8")
            elif base == 0x60C4:
                if sub == 6:
                    ax.queue.enabled = bool(value)
                    if not value:
                        ax.queue.clear()
            elif base == 0x60C0 and self.master is not None and ax.drive_id:
                self.master.forward_writes([(ax.drive_id, 0x60C0, 0, int(value))])
        elif index == QUEUE_DEPTH:
            self._set_depth(int(value))
        elif index == PERIOD_INDEX:
            self.hub.loop.call_soon(self._period_changed)  # after the value is stored

    def on_od_read(self, index: int, sub: int) -> None:
        if 0x6000 <= index < 0x6000 + AXES * AXIS_STRIDE and self.master is not None:
            ax = self.axes[(index - 0x6000) // AXIS_STRIDE]
            if ax.drive_id:
                self._publish(ax)  # SDO reads between SYNCs see the latest drive data

    def on_sync(self, counter: int | None) -> None:
        self.host_syncs += 1
        master = self.master
        if master is None or master.state is BusState.OFF:
            return
        od = self.od
        get_raw, unpack = od.get_raw, self._s16.unpack
        images = master.images
        commands: list[DriveCommand | None] = []
        for ax in self._fitted:
            off = ax.offset
            cw = unpack(get_raw(0x6040 + off, 0))[0]
            mode = od.get(0x6060 + off, 0)
            new: Setpoint | None = None
            if self._host_lost:
                pass
            elif mode == IP:
                if not cw & CW_IP_ENABLE:
                    ax.ip_blocked = False
                elif ax.ip_gate and images[ax.number - 1].statusword & _SW_STATE_MASK != (
                        _SW_ENABLED):
                    # The drive left operation enabled under a running stream (fault, quick
                    # stop): its IP buffer would only fill up. Stop the stream until the
                    # host clears and sets bit 4 again.
                    ax.ip_gate = False
                    ax.ip_blocked = True
                    ax.queue.clear()
                if ax.pending_ip is not None and cw & CW_IP_ENABLE and not ax.ip_blocked:
                    new = Setpoint(IP, ax.pending_ip, od.get(0x60C1 + off, 2), self.host_syncs)
            elif mode == CSP and ax.pending_csp is not None:
                new = Setpoint(CSP, ax.pending_csp, 0, self.host_syncs)
            ax.pending_ip = ax.pending_csp = None
            due = ax.queue.step(new)
            ip = csp = None
            if due is not None:
                if due.kind == IP:
                    ip = (due.position, due.velocity)
                else:
                    csp = due.position
            rising = cw & ~ax.prev_cw
            falling = ax.prev_cw & ~cw
            ax.prev_cw = cw
            if rising & CW_FAULT_RESET:
                self._fault_reset(ax)
            drive_cw = cw
            if mode == IP:
                if not cw & CW_IP_ENABLE:
                    if falling & CW_IP_ENABLE:
                        ax.queue.clear()
                    ax.ip_gate = False
                elif ip is not None:
                    ax.ip_gate = True
                if not ax.ip_gate:
                    drive_cw &= ~CW_IP_ENABLE
            elif mode == CSP:
                image = images[ax.number - 1]
                if csp is not None:
                    ax.last_csp = csp
                elif image.statusword & _SW_STATE_MASK != _SW_ENABLED:
                    ax.last_csp = None
                if csp is None:
                    csp = ax.last_csp if ax.last_csp is not None else image.position
            if ax.cw_override is not None:
                drive_cw = ax.cw_override
            commands.append(DriveCommand(drive_cw, mode, ip, csp))
        if master.state is BusState.RUNNING:
            master.cycle(commands)
        for ax in self._fitted:
            self._publish(ax)
        self.od_set_by_device(DRIVE_BUS, 9, master.cycles)
        self.od_set_by_device(DRIVE_BUS, 10, master.sync_counter)

    def on_heartbeat_lost(self, node_id: int) -> None:
        """The host master is gone: quick stop on every axis, queues emptied."""
        self._host_lost = True
        for ax in self._fitted:
            ax.queue.clear()
            ax.ip_gate = False
            ax.cw_override = QUICK_STOP_CW

    def heartbeat_emcy_data(self, node_id: int) -> bytes:
        """EMCY 0x8130 for the host master: axis 0 (the Maestro itself), the peer's id."""
        return bytes((0, node_id, EMCY_HEARTBEAT & 0xFF, EMCY_HEARTBEAT >> 8, 0))

    def _peer_restored(self, peer: int) -> None:
        # EmulatedNode's own rule, widened: 0x8130 may also be held by lost drives.
        if not self.hb_consumer.lost_peers():
            self._host_lost = False
            if not self._axis_errors.get(EMCY_HEARTBEAT):
                self.emcy.clear_error(EMCY_HEARTBEAT)

    # ================================================================== DriveBusListener

    def drive_emcy(self, axis: int, code: int, register: int, elmo: int) -> None:
        """A drive's EMCY: forwarded with the axis, or its error reset clears the axis's."""
        ax = self.axes[axis - 1]
        self.od_set_by_device(LAST_EMCY, axis, code | register << 16 | elmo << 24)
        self.od_set_by_device(0x603F + ax.offset, 0, code)
        if code == 0:
            for old in sorted(ax.forwarded):
                self._clear_axis(old, axis, _DRIVE)
            ax.forwarded.clear()
            return
        ax.forwarded.add(code)
        if ax.sw_fault_emcy:  # the drive's own EMCY now explains the fault
            ax.sw_fault_emcy = False
            self._clear_axis(EMCY_AXIS_FAULT, axis, _OWN)
        self._raise_axis(code, register, axis, _DRIVE,
                         bytes((axis, ax.drive_id, code & 0xFF, code >> 8, elmo & 0xFF)))

    def link_changed(self, axis: int, link: AxisLink, detail: bytes) -> None:
        """The master's view of a drive changed: latch or clear axis faults and EMCYs."""
        ax = self.axes[axis - 1]
        self.od_set_by_device(LINK_STATE, axis, int(link))
        fault = _LINK_FAULTS.get(link)
        if fault is not None:
            code, bits = fault
            ax.fault_latched = True
            ax.ip_gate = False
            ax.queue.clear()
            if link is AxisLink.HEARTBEAT_LOST:  # as for the host master: code LE, 0
                detail = code.to_bytes(2, "little")
            extra = (detail + bytes(3))[:3]
            self._raise_axis(code, bits, axis, _OWN, bytes((axis, ax.drive_id)) + extra)
        elif link is AxisLink.OPERATIONAL:
            self._clear_axis(EMCY_HEARTBEAT, axis, _OWN)
        if self.master is not None:
            self._publish(ax)

    def bus_state_changed(self, state: BusState) -> None:
        """0x2002:2 follows the drive bus."""
        self.od_set_by_device(DRIVE_BUS, 2, int(state))

    def drive_config(self, axis: int) -> DriveConfig:
        """Mode and IP sub-mode for (re)configuring axis ``axis``'s drive, as the host set them."""
        ax = self.axes[axis - 1]
        return DriveConfig(axis, ax.drive_id, int(self.od.get(0x6060 + ax.offset, 0)),
                           int(self.od.get(0x60C0 + ax.offset, 0)))

    # ================================================================== internals

    def _boot_plan(self) -> BootPlan:
        od = self.od
        return BootPlan(
            drives=tuple(self.drive_config(ax.number) for ax in self._fitted),
            master_id=int(od.get(DRIVE_BUS, 3)),
            drive_heartbeat_ms=int(od.get(DRIVE_BUS, 4)),
            drive_watch_ms=int(od.get(DRIVE_BUS, 7)),
            ip_period=ip_period_fields(int(od.get(PERIOD_INDEX, 0))) or MEASURED_PERIOD,
            bootup_timeout_s=int(od.get(DRIVE_BUS, 8)) / 1000,
            sdo_timeout_s=self.sdo_timeout_s,
        )

    def _publish(self, ax: _Axis) -> None:
        """Axis objects from the drive's latest TPDOs, with the Maestro's fault overlay."""
        master = self.master
        assert master is not None
        image = master.images[ax.number - 1]
        off = ax.offset
        set_ = self.od_set_by_device
        drive_sw = image.statusword
        sw = drive_sw
        if ax.fault_latched:
            sw = (sw & ~0x4F) | _SW_FAULT_BIT
        fill = ax.queue.fill
        now = (sw, image.position, image.mode_display, image.velocity,
               image.following_error, fill)
        last = ax.published
        if now != last:  # only what changed (cheap per SYNC; events for changed values)
            ax.published = now
            if last is None or sw != last[0]:
                set_(0x6041 + off, 0, sw)
            if last is None or now[1] != last[1]:
                set_(0x6064 + off, 0, now[1])
            if last is None or now[2] != last[2]:
                set_(0x6061 + off, 0, now[2])
            if last is None or now[3] != last[3]:
                set_(0x606C + off, 0, now[3])
            if last is None or now[4] != last[4]:
                set_(0x60F4 + off, 0, now[4])
            if last is None or fill != last[5]:
                set_(QUEUE_FILL, ax.number, fill)
                set_(0x60C4 + off, 4, fill)
        faulted = bool(drive_sw & _SW_FAULT_BIT) and master.links[ax.number - 1] in (
            AxisLink.OPERATIONAL, AxisLink.HEARTBEAT_LOST)
        if faulted and not ax.forwarded and not ax.sw_fault_emcy:
            ax.sw_fault_emcy = True
            self._raise_axis(EMCY_AXIS_FAULT, ErrorRegister.MANUFACTURER, ax.number, _OWN,
                             bytes((ax.number, ax.drive_id, drive_sw & 0xFF, drive_sw >> 8)))
        elif not faulted and ax.sw_fault_emcy:
            ax.sw_fault_emcy = False
            self._clear_axis(EMCY_AXIS_FAULT, ax.number, _OWN)

    def _fault_reset(self, ax: _Axis) -> None:
        """Host fault reset on an axis: the Maestro's latch goes once the drive is back."""
        if not ax.fault_latched or self.master is None:
            return
        if self.master.links[ax.number - 1] is not AxisLink.OPERATIONAL:
            return
        ax.fault_latched = False
        for code in (EMCY_NO_BOOTUP, EMCY_CONFIG_FAILED, EMCY_DRIVE_RESET):
            self._clear_axis(code, ax.number, _OWN)

    def _raise_axis(self, code: int, bits: int, axis: int, source: str, data: bytes) -> None:
        self._axis_errors.setdefault(code, set()).add((axis, source))
        self.emcy.raise_error(code, bits, data)

    def _clear_axis(self, code: int, axis: int, source: str) -> None:
        holders = self._axis_errors.get(code)
        if not holders or (axis, source) not in holders:
            return
        holders.discard((axis, source))
        if holders:
            return
        del self._axis_errors[code]
        if code == EMCY_HEARTBEAT and self.hb_consumer.lost_peers():
            return  # the host master is still missing
        self.emcy.clear_error(code)

    def _set_depth(self, depth: int) -> None:
        enabled = any(
            self.od.get(0x6041 + ax.offset, 0) & _SW_STATE_MASK == _SW_ENABLED
            for ax in self._fitted
        )
        if enabled:
            raise SdoAbort(DEVICE_STATE, "queue depth may change only with no axis enabled")
        for ax in self.axes:
            ax.queue.resize(depth)
            self.od.set(0x60C4 + ax.offset, 2, depth)

    def _publish_ip_period(self) -> tuple[int, int] | None:
        fields = ip_period_fields(int(self.od.get(PERIOD_INDEX, 0)))
        value, index = fields if fields is not None else (0, -3)
        for ax in self.axes:
            self.od.set(0x60C2 + ax.offset, 1, value)
            self.od.set(0x60C2 + ax.offset, 2, index)
        return fields

    def _period_changed(self) -> None:
        """0x1006 was written: the drives interpolate over the new period from now on."""
        fields = self._publish_ip_period() or MEASURED_PERIOD
        master = self.master
        if master is None or master.state is BusState.OFF:
            return
        writes = []
        for ax in self._fitted:
            writes += [(ax.drive_id, 0x60C2, 1, fields[0]), (ax.drive_id, 0x60C2, 2, fields[1])]
        master.forward_writes(writes)


# ====================================================================== standalone


def build_standalone(
    args: argparse.Namespace,
    od: ObjectDictionary,
    node_id: int,
    hub: FrameHub,
    loop: EmulationLoop,
    name: str,
) -> tuple[EmulatedNode, list[EmulatedNode]]:
    """`hil device maestro`: a Maestro and its drives on a private in-process drive bus.

    Options (hil/devices.py): ``--axes N``, ``--drive-ids 11,12,13,14`` (default:
    :func:`default_drive_ids`), ``--queue-depth N``, ``--sync-period-us N`` (the Maestro
    then produces the host SYNC). Returns the Maestro and the drives to power on first.
    """
    from .elmo import ElmoDrive  # the drives only where they are wanted

    text = getattr(args, "drive_ids", None)
    axes = getattr(args, "axes", None)
    if text:
        try:
            ids = tuple(int(part, 0) for part in str(text).split(","))
        except ValueError:
            raise ValueError(f"--drive-ids {text!r}: expected node ids like 11,12,13") from None
        if axes is not None and axes != len(ids):
            raise ValueError(f"--axes {axes} but {len(ids)} drive ids given")
    else:
        ids = default_drive_ids(node_id, axes)
    if node_id in ids:
        raise ValueError(f"drive ids {ids} include the Maestro's own node id {node_id}")
    config = BusConfig("virtual", unique_virtual_channel(f"{name}-drives"))
    drive_hub = loop.add_hub(f"{name}-drives", open_bus(config), own_bus=True)
    drives: list[EmulatedNode] = [
        ElmoDrive(ELMO_EDS, i, drive_hub, loop.clock, name=f"elmo{i}") for i in ids
    ]
    period = getattr(args, "sync_period_us", None)
    maestro = Maestro(
        od, node_id, hub, loop.clock, name=name, drive_hub=drive_hub, drive_ids=ids,
        drive_bus=config, sync_producer=True if period else None, sync_period_us=period,
        queue_depth=getattr(args, "queue_depth", None),
    )
    return maestro, drives
