"""Wall-clock watchdogs for SYNC loss and silent peers (fake time, plus the thread)."""

from __future__ import annotations

import threading

from hil.canopen.watchdog import PeerSilenceWatchdog, SyncLossWatchdog, WatchdogThread


class _FakeTime:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_sync_loss_fires_once_after_the_timeout_and_rearms() -> None:
    now = _FakeTime()
    events: list[str] = []
    wd = SyncLossWatchdog(
        0.05,
        lambda: events.append("lost"),
        on_restored=lambda: events.append("back"),
        time_fn=now,
    )
    now.t += 10
    assert not wd.check()  # never kicked: not armed
    wd.kick()
    now.t += 0.04
    assert not wd.check()
    now.t += 0.02
    assert wd.check() and wd.check()
    assert events == ["lost"]
    wd.kick()
    assert events == ["lost", "back"] and not wd.lost and wd.losses == 1


def test_peer_silence_per_peer_timeouts() -> None:
    now = _FakeTime()
    events: list[tuple[str, int]] = []
    wd = PeerSilenceWatchdog(
        lambda p: events.append(("silent", p)),
        on_back=lambda p: events.append(("back", p)),
        time_fn=now,
    )
    wd.watch(1, 0.1)
    wd.watch(2, 0.3)
    wd.watch(3, 0.1, armed=True)
    wd.kick(1)
    wd.kick(2)
    wd.kick(99)  # not watched: ignored
    now.t += 0.2
    assert wd.check() == {1, 3}
    assert wd.check() == {1, 3}  # once per silence
    now.t += 0.2
    assert wd.check() == {1, 2, 3}
    wd.kick(1)
    assert wd.silent == frozenset({2, 3})
    wd.unwatch(3)
    assert events == [("silent", 1), ("silent", 3), ("silent", 2), ("back", 1)]  # by peer id


def test_watchdog_thread_checks_and_stops() -> None:
    lost = threading.Event()
    wd = SyncLossWatchdog(0.02, lost.set, armed=True)
    with WatchdogThread([wd], interval_s=0.005) as thread:
        assert lost.wait(1.0)
    assert not thread._thread.is_alive()
