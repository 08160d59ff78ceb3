"""The Maestro's per-axis set-point queue: where the paper's ~2 s communication delay lives.

Why a delay line and not a plain FIFO of set-points: the paper's bench has a *pure* delay
(≈ 2 s at a 50 ms sample period) between the central computer and the joints. A FIFO that
only holds set-points would shift later set-points earlier whenever the host skips a cycle,
and would start forwarding only once it is full. A delay line of ``depth`` SYNC slots moves
by exactly one slot per SYNC whatever the host does, so every set-point reaches the drive
exactly ``depth`` SYNC periods after it entered, and a cycle without a set-point stays a
gap (the drive reports an IP buffer underflow, as a real one would).

Plain logic, no bus and no clock: the Maestro calls :meth:`SetpointQueue.step` once per
host SYNC, in the loop thread.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

__all__ = ["CSP", "IP", "MAX_DEPTH", "Setpoint", "SetpointQueue"]

IP = 7
"""Set-point kind: an interpolated-position data record (0x60C1:1 position, :2 velocity)."""
CSP = 8
"""Set-point kind: a cyclic-synchronous-position target (0x607A)."""
MAX_DEPTH = 1000
"""Highest queue depth (0x2000 limit): 50 s at a 50 ms SYNC period."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One set-point as the host wrote it: kind (IP or CSP), position and velocity in drive
    units, and the host SYNC count at which it entered the queue (for measurements)."""

    kind: int
    position: int
    velocity: int
    entered: int


class SetpointQueue:
    """A delay line of ``depth`` SYNC slots (see the module docstring).

    ``step(new)`` pushes this cycle's slot (a set-point or ``None``) and returns the slot
    that is ``depth`` cycles old (``None`` while the line fills, or for a gap). Depth 0
    passes every set-point through in the same cycle.
    """

    __slots__ = ("_depth", "_fill", "_slots", "enabled")

    def __init__(self, depth: int) -> None:
        self._slots: deque[Setpoint | None] = deque()
        self._depth = 0
        self._fill = 0
        self.enabled = True
        """0x60C4:6: False = cleared and disabled (set-points are dropped on entry)."""
        self.resize(depth)

    @property
    def depth(self) -> int:
        """Delay in SYNC periods."""
        return self._depth

    @property
    def fill(self) -> int:
        """Set-points waiting (gaps not counted)."""
        return self._fill

    def __len__(self) -> int:
        return self._fill

    def resize(self, depth: int) -> None:
        """Set a new depth; the queue is emptied (a delay cannot change under a stream)."""
        if not 0 <= depth <= MAX_DEPTH:
            raise ValueError(f"queue depth {depth} not in 0..{MAX_DEPTH}")
        self._depth = int(depth)
        self.clear()

    def clear(self) -> None:
        """Drop every waiting set-point (host stopped the stream, quick stop, lost host)."""
        self._slots.clear()
        self._fill = 0

    def step(self, new: Setpoint | None) -> Setpoint | None:
        """Advance one SYNC: push ``new`` (or a gap), return the set-point now due."""
        if new is not None and not self.enabled:
            new = None
        slots = self._slots
        slots.append(new)
        if new is not None:
            self._fill += 1
        if len(slots) <= self._depth:
            return None
        due = slots.popleft()
        if due is not None:
            self._fill -= 1
        return due

    def __repr__(self) -> str:
        return f"<SetpointQueue depth={self._depth} fill={self._fill}>"
