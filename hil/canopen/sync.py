"""SYNC configuration (0x1005, 0x1006, 0x1019) and the SYNC producer of CiA 301 (§7.2.5).

A node consumes SYNC on the COB-ID of 0x1005 and produces it when bit 30 is set, every
0x1006 µs on the bench clock, with a counter 1..0x1019 when 0x1019 > 0. Writes take effect
at once; the rules that refuse a write live in :func:`check_sync_write`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .sdo_abort import DEVICE_STATE, VALUE_RANGE, SdoAbort

if TYPE_CHECKING:
    from .clock import BenchClock, Timer

__all__ = [
    "COB_ID_INDEX",
    "OVERFLOW_INDEX",
    "PERIOD_INDEX",
    "SyncConfig",
    "SyncProducer",
    "check_sync_write",
]

COB_ID_INDEX = 0x1005
PERIOD_INDEX = 0x1006
OVERFLOW_INDEX = 0x1019

_PRODUCER_BIT = 1 << 30
_EXTENDED_BIT = 1 << 29


@dataclass(frozen=True, slots=True)
class SyncConfig:
    """What 0x1005/0x1006/0x1019 currently say."""

    cob_id: int = 0x080
    producer: bool = False
    period_us: int = 0
    overflow: int = 0

    @classmethod
    def from_values(cls, cob_raw: int, period_us: int, overflow: int) -> SyncConfig:
        """Decode the raw object values."""
        return cls(cob_raw & 0x7FF, bool(cob_raw & _PRODUCER_BIT), int(period_us), int(overflow))


def check_sync_write(index: int, value: int, current: SyncConfig) -> None:
    """CiA 301 rules on SYNC object writes; raises :class:`SdoAbort` to refuse.

    * 0x1005: 11-bit identifiers only; the CAN-ID may not change while this node produces
      SYNC (bit 30 set before and after the write) → 0x06090030.
    * 0x1019: 1 and 241–255 are reserved → 0x06090030; it may not change while a period is
      set (0x1006 ≠ 0) → 0x08000022.
    """
    if index == COB_ID_INDEX:
        if value & _EXTENDED_BIT or value & 0x1FFFF800:
            raise SdoAbort(VALUE_RANGE, "SYNC COB-ID: 11-bit identifiers only")
        if current.producer and value & _PRODUCER_BIT and (value & 0x7FF) != current.cob_id:
            raise SdoAbort(VALUE_RANGE, "SYNC COB-ID may not change while producing SYNC")
    elif index == OVERFLOW_INDEX:
        if value == 1 or value > 240:
            raise SdoAbort(VALUE_RANGE, "SYNC counter overflow must be 0 or 2..240")
        if current.period_us and value != current.overflow:
            raise SdoAbort(DEVICE_STATE, "0x1019 may change only while 0x1006 is 0")


class SyncProducer:
    """Periodic SYNC frames on the bench clock; ``emit(counter)`` sends one (None: no counter)."""

    def __init__(self, clock: BenchClock, emit: Callable[[int | None], None]) -> None:
        self._clock = clock
        self._emit = emit
        self._timer: Timer | None = None
        self._config = SyncConfig()
        self._counter = 1

    @property
    def running(self) -> bool:
        """True while SYNC frames are scheduled."""
        return self._timer is not None

    @property
    def timer(self) -> Timer | None:
        """The timer of the next SYNC (None while stopped): what a lockstep runs ahead to."""
        return self._timer

    def configure(self, config: SyncConfig) -> None:
        """Apply a SYNC configuration now: start, stop, change period or counter."""
        old, self._config = self._config, config
        if not (config.producer and config.period_us > 0):
            self.stop()
            return
        if config.overflow != old.overflow or self._timer is None:
            self._counter = 1
        if self._timer is None:
            self._timer = self._clock.call_every(config.period_us, self._tick, name="sync-producer")
        elif config.period_us != old.period_us:
            self._clock.set_period(self._timer, config.period_us)

    def stop(self) -> None:
        """No more SYNC frames."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _tick(self) -> None:
        overflow = self._config.overflow
        if overflow:
            counter = self._counter
            self._counter = 1 if counter >= overflow else counter + 1
            self._emit(counter)
        else:
            self._emit(None)
