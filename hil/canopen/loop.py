"""The emulation loop: one thread that owns the bench clock, the hubs and every node.

All node code runs in the loop's thread, so nodes need no locks. Other threads talk to the
loop through its inbox: hub reader threads queue the frames they read, and ``call`` /
``call_soon`` queue functions. Three ways to drive time (DESIGN.md, "Time is SYNC"):

* real time (``start_realtime``): bench time follows the wall clock; the thread sleeps on
  its inbox until the next due timer, so it wakes for a frame or for a timer, never polls;
* lockstep (``run_lockstep`` / ``start_lockstep``): bench time jumps from due time to due
  time; after every SYNC on the designated hub the loop waits until the expected responses
  have been seen (or a wall-clock time-out, counted and logged) before going on; given the
  SYNC producer's timer it runs ahead to the next SYNC meanwhile (``run_lockstep``);
* manual (``advance_to``, ``poll``, ``run_until``): the calling thread acts as the loop for
  the duration of the call; for unit tests of nodes.

Exceptions raised by node callbacks (timers, frame handlers, taps, ``call_soon``) never stop
the loop: they are logged with their traceback and kept in ``loop.errors``.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import can

from .busconfig import close_bus
from .clock import BenchClock, Timer
from .hub import SYNC_COB_ID, Direction, FrameHub
from .lateness import LatenessMeter

__all__ = [
    "EmulationLoop",
    "ExpectedResponses",
    "LockstepResult",
    "LoopError",
    "ResponseTracker",
    "set_realtime_priority",
]

log = logging.getLogger(__name__)

#: Real time: a due timer later than this (µs) is a stall of the emulator: bench time is
#: held instead of caught up (start_realtime). 10 ms = 1/5 of the 50 ms SYNC period: a
#: SYNC caught up that late still leaves the controller ≥ 40 ms for its set-points (its
#: cycle needs a few ms, SPEC.md), and the shortest device time-out on the emulator's own
#: frames (heartbeat consumers, ≥ 100 ms) is ten times longer. Below it, lateness is
#: jitter: measured and caught up as before.
HOLD_AFTER_US = 10_000
LOCKSTEP_POLL_S = 0.003  # s of polling before the lockstep sleeps on its inbox (running ahead)

T = TypeVar("T")
InboxItem = tuple[Callable[[Any], Any], Any]
StopReason = Literal["cycles", "until", "stopped", "idle"]


class Inbox(queue.Queue[InboxItem]):
    """The loop's inbox. Hooks added with `EmulationLoop.add_idle_hook` run whenever the
    loop thread waits on the inbox (a blocking get) and when it gives the loop up (the end
    of a manual-mode call): the moment a step is over, to hand on what the step batched
    (an attached bridge bus writes a cycle's frames at once)."""

    def __init__(self) -> None:
        super().__init__()
        self.before_wait: tuple[Callable[[], None], ...] = ()
        self.on_hook_error: Callable[[str, BaseException], None] | None = None
        self.holding = False  # lockstep ran ahead: what it sent waits (EmulationLoop._lockstep)

    def get(self, block: bool = True, timeout: float | None = None) -> InboxItem:
        if block and self.before_wait and not self.holding:  # also with items queued
            self.run_hooks()
        return super().get(block, timeout)

    def run_hooks(self) -> None:
        for hook in self.before_wait:
            try:
                hook()
            except Exception as exc:
                if self.on_hook_error is not None:
                    self.on_hook_error(f"idle hook {hook!r}", exc)


@dataclass(frozen=True)
class LoopError:
    """An exception caught in the loop thread, with where it happened."""

    where: str
    exc: BaseException
    traceback: str

    def __str__(self) -> str:
        return f"{self.where}: {self.exc!r}"


# -- lockstep expectations --------------------------------------------------------------------


class ExpectedResponses:
    """What has to be seen on the SYNC hub after every SYNC before the next step.

    ``cob_ids``: each of these COB-IDs at least once. ``predicates``: each predicate true for
    at least one frame. Frames from in-process nodes and from the bus both count.
    """

    __slots__ = ("cob_ids", "predicates")

    def __init__(
        self,
        cob_ids: Iterable[int] = frozenset(),
        predicates: Iterable[Callable[[can.Message], bool]] = (),
    ) -> None:
        self.cob_ids = frozenset(cob_ids)
        self.predicates = tuple(predicates)

    def tracker(self) -> ResponseTracker:
        """A fresh per-cycle tracker for these expectations."""
        return ResponseTracker(self)

    def __repr__(self) -> str:
        ids = ", ".join(f"0x{c:03X}" for c in sorted(self.cob_ids))
        return f"ExpectedResponses({{{ids}}}, {len(self.predicates)} predicates)"


class ResponseTracker:
    """Per-cycle state of an :class:`ExpectedResponses`: what is still missing."""

    __slots__ = ("_missing_ids", "_missing_preds", "expected")

    def __init__(self, expected: ExpectedResponses) -> None:
        self.expected = expected
        self._missing_ids: set[int] = set(expected.cob_ids)
        self._missing_preds: list[Callable[[can.Message], bool]] = list(expected.predicates)

    def reset(self) -> None:
        """Start a new cycle: everything is missing again."""
        self._missing_ids = set(self.expected.cob_ids)
        self._missing_preds = list(self.expected.predicates)

    def observe(self, msg: can.Message) -> None:
        """Account for one frame."""
        if self._missing_ids:
            self._missing_ids.discard(msg.arbitration_id)
        if self._missing_preds:
            self._missing_preds = [p for p in self._missing_preds if not p(msg)]

    @property
    def done(self) -> bool:
        """True once every expectation has been met since the last reset."""
        return not self._missing_ids and not self._missing_preds

    def missing(self) -> list[str]:
        """Human-readable list of what is still missing (for the time-out warning)."""
        out = [f"0x{c:03X}" for c in sorted(self._missing_ids)]
        out += [getattr(p, "__name__", repr(p)) for p in self._missing_preds]
        return out


@dataclass
class LockstepResult:
    """How a lockstep run went."""

    cycles: int = 0  # SYNCs sent on the SYNC hub during the run
    timeouts: int = 0  # cycles whose expected responses did not all arrive in time
    bench_time_us: int = 0  # bench time at the end
    wall_s: float = 0.0
    stopped_by: StopReason = "stopped"
    missing: list[list[str]] = field(default_factory=list)  # per timed-out cycle (first 100)

    @property
    def cycles_per_s(self) -> float:
        """Lockstep speed (SYNC cycles per wall-clock second)."""
        return self.cycles / self.wall_s if self.wall_s > 0 else float("inf")


# -- the loop ----------------------------------------------------------------------------------


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO ``priority``; False (and a warning) if refused.

    Threads started afterwards by this thread inherit the policy.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        log.warning("cannot use SCHED_FIFO %d (%s): running at normal priority", priority, exc)
        return False
    return True


class EmulationLoop:
    """Owner of the bench clock, the inbox, the hubs and the loop thread (module docstring).

    ``errors`` holds every exception caught in the loop thread; ``lockstep_timeouts`` counts
    lockstep cycles that fell back on the wall-clock time-out, over all runs.
    """

    def __init__(self, *, start_us: int = 0) -> None:
        self.clock = BenchClock(start_us, on_error=self._timer_error)
        self.inbox = Inbox()
        self.inbox.on_hook_error = self.report_error
        self._inbox_items = self.inbox.queue  # deque: cheap emptiness check on the hot path
        self._poll_hooks: tuple[Callable[[], None], ...] = ()
        self.hubs: dict[str, FrameHub] = {}
        self._owned_buses: list[can.BusABC] = []
        self.errors: list[LoopError] = []
        self.lockstep_timeouts = 0
        #: The emulator's own lateness in the last real-time run (None before one).
        self.lateness: LatenessMeter | None = None
        self._held_us = 0  # real time: wall µs bench time was held (start_realtime)
        self._state_lock = threading.RLock()
        self._owner: int | None = None  # thread ident of whoever acts as the loop right now
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._closed = False

    # -- hubs ----------------------------------------------------------------------------

    def add_hub(
        self,
        name: str,
        bus: can.BusABC,
        *,
        own_bus: bool = False,
        sync_cob_id: int = SYNC_COB_ID,
        reader: bool = True,
    ) -> FrameHub:
        """Attach a python-can bus; ``own_bus=True`` makes :meth:`close` shut it down."""
        if name in self.hubs:
            raise ValueError(f"hub {name!r} already exists")
        hub = FrameHub(name, bus, self, sync_cob_id=sync_cob_id, reader=reader)
        self.hubs[name] = hub
        if own_bus:
            self._owned_buses.append(bus)
        return hub

    def add_idle_hook(self, hook: Callable[[], None]) -> None:
        """Run `hook()` in the loop thread each time it is about to wait for the inbox."""
        self.inbox.before_wait = (*self.inbox.before_wait, hook)

    def remove_idle_hook(self, hook: Callable[[], None]) -> None:
        """Remove a hook added with :meth:`add_idle_hook` (idempotent)."""
        self.inbox.before_wait = tuple(h for h in self.inbox.before_wait if h != hook)

    def add_poll_hook(self, hook: Callable[[], None]) -> None:
        """Call `hook()` in the loop thread while the lockstep polls for an answer
        (`_await_responses`), instead of only yielding: an attached bridge bus reads its
        clients' sockets there, so an answer needs no other thread to wake. A hook must
        return at once when there is nothing to read."""
        self._poll_hooks = (*self._poll_hooks, hook)

    def remove_poll_hook(self, hook: Callable[[], None]) -> None:
        """Remove a hook added with :meth:`add_poll_hook` (idempotent)."""
        self._poll_hooks = tuple(h for h in self._poll_hooks if h != hook)

    # -- errors --------------------------------------------------------------------------

    def report_error(self, where: str, exc: BaseException) -> None:
        """Record an exception from node code; the loop carries on."""
        tb = "".join(traceback.format_exception(exc))
        log.error("exception in %s (the loop carries on)\n%s", where, tb)
        self.errors.append(LoopError(where, exc, tb))

    def _timer_error(self, exc: BaseException, timer: Timer) -> None:
        self.report_error(f"timer {timer!r}", exc)

    # -- talking to the loop from other threads -------------------------------------------

    def call(self, fn: Callable[[], T], timeout: float | None = 5.0) -> T:
        """Run ``fn()`` in the loop thread and return its result (or raise its exception).

        From the loop thread itself, or while no loop runs, ``fn`` runs at once in the
        caller's thread (the loop is idle, so nothing else touches the nodes meanwhile).
        """
        me = threading.get_ident()
        if self._owner == me:
            return fn()
        with self._state_lock:
            if self._owner is None:
                self._owner = me
                try:
                    return fn()
                finally:
                    self._owner = None
            fut: Future[T] = Future()
            self.inbox.put((self._run_call, (fn, fut)))
        return fut.result(timeout)

    def call_soon(self, fn: Callable[[], Any]) -> None:
        """Queue ``fn()`` for the loop thread; its exceptions land in ``errors``."""
        self.inbox.put((self._run_soon, fn))

    @staticmethod
    def _run_call(arg: tuple[Callable[[], Any], Future[Any]]) -> None:
        fn, fut = arg
        if not fut.set_running_or_notify_cancel():
            return
        try:
            fut.set_result(fn())
        except BaseException as exc:
            fut.set_exception(exc)

    def _run_soon(self, fn: Callable[[], Any]) -> None:
        fn()

    @staticmethod
    def _wake(_: object) -> None:
        """Inbox item that only wakes the loop (stop)."""

    def _run_item(self, item: InboxItem) -> None:
        fn, arg = item
        try:
            fn(arg)
        except Exception as exc:
            self.report_error(f"inbox item {fn!r}", exc)

    def _drain(self) -> None:
        """Run every item queued right now (loop thread)."""
        get = self.inbox.get_nowait
        items = self._inbox_items
        while items:
            try:
                item = get()
            except queue.Empty:
                return
            self._run_item(item)

    # -- ownership ------------------------------------------------------------------------

    def _enter(self) -> None:
        with self._state_lock:
            if self._closed:
                raise RuntimeError("the emulation loop is closed")
            if self._owner is not None and self._owner != threading.get_ident():
                raise RuntimeError("the emulation loop is already running in another thread")
            if self._owner is not None:
                raise RuntimeError("the emulation loop is already running in this thread")
            self._owner = threading.get_ident()
            self._stopping = False

    def _leave(self) -> None:
        # Under the lock no new call() can be queued: run what is queued (calls waiting for
        # an answer among it), then give the loop up.
        with self._state_lock:
            self._drain()
            self.inbox.run_hooks()  # manual mode never waits: hand on what it batched
            self._owner = None

    def is_loop_thread(self) -> bool:
        """True in the thread acting as the loop right now (its waits run the idle hooks)."""
        return self._owner == threading.get_ident()

    @property
    def running(self) -> bool:
        """True while some thread acts as the loop (realtime, lockstep or manual)."""
        return self._owner is not None

    # -- manual mode ----------------------------------------------------------------------

    def advance_to(self, t_us: int) -> int:
        """Manual mode: dispatch queued items, then run the clock to ``t_us``."""
        self._enter()
        try:
            self._drain()
            return self.clock.advance_to(t_us)
        finally:
            self._leave()

    def advance_by(self, delta_us: int) -> int:
        """Manual mode: ``advance_to(now + delta_us)``."""
        return self.advance_to(self.clock.now_us + int(delta_us))

    def poll(self, timeout_s: float = 0.0) -> int:
        """Manual mode: dispatch queued items, waiting up to ``timeout_s`` for the first."""
        self._enter()
        try:
            n = 0
            if not self._inbox_items and timeout_s > 0:
                try:
                    self._run_item(self.inbox.get(timeout=timeout_s))
                    n += 1
                except queue.Empty:
                    return 0
            while self._inbox_items:
                try:
                    self._run_item(self.inbox.get_nowait())
                except queue.Empty:
                    break
                n += 1
            return n
        finally:
            self._leave()

    def run_until(self, pred: Callable[[], bool], timeout_s: float = 1.0) -> bool:
        """Manual mode: dispatch inbox items (bench time stands still) until ``pred()``."""
        self._enter()
        try:
            deadline = time.perf_counter() + timeout_s
            while True:
                self._drain()
                if pred():
                    return True
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    return False
                self._wait_for_item(remaining)
        finally:
            self._leave()

    # -- real time ------------------------------------------------------------------------

    def start_realtime(
        self,
        tick_us: int = 1,
        *,
        spin_us: int = 0,
        idle_wait_s: float = 0.5,
        rt_priority: int | None = None,
        hold_after_us: int = HOLD_AFTER_US,
    ) -> None:
        """Start the loop thread in real-time mode (bench time follows the wall clock).

        Bench time is ``now + Δwall`` (quantised to ``tick_us``) from the moment of the
        start, less the time it was held (below). The thread blocks on its inbox until the
        next due timer (woken early by frames and calls). ``spin_us`` > 0 makes it
        yield-spin (``time.sleep(0)``) for the last ``spin_us`` before a due time; measured
        (bench/timebase.py) it does not help on Linux and hurts on a loaded machine, hence
        off. ``rt_priority`` (Linux, needs CAP_SYS_NICE) puts the loop thread under
        SCHED_FIFO at that priority: on a machine whose CPUs are busy with other work it is
        what keeps p99 period error well under 1 ms; without the permission a warning is
        logged and the loop runs normally.

        The emulator's own lateness (issue 19, docs/harness.md "Emulator lateness"): when
        the loop finds a due timer more than ``hold_after_us`` late (the process stalled),
        it does not run the missed timers in a burst — devices would see the gap as lost
        set-points, lost heartbeats, IP underflow of their own making. It holds bench time
        instead: the frames that arrived meanwhile are dispatched first (as they would
        have been), then bench time resumes at the late timer. The stall is recorded in
        ``self.lateness`` (a :class:`LatenessMeter`, with every frame's lateness per hub);
        the controller sees a late SYNC, which is the truth.
        """
        if tick_us <= 0:
            raise ValueError("tick_us must be > 0")
        self.lateness = LatenessMeter(hold_after_us)
        self._start_thread(self._realtime, (int(tick_us), int(spin_us), idle_wait_s, rt_priority))

    def _realtime(
        self, tick_us: int, spin_us: int, idle_wait_s: float, rt_priority: int | None
    ) -> None:
        if rt_priority is not None:
            set_realtime_priority(rt_priority)
        clock = self.clock
        inbox_get = self.inbox.get
        items = self._inbox_items
        run_item = self._run_item
        perf_ns = time.perf_counter_ns
        base_us = clock.now_us
        t0_ns = perf_ns()
        spin_s = spin_us / 1e6
        meter = self.lateness
        assert meter is not None
        hold_after = meter.tolerance_us
        self._held_us = 0  # wall time bench time was held: stalls (dilation) and hold()

        def bench_now() -> int:
            elapsed = (perf_ns() - t0_ns) // 1000 - self._held_us
            return base_us + elapsed - elapsed % tick_us

        def wall_bench_us() -> int:
            return base_us + (perf_ns() - t0_ns) // 1000 - self._held_us

        def caught_up() -> bool:
            """Advance to now, unless a due timer is too late: then hold (a stall)."""
            now = bench_now()
            due = clock.next_due()
            if due is not None and now - due > hold_after:
                self._held_us += now - due
                meter.stall(due, now - due)
                if due - 1 > clock._now:
                    clock.advance_to(due - 1)  # no timer runs: what arrived is stamped
                return False  # just before the late one
            if now > clock._now:
                clock.advance_to(now)
            return True

        taps = [(hub, hub.add_tap(meter.tap_for(name))) for name, hub in self.hubs.items()]
        meter.wall_bench_us = wall_bench_us
        try:
            while not self._stopping:
                if not caught_up():
                    self._drain()  # what arrived during the stall comes first
                    continue
                if items:
                    self._drain()
                    continue
                due = clock.next_due()
                wait_s = idle_wait_s if due is None else (due - bench_now()) / 1e6
                if wait_s <= 0:
                    continue
                if wait_s > spin_s:
                    try:
                        item = inbox_get(timeout=wait_s - spin_s)
                    except queue.Empty:
                        continue
                    caught_up()  # timers due before the frame arrived run first
                    run_item(item)
                else:
                    while not items and bench_now() < due and not self._stopping:
                        time.sleep(0)
        finally:
            meter.wall_bench_us = None
            for hub, tap in taps:
                hub.remove_tap(tap)

    # -- lockstep -------------------------------------------------------------------------

    def run_lockstep(
        self,
        sync_hub: FrameHub,
        expected: ExpectedResponses,
        *,
        cycles: int | None = None,
        until: Callable[[], bool] | None = None,
        timeout_s: float = 1.0,
        quiet_s: float | None = None,
        next_sync: Callable[[], Timer | None] | None = None,
        before_sync: Callable[[], None] | None = None,
    ) -> LockstepResult:
        """Run lockstep in the calling thread until ``cycles`` SYNCs, ``until()`` or stop().

        Each step advances the clock to the next due time. After a step in which at least
        one SYNC went out on ``sync_hub``, wait (dispatching the inbox) until every expected
        response has been seen since that SYNC, or ``timeout_s`` of wall time (counted in
        ``lockstep_timeouts`` and logged with what was missing). With no timer armed, wait
        up to ``timeout_s`` for the outside world, then return (``stopped_by="idle"``).
        ``quiet_s``: after each SYNC (and its expected responses) also wait until nothing
        has come from outside for ``quiet_s`` of wall time — for a phase in which the other
        side's frames cannot be listed in advance (a master's boot: SDO exchanges, then it
        waits for the next SYNC), so time moves on exactly when the other side is idle.

        ``next_sync`` (the SYNC producer's timer, or None while it has none) turns on
        running ahead: once a SYNC's frames are out and what the SYNC step queued has run,
        the loop runs the cycle's other timers (servo ticks, heartbeats) up to the next
        SYNC while the other side computes its answer; the answer is then delivered at the
        next SYNC's bench time, right before it. Frames sent while running ahead are held
        back until then (or until something delivered afterwards makes a node send: an
        SDO answer goes out at once, after them), so the other side sees the same frames
        in the same order whatever the wall-clock timing: the run stays reproducible.
        ``before_sync()`` runs once the loop has run ahead, at the next SYNC's bench time
        and before the other side's frames are delivered: work for that SYNC that does not
        depend on them (the bench steps its plant there). docs/harness.md, "Running ahead",
        says what this changes and why.
        """
        if cycles is not None and cycles < 0:
            raise ValueError("cycles must be ≥ 0")
        self._enter()
        try:
            return self._lockstep(sync_hub, expected, cycles, until, timeout_s, quiet_s,
                                  next_sync, before_sync)
        finally:
            self._leave()

    def start_lockstep(
        self,
        sync_hub: FrameHub,
        expected: ExpectedResponses,
        *,
        cycles: int | None = None,
        until: Callable[[], bool] | None = None,
        timeout_s: float = 1.0,
    ) -> Future[LockstepResult]:
        """:meth:`run_lockstep` in the loop thread; the future resolves when it ends."""
        fut: Future[LockstepResult] = Future()
        fut.set_running_or_notify_cancel()

        def body() -> None:
            try:
                fut.set_result(self._lockstep(sync_hub, expected, cycles, until, timeout_s, None))
            except BaseException as exc:
                fut.set_exception(exc)

        self._start_thread(body, ())
        return fut

    def _lockstep(
        self,
        sync_hub: FrameHub,
        expected: ExpectedResponses,
        cycles: int | None,
        until: Callable[[], bool] | None,
        timeout_s: float,
        quiet_s: float | None = None,
        next_sync: Callable[[], Timer | None] | None = None,
        before_sync: Callable[[], None] | None = None,
    ) -> LockstepResult:
        clock = self.clock
        items = self._inbox_items
        tracker = expected.tracker()
        waits = bool(expected.cob_ids or expected.predicates)
        sync_id = sync_hub.sync_cob_id
        perf = time.perf_counter
        result = LockstepResult()

        def tap(msg: can.Message, _direction: Direction) -> None:
            if msg.arbitration_id == sync_id and not msg.is_extended_id:
                tracker.reset()
            else:
                tracker.observe(msg)

        if waits:
            sync_hub.add_tap(tap)
        start_count = sync_hub.sync_count
        t0 = perf()
        try:
            while True:
                if self._stopping:
                    result.stopped_by = "stopped"
                    break
                if cycles is not None and sync_hub.sync_count - start_count >= cycles:
                    result.stopped_by = "cycles"
                    break
                if items:
                    self._drain()
                due = clock.next_due()
                if due is None:
                    if not self._wait_for_item(timeout_s):
                        result.stopped_by = "idle"
                        break
                    continue
                before = sync_hub.sync_count
                clock.advance_to(due)
                synced = sync_hub.sync_count != before
                if waits and synced and not tracker.done:
                    sent = (self._run_ahead(next_sync, before_sync) if next_sync is not None
                            else None)
                    self._await_responses(tracker, timeout_s, sync_hub, result, sent)
                    self.inbox.holding = False
                if quiet_s is not None and synced:
                    self._await_quiet(quiet_s)
                if until is not None and until():
                    result.stopped_by = "until"
                    break
        finally:
            self.inbox.holding = False
            if waits:
                sync_hub.remove_tap(tap)
            result.wall_s = perf() - t0
            result.cycles = sync_hub.sync_count - start_count
            result.bench_time_us = clock.now_us
        return result

    def _run_ahead(
        self, next_sync: Callable[[], Timer | None], before_sync: Callable[[], None] | None
    ) -> int:
        """After a SYNC step: hand its frames on, run what it queued, then every timer up
        to the next SYNC with the frames that sends held back (run_lockstep). Returns the
        frame count at the end, so the wait can tell when a delivery made a node send."""
        # What is queued now came before this SYNC's frames went out (e.g. the bench's
        # record row, which reads this SYNC's state): run it now, at this SYNC's time.
        # Whatever arrives from now on may answer the SYNC and waits until after.
        queued = len(self._inbox_items)
        self.inbox.run_hooks()
        get = self.inbox.get_nowait
        for _ in range(queued):
            self._run_item(get())
        timer = next_sync()
        if timer is not None and not self._stopping:
            self.inbox.holding = True
            self.clock.advance_before(timer)
            if before_sync is not None and timer.due_us == self.clock.now_us:
                try:
                    before_sync()
                except Exception as exc:
                    self.report_error("lockstep before_sync", exc)
        return self._frames_sent()

    def _frames_sent(self) -> int:
        return sum(hub.frames_tx for hub in self.hubs.values())

    def _wait_for_item(self, timeout_s: float) -> bool:
        try:
            item = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return False
        self._run_item(item)
        return True

    def hold(self, seconds: float) -> None:
        """From the loop thread (a node or bench hook): dispatch incoming items for
        ``seconds`` of wall time without advancing the clock — bench time stands still
        (a SYNC producer that stops) while frames from outside are still delivered."""
        if self._owner != threading.get_ident():
            raise RuntimeError("hold() is for the loop thread; use call() from elsewhere")
        get = self.inbox.get
        start = time.perf_counter()
        deadline = start + seconds
        try:
            while (remaining := deadline - time.perf_counter()) > 0 and not self._stopping:
                try:
                    item = get(timeout=remaining)
                except queue.Empty:
                    return
                self._run_item(item)
        finally:
            # Real time: bench time resumes where it stood (a hold is no emulator stall).
            self._held_us += round((time.perf_counter() - start) * 1e6)

    def _await_quiet(self, quiet_s: float) -> None:
        """Dispatch items until none arrives for ``quiet_s`` (or stop())."""
        get = self.inbox.get
        while not self._stopping:
            try:
                item = get(timeout=quiet_s)
            except queue.Empty:
                return
            self._run_item(item)

    def _await_responses(
        self,
        tracker: ResponseTracker,
        timeout_s: float,
        sync_hub: FrameHub,
        result: LockstepResult,
        sent: int | None = None,
    ) -> None:
        """Dispatch items until ``tracker`` is done or the time-out. ``sent``: the frame
        count after running ahead; held frames go out once a delivery makes a node send.

        After running ahead the loop polls its inbox for up to LOCKSTEP_POLL_S before it
        sleeps on it: the answer is usually that close, and a thread asleep on a lock
        takes 0.1–0.3 ms to wake on a 2-vCPU virtual machine (measured: +8 % cycles/s).
        """
        inbox = self.inbox
        get = inbox.get
        items = self._inbox_items
        now = time.perf_counter
        deadline = now() + timeout_s
        poll_until = now() + LOCKSTEP_POLL_S if sent is not None else 0.0
        while not tracker.done:
            if not items and now() < poll_until and not self._stopping:
                for hook in self._poll_hooks:  # reads the answer in this thread, if it came
                    try:
                        hook()
                    except Exception as exc:
                        self.report_error(f"poll hook {hook!r}", exc)
                if not items:
                    time.sleep(0)  # lets a reader thread post the answer
                continue
            if self._stopping:
                return
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                missing = tracker.missing()
                result.timeouts += 1
                self.lockstep_timeouts += 1
                if len(result.missing) < 100:
                    result.missing.append(missing)
                log.warning(
                    "lockstep: SYNC #%d on hub %s at %d µs: no %s within %.3f s (time-out #%d)",
                    sync_hub.sync_count,
                    sync_hub.name,
                    self.clock.now_us,
                    ", ".join(missing),
                    timeout_s,
                    self.lockstep_timeouts,
                )
                return
            try:
                item = get(timeout=remaining)
            except queue.Empty:
                continue
            self._run_item(item)
            if inbox.holding and self._frames_sent() != sent:
                inbox.holding = False  # an answer (SDO, EMCY): out now, after what was held
                inbox.run_hooks()

    # -- thread management ----------------------------------------------------------------

    def _start_thread(self, target: Callable[..., None], args: tuple[Any, ...]) -> None:
        with self._state_lock:
            if self._thread is not None and self._thread.is_alive():
                raise RuntimeError("the emulation loop thread is already running")
            self._thread = None
            started = threading.Event()
            failure: list[BaseException] = []

            def main() -> None:
                try:
                    self._enter()
                except BaseException as exc:
                    failure.append(exc)
                    started.set()
                    return
                started.set()
                try:
                    target(*args)
                except BaseException as exc:  # a bug in the loop itself: keep it visible
                    self.report_error("emulation loop thread", exc)
                finally:
                    self._leave()

            thread = threading.Thread(target=main, name="emulation-loop", daemon=True)
            self._thread = thread
        thread.start()
        started.wait()
        if failure:
            thread.join()
            self._thread = None
            raise failure[0]

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the running loop (real time or lockstep, threaded or not); idempotent.

        Joins the loop thread unless called from it (e.g. from a node callback).
        """
        if self._owner is not None:
            self._stopping = True
            self.inbox.put((self._wake, None))
        thread = self._thread
        if thread is None or thread is threading.current_thread():
            return
        thread.join(timeout_s)
        if thread.is_alive():
            raise RuntimeError(f"emulation loop thread did not stop within {timeout_s} s")
        self._thread = None

    def close(self) -> None:
        """Stop the loop, stop every hub's reader thread, shut down the buses it owns."""
        if self._closed:
            return
        self.stop()
        self._closed = True
        for hub in self.hubs.values():
            hub.close()
        for bus in self._owned_buses:
            close_bus(bus)  # never raises: a bus whose peer has gone closes too
        self._owned_buses.clear()

    def __enter__(self) -> EmulationLoop:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "running" if self.running else "idle"
        return f"<EmulationLoop {state} t={self.clock.now_us} µs hubs={list(self.hubs)}>"
