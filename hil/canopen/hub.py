"""The frame hub: one per CAN bus, it joins in-process nodes to each other and to the bus.

Frames sent by an in-process node reach the other in-process nodes of the same hub through
a *local* fan-out (synchronous, in send order, in the loop thread) and then go out on the
python-can bus for everybody else; frames from the bus are read by one reader thread per
hub and queued into the loop's inbox, so that every node callback runs in the loop thread.

Ordering rule: the hub keeps one FIFO of frames to dispatch. A handler that sends while a
frame is being dispatched appends to that FIFO; its frame is dispatched (taps, subscribers,
``bus.send``) once the current frame has reached everybody. So every observer (tap, node,
external bus) sees the frames of one hub in the same order.

On the bridge's attached bus (bridge_direct.py) the loop thread's frames are held and
written when the loop waits, one write per step; a SYNC is written at once, with what the
other nodes sent while it was dispatched, so the controller reads them while the SYNC's
producer still works on its own frames.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

import can

from .bridge_direct import AttachedBus
from .bus_loss import RecvFailures

if TYPE_CHECKING:
    from .loop import EmulationLoop

__all__ = [
    "RX",
    "SYNC_COB_ID",
    "TX",
    "Direction",
    "FrameHub",
    "OutboundFilter",
    "Subscription",
    "Tap",
]

log = logging.getLogger(__name__)

Direction = Literal["tx", "rx"]
TX: Direction = "tx"  # sent by an in-process node of this hub
RX: Direction = "rx"  # received from the bus (another process, the controller, a test)

SYNC_COB_ID = 0x080
EXTENDED_FLAG = 1 << 29  # key bit that keeps 29-bit identifiers apart from 11-bit COB-IDs

Handler = Callable[[can.Message], Any]
Tap = Callable[[can.Message, Direction], Any]
OutboundFilter = Callable[[can.Message, "str | None"], "can.Message | None"]
"""``(msg, sender) -> msg to send (possibly a modified copy) | None (dropped or deferred)``."""


class Subscription:
    """A handler registered for one COB-ID; ``owner`` never receives its own frames."""

    __slots__ = ("_entry", "cob_id", "extended", "handler", "owner")

    def __init__(self, cob_id: int, handler: Handler, owner: str | None, extended: bool) -> None:
        self.cob_id = cob_id
        self.handler = handler
        self.owner = owner
        self.extended = extended
        self._entry = (owner, handler)

    def __repr__(self) -> str:
        return f"<Subscription 0x{self.cob_id:03X} owner={self.owner!r} {self.handler!r}>"


class FrameHub:
    """In-process fan-out plus python-can bus for one CAN bus (see the module docstring).

    Everything except the reader thread runs in the loop thread; other threads use
    ``loop.call``/``loop.call_soon``. Counters: ``sync_count`` (SYNC frames seen, sent or
    received: the cycle number of fault records), ``frames_tx``, ``frames_rx``,
    ``error_frames`` (error frames read from the bus), ``bus_errors`` (exceptions of
    ``bus.recv``), ``send_errors`` (exceptions of ``bus.send``; ``frames_tx`` counts a
    frame whether the bus took it or not: ``frames_tx - send_errors`` reached the bus).

    A bus whose ``recv`` keeps failing for ``bus_loss.BUS_LOSS_S`` of wall clock with no
    successful ``recv`` in between is lost (a bridge that went away, an interface taken
    down): ``bus_lost`` then says how, for the owner to act on (``hil device`` exits);
    shorter hiccups are only counted. Either is logged at debug level: the owner reports
    what matters, once.

    Frames from the bus are re-stamped with bench time when dispatched, so every frame a tap
    sees carries bench time in ``msg.timestamp`` (s). Handlers and taps must not modify the
    frames they are given: one object is shared by all of them.
    """

    def __init__(
        self,
        name: str,
        bus: can.BusABC,
        loop: EmulationLoop,
        *,
        sync_cob_id: int = SYNC_COB_ID,
        reader: bool = True,
        poll_s: float = 0.05,
    ) -> None:
        self.name = name
        self.bus = bus
        self.loop = loop
        self._clock = loop.clock
        self._report = loop.report_error
        self.sync_cob_id = sync_cob_id
        self._subs: dict[int, list[tuple[str | None, Handler]]] = {}
        self._taps: tuple[Tap, ...] = ()
        self._filters: tuple[OutboundFilter, ...] = ()
        self._pending: deque[tuple[can.Message, str | None, Direction]] = deque()
        self._dispatching = False
        self.sync_count = 0
        self.frames_tx = 0
        self.frames_rx = 0
        self.error_frames = 0
        self.bus_errors = 0
        self.send_errors = 0
        self.bus_lost: str | None = None
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._closed = False
        # The bridge's own channel (bridge_direct.py): client frames come in batches
        # without the reader thread, and what the loop thread sends is written to the
        # clients when the loop waits — one write per client per step.
        self._attached = bus if isinstance(bus, AttachedBus) else None
        # Client frames that arrive after a SYNC went out early (_emit) and before the
        # step is over answer that SYNC: they wait here until the step's end (_end_step).
        self._answer_lock = threading.Lock()
        self._early_answers: list[list[can.Message]] | None = None
        if self._attached is not None:
            self._attached.set_sink(self._post_from_bus)
            loop.add_idle_hook(self._end_step)
            loop.add_poll_hook(self._attached.poll)
        if reader:
            self.start_reader()

    # -- registration (loop thread, or before the loop runs) ------------------------------

    def subscribe(
        self, cob_id: int, handler: Handler, owner: str | None = None, *, extended: bool = False
    ) -> Subscription:
        """Call ``handler(msg)`` for every frame on ``cob_id`` (except ``owner``'s own).

        Handlers of one COB-ID run in subscription order. Copy-on-write, so subscribing or
        unsubscribing from inside a handler is safe (it takes effect from the next frame).
        """
        sub = Subscription(cob_id, handler, owner, extended)
        key = cob_id | EXTENDED_FLAG if extended else cob_id
        self._subs[key] = [*self._subs.get(key, ()), sub._entry]
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Remove ``sub`` (idempotent)."""
        key = sub.cob_id | EXTENDED_FLAG if sub.extended else sub.cob_id
        entries = self._subs.get(key)
        if not entries:
            return
        kept = [e for e in entries if e is not sub._entry]
        if kept:
            self._subs[key] = kept
        else:
            del self._subs[key]

    def add_tap(self, tap: Tap) -> Tap:
        """Let ``tap(msg, direction)`` see every frame of the hub, sent or received."""
        self._taps = (*self._taps, tap)
        return tap

    def remove_tap(self, tap: Tap) -> None:
        """Remove a tap added with :meth:`add_tap` (idempotent)."""
        self._taps = tuple(t for t in self._taps if t != tap)  # != : bound methods

    def add_outbound_filter(self, flt: OutboundFilter) -> None:
        """Install a filter every :meth:`send` goes through (the fault injector uses it)."""
        self._filters = (*self._filters, flt)

    def remove_outbound_filter(self, flt: OutboundFilter) -> None:
        """Remove a filter added with :meth:`add_outbound_filter` (idempotent)."""
        self._filters = tuple(f for f in self._filters if f != flt)

    # -- sending (loop thread) ------------------------------------------------------------

    def send(self, msg: can.Message, sender: str | None = None) -> None:
        """Send a frame from an in-process node named ``sender`` (``None``: anonymous).

        Stamps bench time, runs the outbound filters (which may drop, defer or replace the
        frame), then dispatches it: taps, local subscribers except ``sender``'s own, bus.
        """
        msg.timestamp = self._clock._now / 1e6
        msg.is_rx = False
        if self._filters:
            for flt in self._filters:
                out = flt(msg, sender)
                if out is None:
                    return
                msg = out
        self._emit(msg, sender, TX)

    def send_unfiltered(self, msg: can.Message, sender: str | None = None) -> None:
        """Send without the outbound filters (a delayed frame whose delay has elapsed)."""
        msg.timestamp = self._clock._now / 1e6
        msg.is_rx = False
        self._emit(msg, sender, TX)

    def receive(self, msg: can.Message) -> None:
        """Dispatch a frame read from the bus (loop thread; the reader thread queues it)."""
        msg.timestamp = self._clock._now / 1e6
        if msg.is_error_frame:
            self.error_frames += 1
        self._emit(msg, None, RX)

    def _emit(self, msg: can.Message, sender: str | None, direction: Direction) -> None:
        pending = self._pending
        pending.append((msg, sender, direction))
        if self._dispatching:
            return  # re-entrant send: delivered after the frame being dispatched
        flush_after = (self._attached is not None and msg.arbitration_id == self.sync_cob_id
                       and not msg.is_extended_id and self.loop.is_loop_thread())
        self._dispatching = True
        try:
            while pending:
                msg, sender, direction = pending.popleft()
                self._deliver(msg, sender, direction)
        finally:
            self._dispatching = False
        if flush_after and not self.loop.inbox.holding:
            # A SYNC and what the other nodes answered while it was dispatched go to the
            # clients now, so the controller reads them while the SYNC's producer (the
            # sending node) still works on its own answer, which follows at the flush.
            # What the clients answer meanwhile is queued when the step is over, as if the
            # SYNC had gone out then (the same inbox order whatever the wall-clock timing).
            with self._answer_lock:
                if self._early_answers is None:
                    self._early_answers = []
            self._attached.flush()

    def _deliver(self, msg: can.Message, sender: str | None, direction: Direction) -> None:
        key = msg.arbitration_id
        if msg.is_extended_id:
            key |= EXTENDED_FLAG
        elif key == self.sync_cob_id and not msg.is_remote_frame:
            self.sync_count += 1
        for tap in self._taps:
            try:
                tap(msg, direction)
            except Exception as exc:
                self._report(f"hub {self.name}: tap {tap!r}", exc)
        if direction == TX:
            self.frames_tx += 1
        else:
            self.frames_rx += 1
            if msg.is_error_frame:
                return  # taps only: error frames have no COB-ID to subscribe to
        subs = self._subs.get(key)
        if subs:
            for owner, handler in subs:
                if sender is not None and owner == sender:
                    continue  # a node never receives its own frames
                try:
                    handler(msg)
                except Exception as exc:
                    self._report(f"hub {self.name}: handler for 0x{key:03X}", exc)
        if direction == TX:
            try:
                if self._attached is not None and self.loop.is_loop_thread():
                    self._attached.send_held(msg)
                else:
                    self.bus.send(msg)
            except Exception as exc:  # closed bus, full queue, bus-off: count, keep going
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 1000 == 0:
                    log.debug(
                        "hub %s: bus.send failed (%d so far): %s", self.name, self.send_errors, exc
                    )

    # -- reader thread ----------------------------------------------------------------------

    def start_reader(self) -> None:
        """Start the thread that feeds frames from the bus into the loop's inbox."""
        if self._reader is not None or self._closed:
            return
        self._stop.clear()
        self._reader = threading.Thread(
            target=self._read_bus, name=f"hub-reader-{self.name}", daemon=True
        )
        self._reader.start()

    def _read_bus(self) -> None:
        bus, put, receive, stop = self.bus, self.loop.inbox.put, self.receive, self._stop
        poll = self._poll_s
        failures = RecvFailures()
        while not stop.is_set():
            try:
                msg = bus.recv(poll)
            except Exception as exc:
                if stop.is_set():
                    break
                self.bus_errors += 1
                self.bus_lost = failures.failed(exc)
                if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
                    log.debug(
                        "hub %s: bus.recv failed (%d so far): %s", self.name, self.bus_errors, exc
                    )
                stop.wait(min(poll, 0.01))  # do not spin on a broken bus
                continue
            failures.ok()
            if msg is not None:
                put((receive, msg))

    def _post_from_bus(self, msgs: list[can.Message]) -> None:
        """Frames the bus pushes itself (an attached bridge bus, any thread): one inbox
        item per batch, so a client's burst costs the loop one wake-up."""
        with self._answer_lock:
            if self._early_answers is not None:
                self._early_answers.append(msgs)
                return
        self.loop.inbox.put((self._receive_all, msgs))

    def _end_step(self) -> None:
        """Idle hook of an attached hub: write the step's held frames, then queue what the
        clients sent since a SYNC of this step went out early."""
        assert self._attached is not None
        self._attached.flush()
        with self._answer_lock:
            early, self._early_answers = self._early_answers, None
        for msgs in early or ():
            self.loop.inbox.put((self._receive_all, msgs))

    def _receive_all(self, msgs: list[can.Message]) -> None:
        for msg in msgs:
            self.receive(msg)

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the reader thread (the loop shuts the bus down if it owns it)."""
        self._closed = True
        if self._attached is not None:
            self._attached.set_sink(None)
            self.loop.remove_idle_hook(self._end_step)
            self.loop.remove_poll_hook(self._attached.poll)
            self._end_step()
        self._stop.set()
        reader, self._reader = self._reader, None
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout_s)
            if reader.is_alive():
                log.warning("hub %s: reader did not stop within %.1f s", self.name, timeout_s)

    @property
    def reader_alive(self) -> bool:
        """True while the reader thread runs (for tests and diagnostics)."""
        return self._reader is not None and self._reader.is_alive()

    def __repr__(self) -> str:
        return f"<FrameHub {self.name!r} sync_count={self.sync_count}>"
