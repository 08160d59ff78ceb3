"""Wall-clock watchdogs: the only place, besides real-time pacing, that reads the wall clock.

Bench time stands still while the loop waits (lockstep) and says nothing about a process
that stopped talking, so "SYNC lost" and "peer silent" are judged on the wall clock
(``time.monotonic``). Nodes never use these to decide behaviour in bench time; a bench uses
them to notice a dead controller or a stuck device and to report it.

How they are checked: each watchdog has a ``check()`` method that whoever owns it calls
(cheap, no thread). For convenience :class:`WatchdogThread` calls ``check()`` of a set of
watchdogs every ``interval_s`` in its own thread; its callbacks then run in *that* thread,
so a callback that must touch nodes wraps itself in ``loop.call_soon``. ``kick()`` may be
called from any thread (e.g. a hub tap in the loop thread).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

__all__ = ["PeerSilenceWatchdog", "SyncLossWatchdog", "WatchdogThread"]

log = logging.getLogger(__name__)

TimeSource = Callable[[], float]


class _Checkable(Protocol):
    def check(self, now_s: float | None = None) -> Any: ...


class SyncLossWatchdog:
    """Calls ``on_lost()`` once when no ``kick()`` came for ``timeout_s`` (wall clock).

    Armed by the first ``kick()`` (no SYNC seen yet is not a SYNC loss) unless
    ``armed=True``. After a loss, the next ``kick()`` re-arms it and calls ``on_restored()``.
    """

    def __init__(
        self,
        timeout_s: float,
        on_lost: Callable[[], Any],
        *,
        on_restored: Callable[[], Any] | None = None,
        armed: bool = False,
        time_fn: TimeSource = time.monotonic,
    ) -> None:
        if timeout_s <= 0:
            raise ValueError("timeout_s must be > 0")
        self.timeout_s = timeout_s
        self.on_lost = on_lost
        self.on_restored = on_restored
        self._time = time_fn
        self._last: float | None = time_fn() if armed else None
        self.lost = False
        self.losses = 0

    def kick(self) -> None:
        """A SYNC was seen."""
        self._last = self._time()
        if self.lost:
            self.lost = False
            if self.on_restored is not None:
                self.on_restored()

    def check(self, now_s: float | None = None) -> bool:
        """Fire ``on_lost`` if the time-out has passed; return whether SYNC is lost."""
        last = self._last
        if last is None or self.lost:
            return self.lost
        now = self._time() if now_s is None else now_s
        if now - last > self.timeout_s:
            self.lost = True
            self.losses += 1
            self.on_lost()
        return self.lost


class PeerSilenceWatchdog:
    """Per-peer silence detection: ``on_silent(peer)`` once per silence, ``on_back(peer)``.

    ``watch(peer, timeout_s)`` declares a peer (armed by its first ``kick``, as a heartbeat
    consumer is armed by the first heartbeat, unless ``armed=True``); ``kick(peer)`` says it
    was heard. Kicks of undeclared peers are ignored.
    """

    def __init__(
        self,
        on_silent: Callable[[int], Any],
        *,
        on_back: Callable[[int], Any] | None = None,
        time_fn: TimeSource = time.monotonic,
    ) -> None:
        self.on_silent = on_silent
        self.on_back = on_back
        self._time = time_fn
        self._lock = threading.Lock()
        self._timeout: dict[int, float] = {}
        self._last: dict[int, float] = {}
        self._silent: set[int] = set()

    def watch(self, peer: int, timeout_s: float, *, armed: bool = False) -> None:
        """Start watching ``peer`` with its own time-out."""
        if timeout_s <= 0:
            raise ValueError("timeout_s must be > 0")
        with self._lock:
            self._timeout[peer] = timeout_s
            self._silent.discard(peer)
            if armed:
                self._last[peer] = self._time()
            else:
                self._last.pop(peer, None)

    def unwatch(self, peer: int) -> None:
        """Stop watching ``peer``."""
        with self._lock:
            self._timeout.pop(peer, None)
            self._last.pop(peer, None)
            self._silent.discard(peer)

    def kick(self, peer: int) -> None:
        """``peer`` was heard from."""
        back = False
        with self._lock:
            if peer not in self._timeout:
                return
            self._last[peer] = self._time()
            if peer in self._silent:
                self._silent.discard(peer)
                back = True
        if back and self.on_back is not None:
            self.on_back(peer)

    def check(self, now_s: float | None = None) -> set[int]:
        """Fire ``on_silent`` for newly silent peers; return the set of silent peers."""
        now = self._time() if now_s is None else now_s
        newly: list[int] = []
        with self._lock:
            for peer, last in sorted(self._last.items()):  # deterministic order
                if peer not in self._silent and now - last > self._timeout[peer]:
                    self._silent.add(peer)
                    newly.append(peer)
            silent = set(self._silent)
        for peer in newly:  # outside the lock: callbacks may kick/watch
            self.on_silent(peer)
        return silent

    @property
    def silent(self) -> frozenset[int]:
        """Peers currently silent."""
        with self._lock:
            return frozenset(self._silent)


class WatchdogThread:
    """Calls ``check()`` on each watchdog every ``interval_s`` until :meth:`stop`."""

    def __init__(self, watchdogs: Iterable[_Checkable], interval_s: float = 0.01) -> None:
        self.watchdogs = list(watchdogs)
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="watchdogs", daemon=True)

    def start(self) -> WatchdogThread:
        """Start checking; returns self."""
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            for wd in self.watchdogs:
                try:
                    wd.check()
                except Exception:  # a broken callback must not end the watching
                    log.exception("watchdog %r: check failed", wd)

    def stop(self) -> None:
        """Stop and join the thread (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> WatchdogThread:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
