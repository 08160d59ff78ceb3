"""EmulationLoop: call/call_soon, real-time pacing, lockstep waits, time-outs, determinism."""

from __future__ import annotations

import logging
import threading
import time
import uuid

import can
import pytest

from hil.canopen.faults import FaultInjector, FaultRule
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop, ExpectedResponses

PERIOD_US = 10_000


def _channel() -> str:
    return f"loop-test-{uuid.uuid4().hex}"


def _frame(cob_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


@pytest.fixture
def hub(loop: EmulationLoop, channel: str) -> FrameHub:
    return loop.add_hub("host", can.Bus(interface="virtual", channel=channel), own_bus=True)


def _sync_producer(loop: EmulationLoop, hub: FrameHub, period_us: int = PERIOD_US) -> None:
    counter = [0]

    def tick() -> None:
        counter[0] = counter[0] % 240 + 1
        hub.send(_frame(0x080, bytes([counter[0]])), sender="sync-producer")

    loop.clock.call_every(period_us, tick, name="sync")


def _responder(hub: FrameHub, node_id: int) -> None:
    """A fake device: on every SYNC it sends TPDO1 with the SYNC counter."""
    name = f"n{node_id}"

    def on_sync(msg: can.Message) -> None:
        hub.send(_frame(0x180 + node_id, bytes([node_id, *msg.data])), sender=name)

    hub.subscribe(0x080, on_sync, owner=name)


# -- call / call_soon ---------------------------------------------------------------------------


def test_call_runs_in_the_loop_thread_and_returns_or_raises(loop: EmulationLoop) -> None:
    loop.start_realtime()
    try:
        assert loop.call(lambda: threading.current_thread().name) == "emulation-loop"
        with pytest.raises(KeyError, match="nope"):
            loop.call(lambda: {}["nope"])
        assert loop.errors == []  # call()'s exceptions belong to the caller
    finally:
        loop.stop()
    assert not loop.running


def test_call_while_idle_runs_inline(loop: EmulationLoop) -> None:
    assert loop.call(lambda: threading.current_thread() is threading.main_thread())
    assert loop.call(lambda: loop.call(lambda: 42)) == 42  # nested: no deadlock


def test_call_soon_runs_later_and_its_errors_are_recorded(loop: EmulationLoop) -> None:
    done = threading.Event()
    loop.call_soon(lambda: 1 / 0)
    loop.call_soon(done.set)
    assert not done.is_set()
    loop.start_realtime()
    try:
        assert done.wait(1.0)
    finally:
        loop.stop()
    assert [type(e.exc) for e in loop.errors] == [ZeroDivisionError]


def test_a_call_queued_as_the_loop_stops_is_still_answered(loop: EmulationLoop) -> None:
    loop.start_realtime()
    results: list[int] = []
    caller = threading.Thread(target=lambda: results.append(loop.call(lambda: 7)))
    caller.start()
    loop.stop()
    caller.join(2.0)
    assert results == [7]


# -- real time ---------------------------------------------------------------------------------


def test_realtime_timers_fire_on_time_at_exact_bench_times(loop: EmulationLoop) -> None:
    fired: list[tuple[int, int]] = []
    loop.clock.call_every(
        PERIOD_US, lambda: fired.append((loop.clock.now_us, time.perf_counter_ns()))
    )
    t0 = time.perf_counter_ns()
    loop.start_realtime()
    time.sleep(0.5)
    loop.stop()
    # At most one firing per elapsed period (never ahead of the wall clock); at least a few
    # even on a loaded machine. Timing quality is measured by bench/timebase.py, not here.
    assert 5 <= len(fired) <= 51
    assert all(b == (k + 1) * PERIOD_US for k, (b, _) in enumerate(fired))
    lateness_ms = [((w - t0) / 1e6) - b / 1e3 for b, w in fired]
    assert min(lateness_ms) >= 0  # never early (t0 was taken before the loop's own start)
    assert loop.errors == []


def test_realtime_dispatches_external_frames_promptly(
    loop: EmulationLoop, hub: FrameHub, channel: str
) -> None:
    got = threading.Event()
    hub.subscribe(0x601, lambda m: got.set())
    ext = can.Bus(interface="virtual", channel=channel)
    try:
        loop.start_realtime()
        t0 = time.perf_counter()
        ext.send(_frame(0x601, b"\x40\x00\x10\x00"))
        assert got.wait(2.0)
        assert (
            time.perf_counter() - t0 < 0.4
        )  # well under the 0.5 s idle wait: woken by the frame, not by a poll
    finally:
        loop.stop()
        ext.shutdown()


def test_exceptions_in_timers_do_not_stop_the_loop(loop: EmulationLoop) -> None:
    ticks: list[int] = []

    def bad() -> None:
        raise RuntimeError("timer bug")

    loop.clock.call_at(1_000, bad)
    loop.clock.call_every(2_000, lambda: ticks.append(loop.clock.now_us))
    loop.advance_to(10_000)
    assert ticks == [2_000, 4_000, 6_000, 8_000, 10_000]
    assert len(loop.errors) == 1 and "timer bug" in loop.errors[0].traceback


def test_two_drivers_at_once_are_refused(loop: EmulationLoop, hub: FrameHub) -> None:
    loop.start_realtime()
    try:
        with pytest.raises(RuntimeError):
            loop.start_realtime()
        with pytest.raises(RuntimeError):
            loop.run_lockstep(hub, ExpectedResponses(), cycles=1)
        with pytest.raises(RuntimeError):
            loop.advance_to(10**9)
    finally:
        loop.stop()


# -- lockstep ----------------------------------------------------------------------------------


def test_lockstep_in_process_responders(loop: EmulationLoop, hub: FrameHub) -> None:
    _sync_producer(loop, hub)
    for nid in (1, 2, 3):
        _responder(hub, nid)
    seen: list[int] = []
    hub.add_tap(lambda m, d: seen.append(m.arbitration_id))
    result = loop.run_lockstep(hub, ExpectedResponses({0x181, 0x182, 0x183}), cycles=100)
    assert result.cycles == 100 and result.timeouts == 0 and result.stopped_by == "cycles"
    assert result.bench_time_us == 100 * PERIOD_US == loop.clock.now_us
    assert seen == [0x080, 0x181, 0x182, 0x183] * 100
    assert loop.errors == []


def test_lockstep_waits_for_an_external_responder(loop: EmulationLoop, hub: FrameHub) -> None:
    """The responder answers each SYNC 20 ms late: SYNC n+1 still waits for answer n."""
    _sync_producer(loop, hub, period_us=1_000)
    ext = can.Bus(interface="virtual", channel=hub.bus.channel_id)
    stop = threading.Event()
    ext_log: list[int] = []

    def responder() -> None:
        while not stop.is_set():
            msg = ext.recv(0.05)
            if msg is None or msg.arbitration_id != 0x080:
                continue
            ext_log.append(0x080)
            time.sleep(0.02)
            ext.send(_frame(0x1A5, msg.data))
            ext_log.append(0x1A5)

    thread = threading.Thread(target=responder)
    thread.start()
    order: list[tuple[int, int]] = []
    hub.add_tap(lambda m, d: order.append((m.arbitration_id, loop.clock.now_us)))
    try:
        t0 = time.perf_counter()
        result = loop.run_lockstep(hub, ExpectedResponses({0x1A5}), cycles=10, timeout_s=2.0)
        wall = time.perf_counter() - t0
    finally:
        stop.set()
        thread.join()
        ext.shutdown()
    assert result.timeouts == 0 and result.cycles == 10
    assert [cob for cob, _ in order] == [0x080, 0x1A5] * 10
    # each answer is dispatched at the bench time of its SYNC: bench time waited for it
    assert [t for _, t in order] == [t for k in range(1, 11) for t in (k * 1_000,) * 2]
    assert wall >= 10 * 0.02
    assert ext_log == [0x080, 0x1A5] * 10


def test_a_missing_response_times_out_is_counted_and_logged(
    loop: EmulationLoop, hub: FrameHub, caplog: pytest.LogCaptureFixture
) -> None:
    _sync_producer(loop, hub)
    _responder(hub, 1)
    caplog.set_level(logging.WARNING, logger="hil.canopen.loop")
    missing_pred = lambda m: m.arbitration_id == 0x3FF  # noqa: E731 - named for the log
    expected = ExpectedResponses({0x181, 0x1FF}, predicates=[missing_pred])
    t0 = time.perf_counter()
    result = loop.run_lockstep(hub, expected, cycles=3, timeout_s=0.05)
    assert time.perf_counter() - t0 >= 3 * 0.05
    assert result.timeouts == 3 and loop.lockstep_timeouts == 3 and result.cycles == 3
    assert result.missing[0] == ["0x1FF", "<lambda>"]
    assert sum("0x1FF" in r.getMessage() for r in caplog.records) == 3


def test_lockstep_until_and_idle(loop: EmulationLoop, hub: FrameHub) -> None:
    _sync_producer(loop, hub)
    result = loop.run_lockstep(hub, ExpectedResponses(), until=lambda: hub.sync_count >= 5)
    assert result.stopped_by == "until" and result.cycles == 5
    loop.clock._heap.clear()  # nothing armed any more
    result = loop.run_lockstep(hub, ExpectedResponses(), timeout_s=0.02)
    assert result.stopped_by == "idle"


def test_threaded_lockstep_stop_and_calls_from_outside(loop: EmulationLoop, hub: FrameHub) -> None:
    _sync_producer(loop, hub)
    _responder(hub, 7)
    fut = loop.start_lockstep(hub, ExpectedResponses({0x187}))
    assert loop.call(lambda: threading.current_thread().name) == "emulation-loop"
    time.sleep(0.05)
    loop.stop()
    result = fut.result(1.0)
    assert result.stopped_by == "stopped" and result.cycles > 10 and result.timeouts == 0
    fut = loop.start_lockstep(hub, ExpectedResponses({0x187}), cycles=20)
    assert fut.result(2.0).cycles == 20
    loop.stop()
    assert loop.errors == []


def _run_bench(seed: int) -> list[tuple[float, int, bytes]]:
    """A small bench (SYNC, 4 responders, odd heartbeat, random drops) run in lockstep."""
    with EmulationLoop() as loop:
        hub = loop.add_hub("host", can.Bus(interface="virtual", channel=_channel()), own_bus=True)
        _sync_producer(loop, hub)
        for nid in range(1, 5):
            _responder(hub, nid)
        loop.clock.call_every(
            3_333, lambda: hub.send(_frame(0x705, b"\x05"), sender="n5"), name="hb"
        )
        faults = FaultInjector(hub, rng_seed=seed)
        faults.add(FaultRule("drop", match={"TPDO"}, probability=0.1))
        frames: list[tuple[float, int, bytes]] = []
        hub.add_tap(lambda m, d: frames.append((m.timestamp, m.arbitration_id, bytes(m.data))))
        loop.run_lockstep(hub, ExpectedResponses(), cycles=200)
        assert loop.errors == []
        return frames


def test_lockstep_is_deterministic() -> None:
    first, second = _run_bench(seed=3), _run_bench(seed=3)
    assert first == second and len(first) > 800
    assert _run_bench(seed=4) != first
