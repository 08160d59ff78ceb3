"""Heartbeat producer (0x1017) and consumer (0x1016) of CiA 301 (§7.2.8.3.2).

Both run on the bench clock, never on the wall clock or python-can's ``send_periodic``:
a producer-time write takes effect at once (next heartbeat one new period after the write,
0 stops it), and a consumer entry starts watching a peer on that peer's first heartbeat.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .sdo_abort import PARAMETER_INCOMPATIBLE, SdoAbort

if TYPE_CHECKING:
    from .clock import BenchClock, Timer

__all__ = [
    "CONSUMER_INDEX",
    "HEARTBEAT_BASE",
    "PRODUCER_INDEX",
    "HeartbeatConsumer",
    "HeartbeatProducer",
    "split_consumer_entry",
]

CONSUMER_INDEX = 0x1016
PRODUCER_INDEX = 0x1017
HEARTBEAT_BASE = 0x700


def split_consumer_entry(raw: int) -> tuple[int, int]:
    """(peer node id, consumer time in ms) of a 0x1016:n value; either 0 means unused."""
    return (raw >> 16) & 0xFF, raw & 0xFFFF


class HeartbeatProducer:
    """Sends the node's heartbeat every 0x1017 ms; ``beat`` builds and sends the frame."""

    def __init__(self, clock: BenchClock, beat: Callable[[], None]) -> None:
        self._clock = clock
        self._beat = beat
        self._timer: Timer | None = None
        self.time_ms = 0

    def set_time_ms(self, time_ms: int) -> None:
        """Apply a 0x1017 value now: 0 stops, else the next beat is one period from now."""
        self.time_ms = int(time_ms)
        if self.time_ms <= 0:
            self.stop()
            return
        period = self.time_ms * 1000
        if self._timer is None:
            self._timer = self._clock.call_every(period, self._beat, name="heartbeat")
        else:
            self._clock.set_period(self._timer, period)

    def stop(self) -> None:
        """No more heartbeats until the next ``set_time_ms``."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


@dataclass(slots=True)
class _Watch:
    """Monitoring state of one 0x1016 entry."""

    peer: int
    time_us: int
    deadline_us: int | None = None  # None: not started (no heartbeat seen yet)
    timer: Timer | None = None
    lost: bool = False


class HeartbeatConsumer:
    """Watches peers' heartbeats; a missed deadline calls ``on_lost(peer)`` once.

    A watch starts on the first heartbeat of its peer (boot-up included), restarts on each
    one, and after a loss is re-armed by the next heartbeat, which calls
    ``on_restored(peer)``. Rewriting an entry forgets its state.
    """

    def __init__(
        self,
        clock: BenchClock,
        on_lost: Callable[[int], None],
        on_restored: Callable[[int], None],
    ) -> None:
        self._clock = clock
        self._on_lost = on_lost
        self._on_restored = on_restored
        self._entries: dict[int, int] = {}  # sub-index -> raw 0x1016 value
        self._watches: dict[int, _Watch] = {}  # peer -> watch

    @staticmethod
    def check_entry(entries: Mapping[int, int], sub: int, raw: int) -> None:
        """CiA 301: two used entries must not watch the same node (abort 0x06040043)."""
        peer, time_ms = split_consumer_entry(raw)
        if not peer or not time_ms:
            return
        for other_sub, other in entries.items():
            if other_sub == sub:
                continue
            other_peer, other_ms = split_consumer_entry(other)
            if other_peer == peer and other_ms:
                raise SdoAbort(PARAMETER_INCOMPATIBLE, f"node {peer} is already watched")

    def configure(self, entries: Mapping[int, int]) -> None:
        """Take every 0x1016 entry (sub → raw value) anew; all watches restart."""
        self.stop()
        self._entries = dict(entries)
        for raw in self._entries.values():
            peer, time_ms = split_consumer_entry(raw)
            if peer and time_ms and peer not in self._watches:
                self._watches[peer] = _Watch(peer, time_ms * 1000)

    def set_entry(self, sub: int, raw: int) -> None:
        """Apply a write to 0x1016:sub: only that entry's watch restarts."""
        old_peer, _ = split_consumer_entry(self._entries.get(sub, 0))
        self._entries[sub] = raw
        watch = self._watches.pop(old_peer, None)
        if watch is not None and watch.timer is not None:
            watch.timer.cancel()
        peer, time_ms = split_consumer_entry(raw)
        if peer and time_ms:
            old = self._watches.pop(peer, None)
            if old is not None and old.timer is not None:
                old.timer.cancel()
            self._watches[peer] = _Watch(peer, time_ms * 1000)

    @property
    def peers(self) -> frozenset[int]:
        """Node ids being watched (the node subscribes to their heartbeat COB-IDs)."""
        return frozenset(self._watches)

    def lost_peers(self) -> frozenset[int]:
        """Peers whose heartbeat is currently missing."""
        return frozenset(p for p, w in self._watches.items() if w.lost)

    def on_heartbeat(self, peer: int) -> None:
        """A heartbeat (or boot-up) of ``peer`` arrived now."""
        watch = self._watches.get(peer)
        if watch is None:
            return
        deadline = self._clock.now_us + watch.time_us
        watch.deadline_us = deadline
        if watch.timer is None:
            watch.timer = self._clock.call_at(
                deadline, lambda: self._expire(watch), name="hb-consumer"
            )
        elif not watch.timer.active:
            self._clock.reschedule(watch.timer, deadline)
        # An armed timer stays where it is; it re-arms itself for the new deadline (lazy).
        if watch.lost:
            watch.lost = False
            self._on_restored(peer)

    def stop(self) -> None:
        """Cancel every watch (reset, power-off)."""
        for watch in self._watches.values():
            if watch.timer is not None:
                watch.timer.cancel()
        self._watches.clear()

    def _expire(self, watch: _Watch) -> None:
        if self._watches.get(watch.peer) is not watch or watch.deadline_us is None:
            return
        now = self._clock.now_us
        if now < watch.deadline_us:
            assert watch.timer is not None
            self._clock.reschedule(watch.timer, watch.deadline_us)
            return
        watch.deadline_us = None  # stopped until the peer is heard again
        watch.lost = True
        self._on_lost(watch.peer)
