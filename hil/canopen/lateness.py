"""The emulator's own lateness in real time: how far behind the wall clock it ran.

Why (issue 19): a real-time bench has two clocks that can be late, the controller's and
the emulator's. Only the first may show up as device behaviour; the second is measured
here and reported beside every real-time run, so a run that was affected says so.

What is measured, per bus (hub): every frame an in-process node sends, against the wall
clock. A frame carries the bench time it was sent at (``msg.timestamp``, the due time of
the timer that sent it: a SYNC, a drive cycle, a heartbeat, an event timer); the meter
compares it with the bench time the wall clock says it is. And every *stall*: a moment the
loop found a due timer later than its tolerance (``EmulationLoop.start_realtime``'s
``hold_after_us``); the loop then holds bench time (time dilation, the policy in
docs/harness.md "Emulator lateness") and the stall's length is recorded here.

Figures are kept in 0.1 ms buckets (bounded memory on a long bench); the maximum is exact.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

__all__ = ["BUCKET_US", "LatenessMeter", "LatenessSummary", "StallRecord"]

BUCKET_US = 100


@dataclass(frozen=True, slots=True)
class StallRecord:
    """One stall: bench time it happened at (µs) and how long the emulator was behind."""

    at_us: int
    length_us: int


class _Histogram:
    """Counts of lateness values in BUCKET_US buckets, with the exact maximum."""

    __slots__ = ("buckets", "count", "max_us")

    def __init__(self) -> None:
        self.buckets: Counter[int] = Counter()
        self.count = 0
        self.max_us = 0

    def add(self, late_us: int) -> None:
        late_us = max(0, late_us)
        self.buckets[late_us // BUCKET_US] += 1
        self.count += 1
        if late_us > self.max_us:
            self.max_us = late_us

    def quantile_us(self, q: float) -> int:
        """Upper edge of the bucket holding quantile ``q`` (0 with no samples)."""
        if not self.count:
            return 0
        rank = q * self.count
        seen = 0
        for bucket in sorted(self.buckets):
            seen += self.buckets[bucket]
            if seen >= rank:
                return min((bucket + 1) * BUCKET_US, self.max_us)
        return self.max_us


@dataclass(frozen=True, slots=True)
class LatenessSummary:
    """What a record carries: per bus p50/p99/max (ms) and the stalls."""

    policy: str
    tolerance_ms: float
    buses: dict[str, dict[str, float]] = field(default_factory=dict)
    stalls: int = 0
    stall_total_ms: float = 0.0
    stall_max_ms: float = 0.0

    @property
    def affected(self) -> bool:
        """True when the emulator fell behind by more than its tolerance at least once."""
        return self.stalls > 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy, "tolerance_ms": self.tolerance_ms, "buses": self.buses,
            "stalls": self.stalls, "stall_total_ms": self.stall_total_ms,
            "stall_max_ms": self.stall_max_ms,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LatenessSummary:
        """The inverse of :meth:`as_dict` (a record read back)."""
        return cls(
            policy=str(data.get("policy", "")), tolerance_ms=float(data.get("tolerance_ms", 0)),
            buses={k: dict(v) for k, v in (data.get("buses") or {}).items()},
            stalls=int(data.get("stalls", 0)),
            stall_total_ms=float(data.get("stall_total_ms", 0)),
            stall_max_ms=float(data.get("stall_max_ms", 0)),
        )

    def warning(self) -> str:
        """The one-line warning `hil run` / `accept` / `bench` print (empty: unaffected)."""
        if not self.affected:
            return ""
        return (f"warning: the emulator fell behind real time {self.stalls} time(s) "
                f"(longest {self.stall_max_ms:.1f} ms, total {self.stall_total_ms:.1f} ms, "
                f"tolerance {self.tolerance_ms:g} ms); policy {self.policy}: bench time was "
                "held and resumed, the controller saw late SYNCs, no device saw the gap")


class LatenessMeter:
    """Lateness of the emulator's frames per hub, and its stalls (loop thread only).

    ``wall_bench_us`` gives the bench time the wall clock says it is (the loop's real-time
    conversion, time dilation included); set by the loop when real time starts.
    """

    POLICY = "hold-and-resume"

    def __init__(self, tolerance_us: int) -> None:
        self.tolerance_us = int(tolerance_us)
        self.wall_bench_us: Callable[[], int] | None = None
        self._hubs: dict[str, _Histogram] = {}
        self.stalls: list[StallRecord] = []

    def tap_for(self, hub_name: str) -> Callable[[can.Message, str], None]:
        """A hub tap that measures the frames the emulator sends on ``hub_name``."""
        hist = self._hubs.setdefault(hub_name, _Histogram())
        add = hist.add

        def tap(msg: can.Message, direction: str) -> None:
            now = self.wall_bench_us
            if direction == "tx" and now is not None:
                add(now() - round(msg.timestamp * 1e6))

        return tap

    def stall(self, at_us: int, length_us: int) -> None:
        self.stalls.append(StallRecord(int(at_us), int(length_us)))

    def summary(self) -> LatenessSummary:
        buses = {
            name: {"frames": float(h.count), "p50_ms": h.quantile_us(0.5) / 1000,
                   "p99_ms": h.quantile_us(0.99) / 1000, "max_ms": h.max_us / 1000}
            for name, h in self._hubs.items()
        }
        lengths = [s.length_us for s in self.stalls]
        return LatenessSummary(
            policy=self.POLICY, tolerance_ms=self.tolerance_us / 1000, buses=buses,
            stalls=len(lengths), stall_total_ms=sum(lengths) / 1000,
            stall_max_ms=max(lengths, default=0) / 1000,
        )
