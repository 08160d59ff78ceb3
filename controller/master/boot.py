"""Boot of the host bus: reset, recognise, configure, start, enable (SPEC §5, DESIGN.md).

The controller is the NMT master of the host bus. `Master.boot` runs the whole sequence
once, before the first control cycle, and refuses a bus that is not the one the
configuration describes with a `BootError` naming the node (or the joint) by its
configured name, so a wrong cable or a dead sensor is found before anything moves:

1. NMT reset communication (all nodes) and wait for every configured node's boot-up frame
   (0x700+id, 0x00) within `timeouts.boot`;
2. 0x1018:1/:2 against the configured vendor id and product code;
3. heartbeat producer 0x1017 on every node, heartbeat consumer 0x1016:1 watching this
   controller's heartbeat (which `HeartbeatProducer` starts sending before the nodes are
   told to watch it), 0x1006 of the SYNC producer against `sync.period`, the PDO mappings
   the run loop relies on (read back and rewritten only when they differ; the TPDOs of an
   F/T sensor other than the control sensor are switched off), 0x6060+off = 7
   (interpolated position) on every configured axis;
4. NMT start of every node, then each axis through shutdown → switch on → enable
   operation (controlword 0x06, 0x07, 0x0F by SDO), each step checked on the statusword
   against SPEC's CiA 402 table.

Wall clock: only for time-outs of this configuration phase and for the heartbeat the
controller produces; control time comes from SYNC frames (controller/master/watch.py).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import canopen

from controller.config import AxisMapping, ControllerConfig, NodeConfig
from controller.master.bus_guard import GuardedBus

MASTER_NODE_ID = 0x7F  # the controller's own node id: its heartbeat is 0x77F
NOTIFIER_CYCLE_S = 0.1  # s: canopen notifier read time-out (its stop waits up to this)
NMT_START = 0x01
NMT_RESET_COMMUNICATION = 0x82
HEARTBEAT_BASE = 0x700
SYNC_COB_ID = 0x080
BOOTUP = 0x00
HB_OPERATIONAL = 0x05
HB_PRE_OPERATIONAL = 0x7F
IP_MODE = 7
AXIS_STRIDE = 0x800
DRIVE_BUS_RUNNING = 2  # Maestro 0x2002:2
STATE_POLL_S = 0.01
SDO_RETRIES = 3

# CiA 402 power states (SPEC §5): name → (mask, value)
SWITCH_ON_DISABLED = (0x4F, 0x40)
READY_TO_SWITCH_ON = (0x6F, 0x21)
SWITCHED_ON = (0x6F, 0x23)
OPERATION_ENABLED = (0x6F, 0x27)
FAULT = (0x4F, 0x08)
FAULT_REACTION = (0x4F, 0x0F)
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_FAULT_RESET = 0x80

# The PDO layout the run loop decodes: (pdo number, [(index, sub), ...]) per node kind,
# indices relative to axis 1 for the Maestro (PDO n = axis n, off = (n−1)·0x800).
MAESTRO_TPDO = ((0x6041, 0), (0x6064, 0), (0x6061, 0))
MAESTRO_RPDO = ((0x6040, 0), (0x60C1, 1))
FT_TPDOS = {
    1: ((0x6000, 1), (0x6000, 2)),
    2: ((0x6000, 3), (0x6000, 4)),
    3: ((0x6000, 5), (0x6000, 6)),
    4: ((0x6010, 0), (0x6020, 0)),
}
SYNC_EVERY = 1  # transmission type 1: every SYNC


class BootError(RuntimeError):
    """The bus is not what the configuration says; the message names the node or joint."""


def _where(node: NodeConfig) -> str:
    return f"{node.name} (node {node.node_id})"


def _axis_where(axis: AxisMapping, node: NodeConfig) -> str:
    return f"joint {axis.joint} ({node.name} axis {axis.axis}, node {node.node_id})"


def _state_name(mask_value: tuple[int, int]) -> str:
    names = {
        SWITCH_ON_DISABLED: "switch on disabled",
        READY_TO_SWITCH_ON: "ready to switch on",
        SWITCHED_ON: "switched on",
        OPERATION_ENABLED: "operation enabled",
        FAULT: "fault",
        FAULT_REACTION: "fault reaction active",
    }
    return names[mask_value]


def _in_state(statusword: int, mask_value: tuple[int, int]) -> bool:
    mask, value = mask_value
    return statusword & mask == value


class HeartbeatProducer:
    """The controller's own heartbeat (0x700 + MASTER_NODE_ID), the one periodic frame it sends.

    Its period is SYNC time: `on_sync` beats every `sync_every`-th SYNC, so the nodes'
    consumers (0x1016, which count bench time) see the configured period whether the bench
    runs in real time or in lockstep many times faster. Before the first SYNC, or when no
    SYNC-driven beat came for a heartbeat period of wall clock, a thread beats on the wall
    clock instead: a real bus whose SYNC stops still needs the heartbeat, or the nodes
    would report the master lost before the controller reports the SYNC lost. (A lockstep
    bench that stalls that long gets such a beat too; tests/scenarios/test_determinism.py
    says what that does to a record.) Not python-can's send_periodic (DESIGN.md:
    python-can-remote drops a node whose periodic task changes). `state` is the NMT state
    byte it reports.
    """

    def __init__(
        self,
        send: Callable[[int, bytes], None],
        period: float,
        node_id: int = MASTER_NODE_ID,
        *,
        sync_every: int | None = None,
    ) -> None:
        self._send = send
        self.period = period
        self.sync_every = sync_every
        self.cob_id = HEARTBEAT_BASE + node_id
        self.state = HB_PRE_OPERATIONAL
        self._syncs = 0
        self._last_beat = -math.inf
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def beat(self) -> None:
        """Send one heartbeat now."""
        self._last_beat = time.monotonic()
        with contextlib.suppress(can.CanError):  # a full or closing bus: beat again later
            self._send(self.cob_id, bytes([self.state]))

    def on_sync(self) -> None:
        """A SYNC was seen (notifier thread): beat when `sync_every` SYNCs have passed."""
        if self.sync_every is None or self._stop.is_set():
            return
        self._syncs += 1
        if self._syncs % self.sync_every == 0:
            self.beat()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="controller-heartbeat",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.is_set():
            # The wall-clock fallback (class docstring): a period without any beat.
            idle = time.monotonic() - self._last_beat
            if idle >= self.period:
                self.beat()
                idle = 0.0
            self._stop.wait(self.period - idle)


@dataclass
class _Bootups:
    """Boot-up frames seen since the reset, per node id (set from the notifier thread)."""

    events: dict[int, threading.Event]

    def on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        event = self.events.get(can_id - HEARTBEAT_BASE)
        if event is not None and len(data) >= 1 and data[0] == BOOTUP:
            event.set()


class Master:
    """The controller's canopen Network on the configured bus, and the boot sequence.

    `bus` overrides the configuration's bus settings (python-can keyword arguments:
    interface, channel, bitrate), e.g. for a test's virtual channel.
    """

    def __init__(
        self,
        config: ControllerConfig,
        *,
        bus: dict[str, Any] | None = None,
        sdo_timeout: float = 1.0,
    ) -> None:
        self.config = config
        self.network = canopen.Network()
        # The notifier's read time-out bounds how long stopping it takes (the run loop
        # reads the bus itself in the cyclic phase: master/bus_pump.py).
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        self._bus_kwargs = bus if bus is not None else self._config_bus(config)
        self.sdo_timeout = sdo_timeout
        self.nodes: dict[str, canopen.RemoteNode] = {}
        self.heartbeat: HeartbeatProducer | None = None
        self.sync_period_us: int | None = None  # 0x1006 of the SYNC producer, after boot
        self.sync_count = 0  # SYNC frames seen since connect
        self._sync_seen = threading.Condition()
        self.booted = False

    @staticmethod
    def _config_bus(config: ControllerConfig) -> dict[str, Any]:
        kwargs: dict[str, Any] = {}
        if config.bus.interface is not None:
            kwargs["interface"] = config.bus.interface
        if config.bus.channel is not None:
            kwargs["channel"] = config.bus.channel
        if config.bus.bitrate is not None:
            kwargs["bitrate"] = config.bus.bitrate
        return kwargs

    # -- connection ---------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the bus (guarded: master/bus_guard.py), load every node's EDS, start the
        controller's heartbeat."""
        self.network.bus = GuardedBus(can.Bus(**self._bus_kwargs))
        self.network.connect()
        for node in self.config.nodes:
            remote = canopen.RemoteNode(node.node_id, str(node.eds))
            remote.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
            self.network.add_node(remote)
            self.nodes[node.name] = remote
        period = self.config.timeouts.heartbeat_period
        self.heartbeat = HeartbeatProducer(
            self.network.send_message,
            period,
            sync_every=max(1, round(period / self.config.period)),
        )
        self.network.subscribe(SYNC_COB_ID, self._on_sync)
        self.heartbeat.start()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._sync_seen:
            self.sync_count += 1
            self._sync_seen.notify_all()
        if self.heartbeat is not None:
            self.heartbeat.on_sync()

    def wait_sync(self, timeout: float) -> bool:
        """Wait for the next SYNC (True) or `timeout` s of wall clock: boot-time polls of a
        state that only a SYNC advances (the Maestros forward controlwords at SYNC) poll
        once per SYNC, so a lockstep bench sees the controller idle between SYNCs."""
        with self._sync_seen:
            seen = self.sync_count
            return self._sync_seen.wait_for(lambda: self.sync_count > seen, timeout)

    @property
    def bus_lost(self) -> str | None:
        """How the bus was lost (master/bus_guard.py), or None while it delivers frames."""
        bus = self.network.bus
        return bus.lost if isinstance(bus, GuardedBus) else None

    def close(self) -> None:
        """Heartbeat stopped, bus shut down; never raises (a lost bus closes too)."""
        with contextlib.suppress(KeyError, ValueError):  # never subscribed: never connected
            self.network.unsubscribe(SYNC_COB_ID, self._on_sync)
        if self.heartbeat is not None:
            self.heartbeat.stop()
            self.heartbeat = None
        if self.network.bus is not None:
            self.network.disconnect()

    def __enter__(self) -> Master:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the sequence -------------------------------------------------------------------------

    def boot(self) -> None:
        """The whole boot (module docstring); raises BootError naming what is wrong."""
        if not self.nodes:
            self.connect()
        self.reset_and_wait()
        for node in self.config.nodes:
            self.check_identity(node)
        for node in self.config.nodes:
            self.configure(node)
        self.check_sync_period()
        self.start_all()
        for node in self.config.nodes_of_kind("maestro"):
            self.wait_drive_bus(node)
        for axis in self.config.axes:
            self.enable_axis(axis)
        self.booted = True

    def reconfigure(self, name: str) -> None:
        """One node again after it rebooted mid-run (watch.RebootEvent): the reaction
        "re-configure" — identity, configuration, NMT start, its axes enabled again."""
        node = self.config.node(name)
        self.check_identity(node)
        self.configure(node)
        if node.name == self.config.sync.producer:
            self.check_sync_period()
        self.nodes[node.name].nmt.send_command(NMT_START)
        if node.kind == "maestro":
            self.wait_drive_bus(node)
            for axis in self.config.joints_of(node.name):
                self.enable_axis(axis)

    def reset_and_wait(self) -> None:
        """NMT reset communication to all; every configured node must send its boot-up."""
        bootups = _Bootups({n.node_id: threading.Event() for n in self.config.nodes})
        cob_ids = [HEARTBEAT_BASE + n.node_id for n in self.config.nodes]
        for cob_id in cob_ids:
            self.network.subscribe(cob_id, bootups.on_heartbeat)
        try:
            self.network.send_message(0x000, bytes([NMT_RESET_COMMUNICATION, 0]))
            timeout = self.config.timeouts.boot
            deadline = time.monotonic() + timeout
            for node in self.config.nodes:
                bootups.events[node.node_id].wait(max(0.0, deadline - time.monotonic()))
            missing = [n for n in self.config.nodes if not bootups.events[n.node_id].is_set()]
            if missing:
                names = ", ".join(_where(n) for n in missing)
                raise BootError(f"{names}: no boot-up within {timeout:g} s")
        finally:
            for cob_id in cob_ids:
                self.network.unsubscribe(cob_id, bootups.on_heartbeat)

    def check_identity(self, node: NodeConfig) -> None:
        """0x1018:1 vendor id and :2 product code must be the configured ones."""
        for sub, what, expected in (
            (1, "vendor id", node.vendor_id),
            (2, "product code", node.product_code),
        ):
            actual = self._read(node, 0x1018, sub, what)
            if actual != expected:
                raise BootError(
                    f"{_where(node)}: {what} 0x{actual:08X} expected 0x{expected:08X}"
                )

    def configure(self, node: NodeConfig) -> None:
        """Heartbeats both ways, the PDO layout, and IP mode on the node's axes."""
        timeouts = self.config.timeouts
        self._write(node, 0x1017, 0, round(timeouts.heartbeat_period * 1000), "heartbeat")
        consumer = (MASTER_NODE_ID << 16) | round(timeouts.heartbeat * 1000)
        self._write(node, 0x1016, 1, consumer, "heartbeat consumer")
        if node.kind == "maestro":
            for axis in self.config.joints_of(node.name):
                off = axis.object_offset
                self._ensure_pdo(node, "tpdo", axis.axis,
                                 [(i + off, s) for i, s in MAESTRO_TPDO])
                self._ensure_pdo(node, "rpdo", axis.axis,
                                 [(i + off, s) for i, s in MAESTRO_RPDO])
                self._write(node, 0x6060 + off, 0, IP_MODE, f"axis {axis.axis} mode")
        elif node.kind == "ft_sensor" and node.name == self.config.ft.sensor:
            for number, entries in FT_TPDOS.items():
                self._ensure_pdo(node, "tpdo", number, list(entries))
        elif node.kind == "ft_sensor":
            # Watched (heartbeat, EMCY) but not read: its samples would only load the bus.
            for number in FT_TPDOS:
                self._disable_pdo(node, "tpdo", number)

    def check_sync_period(self) -> int:
        """0x1006 of the SYNC producer = sync.period (µs); 0 (unset) is written. Returns µs."""
        producer = self.config.node(self.config.sync.producer)
        expected = round(self.config.period * 1e6)
        period = self._read(producer, 0x1006, 0, "SYNC period 0x1006")
        if period == 0:
            self._write(producer, 0x1006, 0, expected, "SYNC period 0x1006")
            period = expected
        if period != expected:
            raise BootError(
                f"{_where(producer)}: SYNC period 0x1006 = {period} µs, expected {expected} µs"
                f" (sync.period)"
            )
        self.sync_period_us = period
        return period

    def start_all(self) -> None:
        """NMT start every node; the controller's own heartbeat now says operational."""
        for node in self.config.nodes:
            self.nodes[node.name].nmt.send_command(NMT_START)
        if self.heartbeat is not None:
            self.heartbeat.state = HB_OPERATIONAL

    def wait_drive_bus(self, node: NodeConfig) -> None:
        """A Maestro can enable an axis only once its drive bus runs (0x2002:2 = 2)."""
        timeout = self.config.timeouts.boot
        deadline = time.monotonic() + timeout
        state = -1
        while time.monotonic() < deadline:
            state = self._read(node, 0x2002, 2, "drive-bus state 0x2002:2")
            if state == DRIVE_BUS_RUNNING:
                return
            self.wait_sync(STATE_POLL_S * 5)
        raise BootError(
            f"{_where(node)}: drive bus not running within {timeout:g} s (0x2002:2 = {state})"
        )

    def enable_axis(self, axis: AxisMapping) -> None:
        """Shutdown → switch on → enable operation, each step seen on the statusword."""
        node = self.config.node(axis.node)
        where = _axis_where(axis, node)
        off = axis.object_offset
        statusword = self._statusword(node, off, where)
        if _in_state(statusword, FAULT_REACTION):  # still reacting: wait for FAULT first
            self._expect(node, off, where, FAULT, "its fault reaction")
            statusword = self._statusword(node, off, where)
        if _in_state(statusword, FAULT):
            self._fault_reset(node, off, where)
        for command, state in (
            (CW_SHUTDOWN, READY_TO_SWITCH_ON),
            (CW_SWITCH_ON, SWITCHED_ON),
            (CW_ENABLE_OPERATION, OPERATION_ENABLED),
        ):
            self._write(node, 0x6040 + off, 0, command, f"{where} controlword")
            self._expect(node, off, where, state, f"controlword 0x{command:02X}")

    def _fault_reset(self, node: NodeConfig, off: int, where: str) -> None:
        """Reset edges (bit 7) until the axis leaves FAULT: the Maestro accepts a reset
        only once the axis's drive is operational again, which may take a moment."""
        timeout = self.config.timeouts.boot
        deadline = time.monotonic() + timeout
        statusword = self._statusword(node, off, where)
        while _in_state(statusword, FAULT):
            if time.monotonic() >= deadline:
                raise BootError(
                    f"{where}: statusword 0x{statusword:04X} still shows fault "
                    f"{timeout:g} s after fault reset{self._link_detail(node, off)}"
                )
            self._write(node, 0x6040 + off, 0, 0, f"{where} controlword")
            self._write(node, 0x6040 + off, 0, CW_FAULT_RESET, f"{where} controlword")
            self.wait_sync(STATE_POLL_S * 5)
            statusword = self._statusword(node, off, where)

    def _link_detail(self, node: NodeConfig, off: int) -> str:
        """What the Maestro knows of the axis's drive (0x2003:k link state, 0x2005:k last
        drive EMCY), for the operator; empty when it cannot be read."""
        axis = off // AXIS_STRIDE + 1
        try:
            link = self._read(node, 0x2003, axis, "link state")
            emcy = self._read(node, 0x2005, axis, "last drive EMCY")
        except BootError:
            return ""
        return f" (link state 0x2003:{axis} = {link}, last drive EMCY 0x{emcy & 0xFFFF:04X})"

    def read_value(self, name: str, index: int, sub: int, what: str) -> int:
        """One SDO upload as an unsigned integer; a refusal or silence is a BootError."""
        return self._read(self.config.node(name), index, sub, what)

    def pdo_cob_id(self, name: str, kind: str, number: int) -> int:
        """The COB-ID of a node's TPDO or RPDO `number` as configured by the boot."""
        remote = self.nodes[name]
        maps = remote.tpdo if kind == "tpdo" else remote.rpdo
        return int(maps[number].cob_id) & 0x7FF

    # -- helpers ------------------------------------------------------------------------------

    def _statusword(self, node: NodeConfig, off: int, where: str) -> int:
        return self._read(node, 0x6041 + off, 0, f"{where} statusword")

    def _expect(
        self, node: NodeConfig, off: int, where: str, state: tuple[int, int], after: str
    ) -> None:
        timeout = self.config.timeouts.boot
        deadline = time.monotonic() + timeout
        while True:
            statusword = self._statusword(node, off, where)
            if _in_state(statusword, state):
                return
            if time.monotonic() >= deadline:
                raise BootError(
                    f"{where}: statusword 0x{statusword:04X} did not reach "
                    f"{_state_name(state)} within {timeout:g} s after {after}"
                    f"{self._link_detail(node, off)}"
                )
            self.wait_sync(STATE_POLL_S * 5)

    @staticmethod
    def _retry(action: Callable[[], None]) -> None:
        """An SDO exchange lost to a busy bus is repeated; an abort is an answer."""
        for attempt in range(SDO_RETRIES):
            try:
                action()
                return
            except canopen.SdoCommunicationError:
                if attempt == SDO_RETRIES - 1:
                    raise

    def _read(self, node: NodeConfig, index: int, sub: int, what: str) -> int:
        remote = self.nodes[node.name]
        last: Exception | None = None
        for _ in range(SDO_RETRIES):
            try:
                data = remote.sdo.upload(index, sub)
                return int.from_bytes(data, "little")
            except canopen.SdoAbortedError as exc:
                raise BootError(
                    f"{_where(node)}: {what} (0x{index:04X}:{sub}) refused: {exc}"
                ) from exc
            except canopen.SdoCommunicationError as exc:
                last = exc
        raise BootError(
            f"{_where(node)}: no answer reading {what} (0x{index:04X}:{sub}): {last}"
        ) from last

    def _write(self, node: NodeConfig, index: int, sub: int, value: int, what: str) -> None:
        remote = self.nodes[node.name]
        try:
            var = remote.sdo[index] if sub == 0 and not _has_subs(remote, index) else (
                remote.sdo[index][sub]
            )
            self._retry(lambda: setattr(var, "raw", value))
        except canopen.SdoAbortedError as exc:
            raise BootError(
                f"{_where(node)}: writing {what} (0x{index:04X}:{sub} = {value}) refused: {exc}"
            ) from exc
        except canopen.SdoCommunicationError as exc:
            raise BootError(
                f"{_where(node)}: no answer writing {what} (0x{index:04X}:{sub}): {exc}"
            ) from exc
        except KeyError as exc:
            raise BootError(
                f"{_where(node)}: {what}: 0x{index:04X}:{sub} is not in {node.eds.name}"
            ) from exc

    def _disable_pdo(self, node: NodeConfig, kind: str, number: int) -> None:
        """Mark PDO `number` invalid (COB-ID bit 31) unless it already is."""
        remote = self.nodes[node.name]
        pdo = (remote.tpdo if kind == "tpdo" else remote.rpdo)[number]
        try:
            self._retry(lambda: pdo.read(from_od=False))
            if pdo.enabled:
                pdo.enabled = False
                pdo.save()
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise BootError(f"{_where(node)}: disabling {kind.upper()}{number}: {exc}") from exc

    def _ensure_pdo(
        self, node: NodeConfig, kind: str, number: int, entries: list[tuple[int, int]]
    ) -> None:
        """Read PDO `number`'s mapping back; rewrite it only if it is not `entries`."""
        remote = self.nodes[node.name]
        maps = remote.tpdo if kind == "tpdo" else remote.rpdo
        pdo = maps[number]
        try:
            self._retry(lambda: pdo.read(from_od=False))
            if _mapping_of(pdo) == entries and pdo.enabled and pdo.trans_type == SYNC_EVERY:
                return
            pdo.clear()
            for index, sub in entries:
                pdo.add_variable(index, sub)
            pdo.trans_type = SYNC_EVERY
            pdo.enabled = True
            pdo.save()
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise BootError(f"{_where(node)}: {kind.upper()}{number} mapping: {exc}") from exc


def _has_subs(remote: canopen.RemoteNode, index: int) -> bool:
    return not isinstance(remote.object_dictionary[index], canopen.objectdictionary.ODVariable)


def _mapping_of(pdo: Any) -> list[tuple[int, int]]:
    return [(var.index, var.subindex) for var in pdo]

