"""The Maestro's master side: NMT master and SYNC producer of its own drive bus.

Why it is split from the host side (drives/maestro.py): the host side is a CiA 301 slave
(an ``EmulatedNode``), this side is a CANopen *master* of other nodes, with a boot phase
that has to block on SDO answers. Keeping it here keeps the slave hooks short and lets the
master be read (and tested) as one thing.

Two phases, two threads (the contract of docs/design/canopen-core.md: node state belongs
to the emulation loop's thread):

* **Boot task** (worker thread ``<name>-boot``). Configuration uses the ``canopen``
  package's master API, as any third-party master would: a ``canopen.Network`` on its own
  python-can bus instance of the drive-bus channel, one ``RemoteNode(id, elmo_gold.eds)``
  per drive, SDO downloads and ``PdoMap.read()`` / ``save()``. canopen's SDO client blocks
  until the answer arrives, and the answer comes from a drive that runs in the loop
  thread, so the task cannot run there: it runs in a worker, and the loop keeps
  dispatching frames (the drive hub's reader thread queues the Network's frames into the
  loop's inbox like any other bus traffic). The worker receives an immutable
  :class:`BootPlan` and threading.Events; it never reads or writes node state. Everything
  it learns goes back through ``loop.call_soon``, tagged with the task's generation so a
  result of a task that was cancelled meanwhile (NMT reset of the Maestro, power-off) is
  dropped in the loop thread. Its canopen Network is disconnected when the task ends, so
  nothing of canopen runs during the cyclic phase.
* **Cyclic part** (loop thread). :meth:`DriveBusMaster.cycle` is called by the host side
  once per host SYNC: it sends each drive's RPDOs (controlword and mode every cycle, an IP
  record or CSP target when one is due) and then the drive-bus SYNC with a counter, all
  through the drive hub. Drives in the same process answer within that call (the hub's
  local fan-out), so their TPDOs are decoded into :class:`DriveImage` before the call
  returns and the host TPDOs of the same SYNC carry them. Drives in another process
  answer later: the images then hold the latest TPDOs received (one cycle older).

Boot sequence (per drive-bus boot: the Maestro's power-on or NMT reset node):

1. loop thread: NMT reset communication to each drive ([0x82, id]), the Maestro's own
   heartbeat on the drive bus starts (0x2002:6), boot-ups are watched;
2. worker: wait for each drive's boot-up (time-out 0x2002:8 per drive, wall clock: boot is
   configuration; a drive that stays silent is reported and left out);
3. worker, per drive: 0x1017 heartbeat producer, 0x1016:1 consumer watching the Maestro,
   0x6060 mode, 0x60C0 IP sub-mode, 0x60C2 IP period = the SYNC period, then the PDO maps
   of :data:`DRIVE_RPDOS` / :data:`DRIVE_TPDOS` (read, changed, saved: the CiA 301 remap
   procedure as canopen performs it). An SDO abort or time-out fails that drive only; the
   time-out is bench time after the drive got the request (drives/maestro_sdo_watch.py),
   so a stall of the emulation loop is never reported as a drive that did not answer;
4. loop thread: NMT start of every configured drive, heartbeat watch of each one
   (0x2002:5, armed at once: the configuration counts as its first sign of life).

Later tasks use the same worker: a drive that boots while running (it was reset or power
cycled and lost its configuration) is configured again, so is one that boots after its
boot-up time-out or after a failed configuration, and SDO writes the host makes to drive
parameters that live on the drive (0x60C0, the IP period) are forwarded. Tasks run one at
a time, in request order; a cancelled task stops at its next SDO step.

python-can is imported for ``can.Message`` (the master's frames go through
``FrameHub.send`` like every node's) and for the worker's second bus instance.

Determinism: the cyclic part runs on the bench clock in the loop thread, so a lockstep run
gives the same frames every time. The boot frames are paced by the worker's SDO round
trips, so a lockstep bench lets the boot finish before it starts stepping (e.g.
``loop.run_until(lambda: maestro.boot_complete)``: bench time stands still, the frame
sequence on the drive bus is then fixed too).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import logging
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import can
import canopen
from canopen.objectdictionary import ObjectDictionary

from hil.canopen.eds import load_od
from hil.canopen.heartbeat import HEARTBEAT_BASE, HeartbeatConsumer, HeartbeatProducer

from .maestro_sdo_watch import SdoWatch, wait_in_bench_time

if TYPE_CHECKING:
    from hil.canopen.clock import BenchClock
    from hil.canopen.hub import FrameHub, Subscription

__all__ = [
    "DRIVE_RPDOS",
    "DRIVE_TPDOS",
    "ELMO_EDS",
    "AxisLink",
    "BootPlan",
    "BusState",
    "DriveBusListener",
    "DriveBusMaster",
    "DriveCommand",
    "DriveConfig",
    "DriveImage",
]

log = logging.getLogger(__name__)

ELMO_EDS = Path(__file__).resolve().parent / "data" / "elmo_gold.eds"

NMT_START = 0x01
NMT_RESET_COMMUNICATION = 0x82
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
SYNC_COUNTER_MAX = 240  # the drive-bus SYNC counter runs 1..240 (CiA 301 maximum)

#: Drive RPDO mapping set up at boot: number → (index, sub) in frame order; () = disabled.
#: ``DriveBusMaster.cycle`` packs the fields in exactly this order, and the TPDO handlers
#: unpack DRIVE_TPDOS' fields in theirs: change the tables and those lines together.
#: RPDO1 goes every cycle; RPDO2 only in a cycle with an IP record due (velocity first:
#: the drive pushes a record when its position is written, with the velocity last
#: written); RPDO3 only with a CSP target. All synchronous (type 1): applied at the
#: drive-bus SYNC that follows them.
DRIVE_RPDOS: dict[int, tuple[tuple[int, int], ...]] = {
    1: ((0x6040, 0), (0x6060, 0)),
    2: ((0x60C1, 2), (0x60C1, 1)),
    3: ((0x607A, 0),),
    4: (),
}
#: Drive TPDO mapping set up at boot; both sent at every drive-bus SYNC (type 1).
DRIVE_TPDOS: dict[int, tuple[tuple[int, int], ...]] = {
    1: ((0x6041, 0), (0x6064, 0), (0x6061, 0)),
    2: ((0x606C, 0), (0x60F4, 0)),
    3: (),
    4: (),
}
_RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
_TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
_STRUCT_CODES = {1: "?", 2: "b", 3: "h", 4: "i", 5: "B", 6: "H", 7: "I"}


class AxisLink(enum.IntEnum):
    """What the Maestro knows of the drive of one axis (0x2003:k)."""

    NOT_FITTED = 0
    WAITING = 1
    CONFIGURING = 2
    OPERATIONAL = 3
    NO_BOOTUP = 4
    CONFIG_FAILED = 5
    HEARTBEAT_LOST = 6
    DRIVE_RESET = 7


class BusState(enum.IntEnum):
    """Drive-bus state (0x2002:2)."""

    OFF = 0
    BOOTING = 1
    RUNNING = 2


@dataclass(frozen=True, slots=True)
class DriveConfig:
    """What the boot task writes to one drive besides the PDO maps."""

    axis: int
    node_id: int
    mode: int = 0
    ip_sub_mode: int = 0


@dataclass(frozen=True, slots=True)
class BootPlan:
    """Immutable input of one worker task (the worker reads nothing else)."""

    drives: tuple[DriveConfig, ...]
    master_id: int = 127
    drive_heartbeat_ms: int = 100
    drive_watch_ms: int = 300  # the drives' consumer time for the Maestro's heartbeat
    ip_period: tuple[int, int] | None = None  # 0x60C2 (value, index), None: leave it
    bootup_timeout_s: float = 2.0
    sdo_timeout_s: float = 0.5  # bench time after the drive got the request
    #: Wall-clock backstop of one SDO answer (a loop that no longer runs, a lockstep boot).
    sdo_wall_cap_s: float = 10.0
    #: Extra SDO downloads after the configuration: (node id, index, sub, value).
    writes: tuple[tuple[int, int, int, int], ...] = ()
    configure: bool = True  # False: only the extra writes (a forwarding task)


@dataclass(slots=True)
class DriveImage:
    """The latest TPDO data of one drive, decoded (loop thread)."""

    statusword: int = 0
    position: int = 0
    mode_display: int = 0
    velocity: int = 0
    following_error: int = 0
    tpdos: int = 0
    nmt_state: int | None = None


@dataclass(slots=True)
class DriveCommand:
    """What one drive gets in one cycle (``None``: that RPDO is not sent)."""

    controlword: int
    mode: int
    ip: tuple[int, int] | None = None  # (position, velocity)
    csp: int | None = None


class DriveBusListener(Protocol):
    """What the host side hears from the master (all calls in the loop thread)."""

    def drive_emcy(self, axis: int, code: int, register: int, elmo: int) -> None: ...

    def link_changed(self, axis: int, link: AxisLink, detail: bytes) -> None: ...

    def bus_state_changed(self, state: BusState) -> None: ...

    def drive_config(self, axis: int) -> DriveConfig:
        """Mode and IP sub-mode the drive of ``axis`` should get now (reconfiguration)."""


@dataclass(slots=True)
class _Layout:
    """Compiled drive PDOs of one drive, from the maps the boot task saved."""

    rpdo: dict[int, tuple[int, struct.Struct]] = field(default_factory=dict)
    tpdo: dict[int, tuple[int, struct.Struct]] = field(default_factory=dict)


class _ConfigError(Exception):
    """One SDO step of a drive's configuration failed: which object, and why."""

    def __init__(self, index: int, sub: int, reason: str) -> None:
        super().__init__(f"0x{index:04X}:{sub:02X}: {reason}")
        self.index = index
        self.sub = sub


@functools.lru_cache(maxsize=64)
def _drive_od(eds: str, node_id: int) -> ObjectDictionary:
    """Parsed drive EDS per node id (parsing is the slow part of a boot; the dictionary is
    only read by canopen's RemoteNode)."""
    return load_od(eds, node_id)


def bus_factory_for(bus: can.BusABC) -> Callable[[], can.BusABC]:
    """Open another instance of ``bus``'s channel (virtual or socketcan), for the boot
    task's canopen Network; other interfaces need an explicit factory."""
    from can.interfaces.virtual import VirtualBus

    if isinstance(bus, VirtualBus):
        virtual = bus.channel_id
        return lambda: can.Bus(interface="virtual", channel=virtual)
    if type(bus).__name__ == "SocketcanBus":
        socketcan = bus.channel
        return lambda: can.Bus(interface="socketcan", channel=socketcan)
    raise ValueError(
        f"cannot open a second instance of {bus!r} for the Maestro's boot task: pass "
        "drive_bus (a BusConfig or a callable returning a python-can bus)"
    )


class DriveBusMaster:
    """NMT master, SYNC producer and heartbeat watch of one drive bus (module docstring).

    ``drive_ids[k-1]`` is the node id of axis k's drive. ``open_bus()`` returns a new
    python-can bus on the drive-bus channel (used by the worker only). ``beat_state()``
    gives the NMT state byte of the Maestro's heartbeat on the drive bus.
    """

    def __init__(
        self,
        hub: FrameHub,
        clock: BenchClock,
        drive_ids: Sequence[int],
        listener: DriveBusListener,
        *,
        open_bus: Callable[[], can.BusABC],
        beat_state: Callable[[], int],
        drive_eds: str | Path = ELMO_EDS,
        name: str = "maestro",
    ) -> None:
        self.hub = hub
        self.loop = hub.loop
        self.clock = clock
        self.drive_ids = tuple(int(i) for i in drive_ids)
        self.listener = listener
        self.name = name
        self.sender = f"{name}-master"
        self._open_bus = open_bus
        self._beat_state = beat_state
        self._drive_eds = str(drive_eds)
        n = len(self.drive_ids)
        self.state = BusState.OFF
        self.links: list[AxisLink] = [AxisLink.WAITING] * n
        self.images: list[DriveImage] = [DriveImage() for _ in range(n)]
        self.cycles = 0
        self.sync_counter = 0
        self.boot_log: list[str] = []
        self._layouts: list[_Layout | None] = [None] * n
        self._axis_of = {node_id: k for k, node_id in enumerate(self.drive_ids, 1)}
        self._subs: list[Subscription] = []
        self._generation = 0
        self._bootups: dict[int, threading.Event] = {}
        self._cancel: threading.Event | None = None
        self._worker: threading.Thread | None = None
        self._last_thread: threading.Thread | None = None
        self._queue: list[tuple[BootPlan, dict[int, threading.Event]]] = []
        self._task_nodes: tuple[int, ...] = ()
        self._sdo_watch: SdoWatch | None = None
        self._plan = BootPlan(())
        self._watch_ms = 0
        self._producer = HeartbeatProducer(clock, self._beat)
        self._consumer = HeartbeatConsumer(clock, self._drive_lost, self._drive_restored)
        # Hot path: per axis (rpdo1 cob, struct, rpdo2, rpdo3) or None when not operational.
        self._tx: list[tuple[int, struct.Struct, int, struct.Struct, int, struct.Struct] | None]
        self._tx = [None] * n
        self._message = can.Message
        self._send = hub.send

    # ================================================================== lifecycle

    @property
    def busy(self) -> bool:
        """True while a worker task runs or waits (loop thread)."""
        return self._worker is not None or bool(self._queue)

    def start(self, plan: BootPlan, watch_ms: int, master_heartbeat_ms: int) -> None:
        """Boot the drive bus (loop thread): resets, heartbeat, then the boot task."""
        self.stop()
        self._generation += 1
        self._plan = plan
        self._watch_ms = int(watch_ms)
        self.cycles = 0
        self.sync_counter = 0
        self.boot_log = []
        self.images = [DriveImage() for _ in self.drive_ids]
        self._layouts = [None] * len(self.drive_ids)
        self._set_state(BusState.BOOTING)
        hub, owner = self.hub, self.sender
        for k, node_id in enumerate(self.drive_ids, 1):
            self._subs += [
                hub.subscribe(HEARTBEAT_BASE + node_id,
                              functools.partial(self._on_heartbeat, k), owner),
                hub.subscribe(EMCY_BASE + node_id, functools.partial(self._on_emcy, k), owner),
                hub.subscribe(_TPDO_BASES[0] + node_id,
                              functools.partial(self._on_tpdo1, k), owner),
                hub.subscribe(_TPDO_BASES[1] + node_id,
                              functools.partial(self._on_tpdo2, k), owner),
            ]
        self._consumer.configure(
            {k: (node_id << 16) | self._watch_ms for k, node_id in enumerate(self.drive_ids, 1)}
            if self._watch_ms else {}
        )
        self._bootups = {node_id: threading.Event() for node_id in self.drive_ids}
        for k in range(1, len(self.drive_ids) + 1):
            self._set_link(k, AxisLink.WAITING)
        self._producer.set_time_ms(master_heartbeat_ms)
        for node_id in self.drive_ids:
            self._nmt(NMT_RESET_COMMUNICATION, node_id)
        self._run_task(plan)

    def stop(self) -> None:
        """Drive bus off (loop thread): the task is cancelled, timers and handlers go."""
        self._generation += 1
        if self._cancel is not None:
            self._cancel.set()
        self._cancel = None
        self._worker = None  # a cancelled worker ends by itself; its results are dropped
        self._queue.clear()
        self._task_nodes = ()
        self._close_sdo_watch()
        self._bootups = {}
        self._producer.stop()
        self._consumer.stop()
        for sub in self._subs:
            self.hub.unsubscribe(sub)
        self._subs = []
        self._tx = [None] * len(self.drive_ids)
        if self.state is not BusState.OFF:
            self._set_state(BusState.OFF)

    def forward_writes(self, writes: Sequence[tuple[int, int, int, int]]) -> None:
        """SDO downloads to drives, in a worker task (loop thread; fire and forget)."""
        if self.state is BusState.OFF or not writes:
            return
        self._run_task(BootPlan((), sdo_timeout_s=self._plan.sdo_timeout_s,
                                writes=tuple(writes), configure=False))

    def join_worker(self, timeout_s: float = 10.0) -> bool:
        """Wait for the last worker thread, also a cancelled one (not from the loop thread:
        a running task needs the loop; for tests and shutdown)."""
        worker = self._last_thread
        if worker is None:
            return True
        worker.join(timeout_s)
        return not worker.is_alive()

    # ================================================================== cyclic part

    def cycle(self, commands: Sequence[DriveCommand | None]) -> None:
        """One drive-bus cycle (loop thread): RPDOs of every operational drive, then SYNC.

        ``commands[k-1]`` is axis k's, ``None`` for an axis that gets nothing.
        """
        message, send, sender = self._message, self._send, self.sender
        for tx, cmd in zip(self._tx, commands, strict=False):
            if tx is None or cmd is None:
                continue
            cob1, s1, cob2, s2, cob3, s3 = tx
            send(message(arbitration_id=cob1, is_extended_id=False,
                         data=s1.pack(cmd.controlword, cmd.mode)), sender)
            if cmd.ip is not None and cob2:
                position, velocity = cmd.ip
                send(message(arbitration_id=cob2, is_extended_id=False,
                             data=s2.pack(velocity, position)), sender)
            if cmd.csp is not None and cob3:
                send(message(arbitration_id=cob3, is_extended_id=False,
                             data=s3.pack(cmd.csp)), sender)
        counter = self.sync_counter + 1 if self.sync_counter < SYNC_COUNTER_MAX else 1
        self.sync_counter = counter
        self.cycles += 1
        send(message(arbitration_id=SYNC_COB_ID, is_extended_id=False,
                     data=bytes((counter,))), sender)

    # ================================================================== drive frames

    def _on_tpdo1(self, axis: int, msg: can.Message) -> None:
        layout = self._layouts[axis - 1]
        if layout is None or 1 not in layout.tpdo:
            return
        codec = layout.tpdo[1][1]
        data = msg.data
        if len(data) < codec.size:
            return
        image = self.images[axis - 1]
        image.statusword, image.position, image.mode_display = codec.unpack_from(data)
        image.tpdos += 1

    def _on_tpdo2(self, axis: int, msg: can.Message) -> None:
        layout = self._layouts[axis - 1]
        if layout is None or 2 not in layout.tpdo:
            return
        codec = layout.tpdo[2][1]
        data = msg.data
        if len(data) < codec.size:
            return
        image = self.images[axis - 1]
        image.velocity, image.following_error = codec.unpack_from(data)

    def _on_emcy(self, axis: int, msg: can.Message) -> None:
        data = bytes(msg.data)
        if len(data) < 3 or msg.is_remote_frame:
            return
        code = data[0] | data[1] << 8
        self.listener.drive_emcy(axis, code, data[2], data[3] if len(data) > 3 else 0)

    def _on_heartbeat(self, axis: int, msg: can.Message) -> None:
        if len(msg.data) != 1 or msg.is_remote_frame:
            return
        state = msg.data[0] & 0x7F
        node_id = self.drive_ids[axis - 1]
        self.images[axis - 1].nmt_state = state
        if state == 0:  # boot-up
            event = self._bootups.get(node_id)
            if event is not None:
                event.set()  # a boot task is (or will be) waiting for it
                return
            link = self.links[axis - 1]
            if link in (AxisLink.OPERATIONAL, AxisLink.HEARTBEAT_LOST):
                self._note(f"axis {axis}: drive {node_id} booted while running")
                self._set_link(axis, AxisLink.DRIVE_RESET)
                self._reconfigure(axis)
            elif link in (AxisLink.NO_BOOTUP, AxisLink.CONFIG_FAILED):
                self._note(f"axis {axis}: drive {node_id} booted late")
                self._reconfigure(axis)
            return
        self._consumer.on_heartbeat(node_id)

    def _reconfigure(self, axis: int) -> None:
        """Configure one drive again (it lost its configuration, or never had one)."""
        node_id = self.drive_ids[axis - 1]
        self._tx[axis - 1] = None
        event = threading.Event()
        event.set()  # its boot-up is the frame that brought us here
        self._bootups[node_id] = event
        self._run_task(dataclasses.replace(
            self._plan, drives=(self.listener.drive_config(axis),), writes=(), configure=True
        ))

    def _drive_lost(self, node_id: int) -> None:
        axis = self._axis_of.get(node_id)
        if axis is None or self.links[axis - 1] is not AxisLink.OPERATIONAL:
            return
        self._note(f"axis {axis}: heartbeat of drive {node_id} lost")
        self._set_link(axis, AxisLink.HEARTBEAT_LOST)

    def _drive_restored(self, node_id: int) -> None:
        axis = self._axis_of.get(node_id)
        if axis is not None and self.links[axis - 1] is AxisLink.HEARTBEAT_LOST:
            self._set_link(axis, AxisLink.OPERATIONAL)

    # ================================================================== worker tasks

    def _run_task(
        self, plan: BootPlan, events: dict[int, threading.Event] | None = None
    ) -> None:
        """Start ``plan`` in a worker, or queue it behind the running one (loop thread).

        ``events`` are the boot-up events the task waits for, taken now (default: those
        of its drives in ``_bootups``).
        """
        if events is None:
            events = {d.node_id: self._bootups[d.node_id] for d in plan.drives
                      if d.node_id in self._bootups}
        if self._worker is not None:
            self._queue.append((plan, events))
            return
        self._task_nodes = tuple(events)
        gen = self._generation
        cancel = threading.Event()
        reports = _Reports(self._task_link, self._task_configured, self._note,
                           self._task_done)
        self._sdo_watch = SdoWatch(self.hub, self.clock, plan.sdo_timeout_s, self.sender)
        expired = self._sdo_watch.watch(
            [d.node_id for d in plan.drives] + [w[0] for w in plan.writes])
        task = _Worker(plan, events, expired, cancel, functools.partial(self._post, gen),
                       reports, self._open_bus, self._drive_eds, self.name)
        worker = threading.Thread(target=task.run, name=f"{self.name}-boot", daemon=True)
        self._cancel, self._worker = cancel, worker
        self._last_thread = worker
        worker.start()

    def _post(self, gen: int, fn: Callable[..., None], *args: object) -> None:
        """Worker → loop thread; the call is dropped if the task was cancelled meanwhile."""

        def run() -> None:
            if gen == self._generation:
                fn(*args)

        self.loop.call_soon(run)

    # -- called through _post (loop thread) ----------------------------------------------

    def _task_link(self, axis: int, link: AxisLink, detail: bytes, note: str) -> None:
        if note:
            self._note(note)
        self._set_link(axis, link, detail)

    def _task_configured(self, axis: int, layout: _Layout) -> None:
        """A drive is configured: start it, arm its watch, let the cycle use it."""
        node_id = self.drive_ids[axis - 1]
        self._layouts[axis - 1] = layout
        r1, r2, r3 = (layout.rpdo.get(n, (0, struct.Struct("<"))) for n in (1, 2, 3))
        self._nmt(NMT_START, node_id)
        if self._watch_ms:
            self._consumer.on_heartbeat(node_id)  # configuration = first sign of life
        self._tx[axis - 1] = (r1[0], r1[1], r2[0], r2[1], r3[0], r3[1])
        self._set_link(axis, AxisLink.OPERATIONAL)

    def _task_done(self) -> None:
        self._worker = None
        self._cancel = None
        self._close_sdo_watch()
        for node_id in self._task_nodes:  # from now on their boot-up is news (a reset)
            self._bootups.pop(node_id, None)
        self._task_nodes = ()
        if self.state is BusState.BOOTING:
            self._set_state(BusState.RUNNING)
        if self._queue:
            self._run_task(*self._queue.pop(0))

    # ================================================================== helpers

    def _close_sdo_watch(self) -> None:
        if self._sdo_watch is not None:
            self._sdo_watch.close()
            self._sdo_watch = None

    def _set_link(self, axis: int, link: AxisLink, detail: bytes = b"") -> None:
        if self.links[axis - 1] is link:
            return
        self.links[axis - 1] = link
        if link not in (AxisLink.OPERATIONAL, AxisLink.HEARTBEAT_LOST):
            # A silent drive may still hear: commands go on while only its heartbeat is
            # missing; a drive that is not (or no longer) configured gets nothing.
            self._tx[axis - 1] = None
        self.listener.link_changed(axis, link, detail)

    def _set_state(self, state: BusState) -> None:
        self.state = state
        self.listener.bus_state_changed(state)

    def _note(self, text: str) -> None:
        self.boot_log.append(text)
        log.info("%s: %s", self.name, text)

    def _nmt(self, command: int, node_id: int) -> None:
        self._send(self._message(arbitration_id=0x000, is_extended_id=False,
                                 data=bytes((command, node_id))), self.sender)

    def _beat(self) -> None:
        self._send(self._message(arbitration_id=HEARTBEAT_BASE + self._plan.master_id,
                                 is_extended_id=False, data=bytes((self._beat_state(),))),
                   self.sender)


# ====================================================================== the worker


@dataclass(frozen=True, slots=True)
class _Reports:
    """Loop-thread methods the worker reports to, each wrapped by ``post`` (generation)."""

    link: Callable[[int, AxisLink, bytes, str], None]
    configured: Callable[[int, _Layout], None]
    note: Callable[[str], None]
    done: Callable[[], None]


class _CancelledError(Exception):
    """The task was cancelled (Maestro reset or powered off): stop between SDO steps."""


class _Worker:
    """One task in the worker thread. It owns its canopen Network and RemoteNodes and
    nothing else; its only ways out are ``post(report, *args)`` (loop.call_soon)."""

    def __init__(
        self,
        plan: BootPlan,
        bootups: dict[int, threading.Event],
        expired: dict[int, threading.Event],
        cancel: threading.Event,
        post: Callable[..., None],
        reports: _Reports,
        open_bus: Callable[[], can.BusABC],
        drive_eds: str,
        name: str,
    ) -> None:
        self.plan = plan
        self.bootups = bootups
        self.expired = expired
        self.cancel = cancel
        self.post = post
        self.reports = reports
        self.open_bus = open_bus
        self.drive_eds = drive_eds
        self.name = name

    def run(self) -> None:
        """Thread body: boot-ups, configuration, forwarded writes; then ``done``."""
        network: canopen.Network | None = None
        try:
            network = canopen.Network(self.open_bus())
            network.NOTIFIER_CYCLE = 0.05  # a quick disconnect at the end of the task
            network.connect()
            if self.plan.configure:
                self._boot(network)
            self._forward(network)
        except _CancelledError:
            pass
        except Exception as exc:  # the bus could not be opened, or broke under the task
            log.exception("%s: boot task failed", self.name)
            for drive in self.plan.drives:
                self.post(self.reports.link, drive.axis, AxisLink.CONFIG_FAILED, bytes(3),
                          f"axis {drive.axis}: boot task failed: {exc}")
        finally:
            if network is not None:
                try:
                    network.disconnect()
                except Exception:  # the bus may already be gone at shutdown
                    log.debug("%s: disconnect failed", self.name, exc_info=True)
            self.post(self.reports.done)

    def _check(self) -> None:
        if self.cancel.is_set():
            raise _CancelledError

    def _boot(self, network: canopen.Network) -> None:
        plan, post, reports = self.plan, self.post, self.reports
        deadline = time.monotonic() + plan.bootup_timeout_s  # wall clock: configuration
        booted: list[DriveConfig] = []
        for drive in plan.drives:
            event = self.bootups.get(drive.node_id)
            ok = event is not None and event.wait(max(0.0, deadline - time.monotonic()))
            self._check()
            if ok:
                booted.append(drive)
            else:
                post(reports.link, drive.axis, AxisLink.NO_BOOTUP, bytes(3),
                     f"axis {drive.axis}: no boot-up from drive {drive.node_id} within "
                     f"{plan.bootup_timeout_s:.1f} s")
        for drive in booted:
            post(reports.link, drive.axis, AxisLink.CONFIGURING, b"", "")
            try:
                layout = self._configure(network, drive)
            except _ConfigError as exc:
                detail = bytes((exc.index & 0xFF, exc.index >> 8, exc.sub))
                post(reports.link, drive.axis, AxisLink.CONFIG_FAILED, detail,
                     f"axis {drive.axis}: configuring drive {drive.node_id} failed at {exc}")
                continue
            post(reports.configured, drive.axis, layout)

    def _node(self, network: canopen.Network, node_id: int) -> canopen.RemoteNode:
        node = canopen.RemoteNode(node_id, _drive_od(self.drive_eds, node_id))
        network.add_node(node)
        wait_in_bench_time(node, self.expired[node_id], self.cancel, self.plan.sdo_wall_cap_s)
        return node

    def _configure(self, network: canopen.Network, drive: DriveConfig) -> _Layout:
        """All SDO traffic for one drive; raises _ConfigError naming the failing object."""
        plan = self.plan
        node = self._node(network, drive.node_id)
        try:
            watch = (plan.master_id << 16) | plan.drive_watch_ms if plan.drive_watch_ms else 0
            writes: list[tuple[int, int, int]] = [
                (0x1017, 0, plan.drive_heartbeat_ms),
                (0x1016, 1, watch),
                (0x6060, 0, drive.mode),
                (0x60C0, 0, drive.ip_sub_mode),
            ]
            if plan.ip_period is not None:
                writes += [(0x60C2, 1, plan.ip_period[0]), (0x60C2, 2, plan.ip_period[1])]
            for index, sub, value in writes:
                self._check()
                _download(node, index, sub, value)
            layout = _Layout()
            for maps, table, bases, into in (
                (node.rpdo.map, DRIVE_RPDOS, _RPDO_BASES, layout.rpdo),
                (node.tpdo.map, DRIVE_TPDOS, _TPDO_BASES, layout.tpdo),
            ):
                for number, entries in table.items():
                    self._check()
                    pdo = maps[number]
                    comm = pdo.com_record.od.index
                    _step(comm, 1, pdo.read)
                    pdo.clear()
                    for index, sub in entries:
                        pdo.add_variable(index, sub)
                    pdo.cob_id = bases[number - 1] + drive.node_id
                    pdo.trans_type = 1
                    pdo.enabled = bool(entries)
                    _step(comm, 0, pdo.save)
                    if entries:
                        codes = "".join(_STRUCT_CODES[int(v.od.data_type)] for v in pdo.map)
                        into[number] = (pdo.cob_id, struct.Struct("<" + codes))
            return layout
        finally:
            del network[drive.node_id]

    def _forward(self, network: canopen.Network) -> None:
        """The plan's extra SDO downloads (forwarded host writes); failures are noted."""
        for node_id, index, sub, value in self.plan.writes:
            self._check()
            node = self._node(network, node_id)
            try:
                _download(node, index, sub, value)
            except _ConfigError as exc:
                self.post(self.reports.note, f"forwarding to drive {node_id} failed at {exc}")
            finally:
                del network[node_id]


def _download(node: canopen.RemoteNode, index: int, sub: int, value: int) -> None:
    obj = node.object_dictionary[index]
    var = node.sdo[index] if isinstance(obj, canopen.objectdictionary.ODVariable) \
        else node.sdo[index][sub]

    def write() -> None:
        var.raw = value

    _step(index, sub, write)


def _step(index: int, sub: int, action: Callable[[], None]) -> None:
    try:
        action()
    except canopen.SdoAbortedError as exc:
        raise _ConfigError(index, sub, f"SDO abort 0x{exc.code:08X}") from None
    except (canopen.SdoCommunicationError, KeyError, ValueError) as exc:
        raise _ConfigError(index, sub, str(exc) or type(exc).__name__) from None
