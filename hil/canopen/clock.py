"""The bench clock: the only source of time for emulated nodes, plant and schedulers.

Time is an integer number of microseconds so that periodic due times (``first + k·period``)
are exact and never drift, whatever the period. Nothing here reads the wall clock: the
emulation loop decides *when* ``advance_to`` is called (following the wall clock in real-time
mode, jumping from due time to due time in lockstep mode); the clock decides *what* runs and
in which order. That split is what makes a lockstep run reproducible frame for frame.

The clock is not thread-safe: it belongs to the emulation loop's thread (see ``loop.py``).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Any

__all__ = ["BenchClock", "Timer"]

Callback = Callable[[], Any]
ErrorHook = Callable[[BaseException, "Timer"], None]


class Timer:
    """A one-shot or periodic timer owned by a :class:`BenchClock`.

    Kept small (``__slots__``) because nodes create many of them (SDO time-outs, inhibit
    times, event timers). ``due_us`` is the next due time, ``None`` once the timer is
    neither armed nor periodic any more. Use the clock's methods (or :meth:`cancel`) to
    change it; the attributes are for reading.
    """

    __slots__ = ("_clock", "_entry", "callback", "due_us", "name", "period_us", "seq")

    def __init__(
        self, clock: BenchClock, seq: int, callback: Callback, period_us: int, name: str
    ) -> None:
        self._clock = clock
        self._entry: tuple[int, int, Timer] | None = None
        self.seq = seq
        self.callback = callback
        self.period_us = period_us
        self.due_us: int | None = None
        self.name = name

    @property
    def active(self) -> bool:
        """True while the timer is armed (it will fire at ``due_us``)."""
        return self._entry is not None

    def cancel(self) -> None:
        """Disarm the timer; a no-op if it already fired (one-shot) or was cancelled."""
        self._clock.cancel(self)

    def __repr__(self) -> str:
        kind = f"every {self.period_us} µs" if self.period_us else "once"
        state = f"due {self.due_us}" if self.active else "inactive"
        label = f" {self.name!r}" if self.name else ""
        return f"<Timer{label} #{self.seq} {kind}, {state}>"


class BenchClock:
    """Integer-microsecond bench time with a timer heap ordered by (due time, creation order).

    * ``call_at`` / ``call_later`` / ``call_every`` arm timers; callbacks take no arguments.
    * ``advance_to(t)`` runs every timer due at or before ``t`` in (due, creation) order; while
      a callback runs, ``now_us`` is that timer's due time; afterwards ``now_us == t``.
      Callbacks may arm, cancel or reschedule any timer, including timers due at the current
      time: those still run within the same ``advance_to``.
    * A periodic timer that falls behind (``advance_to`` far ahead) fires once for every
      period it missed, each at its exact due time: nothing is skipped or merged.

    ``on_error`` (optional) receives exceptions raised by callbacks; the clock then carries
    on with the next timer. Without it, the exception propagates out of ``advance_to`` after
    the clock has been left consistent (``now_us`` at the failing timer's due time, the timer
    re-armed if periodic).
    """

    __slots__ = ("_heap", "_now", "_seq", "_stale", "on_error")

    def __init__(self, start_us: int = 0, *, on_error: ErrorHook | None = None) -> None:
        if start_us < 0:
            raise ValueError("bench time starts at or after 0 µs")
        self._now = int(start_us)
        self._heap: list[tuple[int, int, Timer]] = []
        self._seq = 0
        self._stale = 0  # heap entries left behind by cancel/reschedule
        self.on_error = on_error

    # -- reading -------------------------------------------------------------------------

    @property
    def now_us(self) -> int:
        """Current bench time in µs (read-only; changed only by :meth:`advance_to`)."""
        return self._now

    @property
    def now_s(self) -> float:
        """Current bench time in seconds, for logs and frame timestamps only."""
        return self._now / 1e6

    def next_due(self) -> int | None:
        """Due time of the earliest armed timer, or ``None`` when nothing is armed."""
        heap = self._heap
        while heap:
            entry = heap[0]
            if entry[2]._entry is entry:
                return entry[0]
            heapq.heappop(heap)  # stale entry of a cancelled or rescheduled timer
            self._stale -= 1
        return None

    def pending(self) -> int:
        """Number of armed timers (O(n): for tests and diagnostics)."""
        return sum(1 for entry in self._heap if entry[2]._entry is entry)

    # -- arming --------------------------------------------------------------------------

    def call_at(self, t_us: int, callback: Callback, *, name: str = "") -> Timer:
        """Run ``callback()`` once at bench time ``t_us`` (not in the past)."""
        t_us = int(t_us)
        if t_us < self._now:
            raise ValueError(f"call_at({t_us}) is before now ({self._now} µs)")
        timer = Timer(self, self._next_seq(), callback, 0, name)
        self._arm(timer, t_us)
        return timer

    def call_later(self, delay_us: int, callback: Callback, *, name: str = "") -> Timer:
        """Run ``callback()`` once, ``delay_us`` (≥ 0) after now."""
        if delay_us < 0:
            raise ValueError("delay must be ≥ 0 µs")
        return self.call_at(self._now + int(delay_us), callback, name=name)

    def call_every(
        self,
        period_us: int,
        callback: Callback,
        first_at_us: int | None = None,
        *,
        name: str = "",
    ) -> Timer:
        """Run ``callback()`` at ``first + k·period_us`` for k = 0, 1, 2, … (exact integers).

        ``first_at_us`` defaults to one period from now.
        """
        period_us = _check_period(period_us)
        first = self._now + period_us if first_at_us is None else int(first_at_us)
        if first < self._now:
            raise ValueError(f"first_at_us={first} is before now ({self._now} µs)")
        timer = Timer(self, self._next_seq(), callback, period_us, name)
        self._arm(timer, first)
        return timer

    def cancel(self, timer: Timer) -> None:
        """Disarm ``timer`` (idempotent). It keeps its creation order if re-armed later."""
        if timer._clock is not self:
            raise ValueError("timer belongs to another clock")
        if timer._entry is not None:
            timer._entry = None  # its heap entry is now stale and is skipped when popped
            self._stale += 1
        timer.due_us = None

    def reschedule(self, timer: Timer, at_us: int) -> None:
        """(Re-)arm ``timer`` to fire next at ``at_us``; works on fired or cancelled timers too.

        A periodic timer continues from there: ``at_us + k·period``. The timer keeps its
        creation order for ties.
        """
        if timer._clock is not self:
            raise ValueError("timer belongs to another clock")
        at_us = int(at_us)
        if at_us < self._now:
            raise ValueError(f"reschedule to {at_us} is before now ({self._now} µs)")
        self._arm(timer, at_us)

    def set_period(self, timer: Timer, period_us: int) -> None:
        """Change a periodic timer's period with immediate effect: next due = now + new period.

        This is the CiA 301 behaviour wanted for heartbeat producer time (0x1017) and event
        timer changes: the old phase is forgotten and the new period counts from the write.
        Also turns a one-shot timer into a periodic one, and re-arms a cancelled timer.
        """
        if timer._clock is not self:
            raise ValueError("timer belongs to another clock")
        timer.period_us = _check_period(period_us)
        self._arm(timer, self._now + timer.period_us)

    # -- running -------------------------------------------------------------------------

    def advance_to(self, t_us: int) -> int:
        """Run every timer due at or before ``t_us``; return how many callbacks ran."""
        t_us = int(t_us)
        if t_us < self._now:
            raise ValueError(f"advance_to({t_us}) would move time backwards from {self._now} µs")
        heap = self._heap
        fired = 0
        while heap and heap[0][0] <= t_us:
            fired += self._fire_first()
        self._now = t_us
        return fired

    def advance_before(self, timer: Timer) -> int:
        """Run every timer that comes before ``timer`` (due time, then creation order) and
        stop with ``now_us`` at its due time, right before it would fire; return how many
        callbacks ran. The lockstep uses it to run a cycle's timers up to the next SYNC
        while the other side computes. If a callback cancels ``timer``, time stays where
        the last callback left it."""
        heap = self._heap
        fired = 0
        while heap and (stop := timer._entry) is not None:
            head = heap[0]
            if head[0] > stop[0] or (head[0] == stop[0] and head[1] >= stop[1]):
                break
            fired += self._fire_first()
        if (stop := timer._entry) is not None and stop[0] > self._now:
            self._now = stop[0]
        return fired

    def _fire_first(self) -> int:
        """Pop (or re-arm) the heap's first entry and run its callback; 0 for a stale one."""
        heap = self._heap
        entry = heap[0]
        timer = entry[2]
        if timer._entry is not entry:
            heapq.heappop(heap)
            self._stale -= 1
            return 0  # cancelled or rescheduled
        due = entry[0]
        self._now = due
        period = timer.period_us
        if period:
            # Re-arm before the callback, so that the callback may cancel/reschedule;
            # one sift replaces this entry by the next (keys are unique: same order).
            nxt = due + period
            new_entry = (nxt, entry[1], timer)
            timer._entry = new_entry
            timer.due_us = nxt
            heapq.heapreplace(heap, new_entry)
        else:
            heapq.heappop(heap)
            timer._entry = None
            timer.due_us = None
        try:
            timer.callback()
        except Exception as exc:
            if self.on_error is None:
                raise
            self.on_error(exc, timer)
        return 1

    def advance_by(self, delta_us: int) -> int:
        """``advance_to(now + delta_us)``."""
        return self.advance_to(self._now + int(delta_us))

    # -- internals -----------------------------------------------------------------------

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _arm(self, timer: Timer, due: int) -> None:
        if timer._entry is not None:
            self._stale += 1
        entry = (due, timer.seq, timer)
        timer._entry = entry
        timer.due_us = due
        heapq.heappush(self._heap, entry)
        # Keep stale entries from piling up when a timer is rescheduled very often
        # (e.g. an SDO time-out restarted on every segment): amortised O(1).
        if self._stale > 64 and 2 * self._stale > len(self._heap):
            self._compact()

    def _compact(self) -> None:
        # In place: advance_to holds a reference to the list while callbacks re-arm timers.
        self._heap[:] = [e for e in self._heap if e[2]._entry is e]
        heapq.heapify(self._heap)
        self._stale = 0

    def __repr__(self) -> str:
        return f"<BenchClock now={self._now} µs, {self.pending()} timers>"


def _check_period(period_us: int) -> int:
    period_us = int(period_us)
    if period_us <= 0:
        raise ValueError("a periodic timer needs a period > 0 µs (cancel it to stop it)")
    return period_us
