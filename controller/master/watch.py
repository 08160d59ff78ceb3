"""What the controller watches on the host bus while it runs: SYNC, heartbeats, EMCY, reboots.

`BusWatch` subscribes to raw frames on the controller's canopen Network (callbacks run in
canopen's notifier thread; every reader takes a snapshot under one lock) and gives the run
loop, once per cycle, the facts the safety supervisor needs (controller/control/safety.py):

* SYNC: the cycle number, counted from SYNC frames (with a counter the increments modulo
  0x1019's overflow, else one per frame), and the control time = cycle × period: the only
  time the controller uses for control (DESIGN.md);
* the age of each node's last heartbeat in control time (SYNC cycles since it × period):
  a bench in lockstep runs many times faster than the wall clock, and a heartbeat period
  is bench time, so only SYNC time measures it right; without SYNC the age stops growing
  and the SYNC-loss watchdog takes over;
* the age of the last SYNC on the wall clock (time.monotonic): the one wall-clock use
  besides boot time-outs (DESIGN.md: a lost SYNC cannot be seen in SYNC time);
* `wait_sync`: the run loop blocks on the next SYNC here;
* EMCY frames decoded into `EmcyRecord`s (SPEC §5 layout: code, error register, bytes 3–7),
  drained by the run loop each cycle;
* a node reboot while running: a boot-up frame (0x700+id, 0x00) after boot. The node is
  back in pre-operational with its defaults, so its PDOs are gone: that is recorded as a
  `RebootEvent` and handed to `on_reboot` (the run loop decides: `Master.reconfigure`, or
  abort). The configuration has no key for that reaction yet; the default, with no
  callback, is only to record it (`reboots`), which the run loop should treat as an abort.
  `on_reboot` runs in the notifier thread: it must not do SDO work there (SDO answers
  arrive through the same thread) but hand the event to another thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import canopen

from controller.config import ControllerConfig
from controller.control.safety import EmcyRecord
from controller.master.bus_pump import BusPump, wait_until

SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
HEARTBEAT_BASE = 0x700
BOOTUP = 0x00
COUNTER_WRAP = 256  # a SYNC counter frame's byte; the real wrap is the producer's 0x1019


@dataclass(frozen=True)
class RebootEvent:
    """A node sent a boot-up after the controller's boot: it lost its configuration."""

    node: int
    name: str
    cycle: int  # the SYNC cycle during which the boot-up was seen


class BusWatch:
    """Heartbeat, EMCY, reboot and SYNC consumer for every configured node (module docstring).

    `counter_overflow` is the SYNC producer's 0x1019 (0: SYNC without a counter); the
    boot reads it or leaves the default, since a counter frame is detected anyway.
    """

    def __init__(
        self,
        network: canopen.Network,
        config: ControllerConfig,
        *,
        counter_overflow: int = 0,
        on_reboot: Callable[[RebootEvent], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.network = network
        self.config = config
        self.period = config.period
        self.counter_overflow = counter_overflow
        self.on_reboot = on_reboot
        self._clock = clock
        self._lock = threading.Lock()
        self._sync_seen = threading.Condition(self._lock)
        self._names = {n.node_id: n.name for n in config.nodes}
        self._last_heartbeat: dict[int, int] = {}  # node id → SYNC cycle of its last beat
        self._nmt_state: dict[int, int] = {}
        self._emcy: list[EmcyRecord] = []
        self.reboots: list[RebootEvent] = []
        self._cycle = 0
        self._last_counter: int | None = None
        self._last_sync: float | None = None
        self._started: float | None = None
        self._start_cycle = 0
        self._subscriptions: list[tuple[int, Callable[[int, bytearray, float], None]]] = []
        # While set (the cyclic phase), waits read the bus themselves (master/bus_pump.py).
        self.pump: BusPump | None = None

    # -- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Subscribe; from now a boot-up frame counts as a reboot."""
        self._started = self._clock()
        self._start_cycle = self._cycle
        subs: list[tuple[int, Callable[[int, bytearray, float], None]]] = [
            (SYNC_COB_ID, self._on_sync)
        ]
        for node_id in self._names:
            subs.append((HEARTBEAT_BASE + node_id, self._on_heartbeat))
            subs.append((EMCY_BASE + node_id, self._on_emcy))
        for cob_id, callback in subs:
            self.network.subscribe(cob_id, callback)
        self._subscriptions = subs

    def stop(self) -> None:
        for cob_id, callback in self._subscriptions:
            self.network.unsubscribe(cob_id, callback)
        self._subscriptions = []

    # -- readers for the run loop ------------------------------------------------------------

    @property
    def cycle(self) -> int:
        """SYNC cycles seen since start (counter increments, or frames without a counter)."""
        with self._lock:
            return self._cycle

    @property
    def time(self) -> float:
        """Control time (s) = cycle × period: the controller's only clock for control."""
        return self.cycle * self.period

    def sync_age(self) -> float | None:
        """Wall-clock seconds since the last SYNC (since start when none came yet)."""
        with self._lock:
            last = self._last_sync if self._last_sync is not None else self._started
        return None if last is None else self._clock() - last

    def sync_lost(self) -> bool:
        age = self.sync_age()
        return age is not None and age > self.config.timeouts.sync_loss

    def wait_sync(self, after: int, timeout: float) -> int | None:
        """Block until the cycle count passes `after`; the new count, or None on time-out."""
        if wait_until(self.pump, self._sync_seen, lambda: self._cycle > after, timeout):
            return self.cycle
        return None

    def heartbeat_age(self) -> dict[int, float]:
        """Node id → control-time seconds since its last heartbeat (since start if none)."""
        with self._lock:
            now = self._cycle
            return {
                node: (now - self._last_heartbeat.get(node, self._start_cycle)) * self.period
                for node in self._names
            }

    def silent_nodes(self) -> list[str]:
        """Names of the nodes whose heartbeat is older than timeouts.heartbeat."""
        limit = self.config.timeouts.heartbeat
        return [self._names[n] for n, age in self.heartbeat_age().items() if age > limit]

    def nmt_state(self, node: int) -> int | None:
        """The NMT state byte of the node's last heartbeat (None before the first)."""
        with self._lock:
            return self._nmt_state.get(node)

    def take_emcy(self) -> list[EmcyRecord]:
        """The EMCY records received since the last call (the run loop drains each cycle)."""
        with self._lock:
            records, self._emcy = self._emcy, []
        return records

    # -- frame callbacks (notifier thread) ---------------------------------------------------

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = self._clock()
        with self._lock:
            if len(data) >= 1:
                counter = data[0]
                if self._last_counter is None:
                    step = 1
                else:
                    wrap = self.counter_overflow or COUNTER_WRAP
                    # counters run 1..overflow, so overflow → 1 is a step of one
                    step = (counter - self._last_counter) % wrap or wrap
                self._last_counter = counter
            else:
                step = 1
            self._cycle += step
            self._last_sync = now
            self._sync_seen.notify_all()

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 1:
            return
        node = can_id - HEARTBEAT_BASE
        reboot: RebootEvent | None = None
        with self._lock:
            self._last_heartbeat[node] = self._cycle
            self._nmt_state[node] = data[0] & 0x7F
            if data[0] == BOOTUP:
                reboot = RebootEvent(node, self._names.get(node, f"node {node}"), self._cycle)
                self.reboots.append(reboot)
        if reboot is not None and self.on_reboot is not None:
            self.on_reboot(reboot)

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 3:
            return
        record = EmcyRecord(
            node=can_id - EMCY_BASE,
            code=int.from_bytes(data[0:2], "little"),
            register=data[2],
            data=bytes(data[3:8]),
        )
        with self._lock:
            self._emcy.append(record)

