"""FrameHub: local fan-out order, no self-delivery, re-entrancy, taps, bus in and out."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.bus_loss import BUS_LOSS_S, RecvFailures
from hil.canopen.hub import RX, TX, FrameHub
from hil.canopen.loop import EmulationLoop


def _channel() -> str:
    return f"hub-test-{uuid.uuid4().hex}"


def _frame(cob_id: int, data: bytes = b"", **kw: object) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, **kw)


@pytest.fixture
def hub(loop: EmulationLoop, channel: str) -> FrameHub:
    return loop.add_hub("test", can.Bus(interface="virtual", channel=channel), own_bus=True)


@pytest.fixture
def ext(channel: str) -> Iterator[can.BusABC]:
    """A second python-can instance on the hub's channel: 'the rest of the bus'."""
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def _recv_all(bus: can.BusABC, n: int, timeout: float = 1.0) -> list[can.Message]:
    out = []
    for _ in range(n):
        msg = bus.recv(timeout)
        assert msg is not None, f"only {len(out)} of {n} frames arrived"
        out.append(msg)
    return out


def test_local_fan_out_runs_handlers_in_subscription_order(hub: FrameHub) -> None:
    calls: list[str] = []
    for name in ("a", "b", "c"):
        hub.subscribe(0x181, lambda m, name=name: calls.append(name), owner=name)
    hub.subscribe(0x181, lambda m: calls.append("anonymous"))
    hub.subscribe(0x182, lambda m: calls.append("other cob"))
    hub.send(_frame(0x181, b"\x01"), sender="x")
    assert calls == ["a", "b", "c", "anonymous"]


def test_a_node_never_receives_its_own_frames(hub: FrameHub) -> None:
    got: dict[str, int] = {"n1": 0, "n2": 0, "none": 0}
    hub.subscribe(0x181, lambda m: got.__setitem__("n1", got["n1"] + 1), owner="n1")
    hub.subscribe(0x181, lambda m: got.__setitem__("n2", got["n2"] + 1), owner="n2")
    hub.subscribe(0x181, lambda m: got.__setitem__("none", got["none"] + 1))
    hub.send(_frame(0x181), sender="n1")
    assert got == {"n1": 0, "n2": 1, "none": 1}
    hub.send(_frame(0x181))  # anonymous sender: everybody
    assert got == {"n1": 1, "n2": 2, "none": 2}


def test_reentrant_sends_are_delivered_after_the_current_frame_everywhere(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    order: list[tuple[str, int]] = []
    hub.add_tap(lambda m, d: order.append(("tap", m.arbitration_id)))
    hub.subscribe(0x080, lambda m: hub.send(_frame(0x181, b"\x01"), sender="r1"), owner="r1")
    hub.subscribe(0x080, lambda m: order.append(("r2 got", m.arbitration_id)), owner="r2")
    hub.subscribe(0x080, lambda m: hub.send(_frame(0x182, b"\x02"), sender="r2"), owner="r2")
    hub.subscribe(0x181, lambda m: hub.send(_frame(0x201, b"\x03"), sender="r2"), owner="r2")
    hub.subscribe(0x201, lambda m: order.append(("r1 got", m.arbitration_id)), owner="r1")
    hub.send(_frame(0x080), sender="sync")
    assert order == [
        ("tap", 0x080),
        ("r2 got", 0x080),  # every SYNC handler runs before any response is dispatched
        ("tap", 0x181),
        ("tap", 0x182),
        ("tap", 0x201),
        ("r1 got", 0x201),
    ]
    assert [m.arbitration_id for m in _recv_all(ext, 4)] == [0x080, 0x181, 0x182, 0x201]


def test_taps_see_sent_and_received_frames_with_direction_and_bench_time(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    seen: list[tuple[int, str, float]] = []

    def tap(msg: can.Message, direction: str) -> None:
        seen.append((msg.arbitration_id, direction, msg.timestamp))

    hub.add_tap(tap)
    loop.advance_to(2_500)
    hub.send(_frame(0x181, b"\x01"), sender="n1")
    ext.send(_frame(0x201, b"\x02"))
    assert loop.run_until(lambda: len(seen) == 2)
    assert seen == [(0x181, TX, 0.0025), (0x201, RX, 0.0025)]
    hub.remove_tap(tap)
    hub.send(_frame(0x181), sender="n1")
    assert len(seen) == 2


def test_external_frames_reach_subscribers_in_the_loop_thread_in_order(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    got: list[tuple[int, bytes, str]] = []
    hub.subscribe(
        0x601,
        lambda m: got.append((m.arbitration_id, bytes(m.data), threading.current_thread().name)),
        owner="node1",
    )
    loop.start_realtime()
    try:
        for i in range(50):
            ext.send(_frame(0x601, bytes([i])))
        pause = threading.Event()
        for _ in range(200):
            if loop.call(lambda: len(got)) == 50:
                break
            pause.wait(0.005)
    finally:
        loop.stop()
    assert [d for _, d, _ in got] == [bytes([i]) for i in range(50)]
    assert {name for _, _, name in got} == {"emulation-loop"}
    assert hub.frames_rx == 50


def test_local_frames_go_out_on_the_bus(hub: FrameHub, ext: can.BusABC) -> None:
    for i in range(5):
        hub.send(_frame(0x181, bytes([i])), sender="n1")
    assert [bytes(m.data) for m in _recv_all(ext, 5)] == [bytes([i]) for i in range(5)]
    assert hub.frames_tx == 5


def test_sync_count_counts_local_and_external_syncs(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    hub.send(_frame(0x080), sender="producer")
    hub.send(_frame(0x080, b"\x05"), sender="producer")
    ext.send(_frame(0x080))
    ext.send(_frame(0x080, is_remote_frame=True))  # not a SYNC
    assert loop.run_until(lambda: hub.frames_rx == 2)
    assert hub.sync_count == 3


def test_sync_cob_id_is_configurable(loop: EmulationLoop) -> None:
    bus = can.Bus(interface="virtual", channel=_channel())
    hub = loop.add_hub("moved-sync", bus, own_bus=True, sync_cob_id=0x081, reader=False)
    hub.send(_frame(0x080))
    hub.send(_frame(0x081))
    assert hub.sync_count == 1


def test_handler_exceptions_are_recorded_and_the_fan_out_continues(
    loop: EmulationLoop, hub: FrameHub
) -> None:
    calls: list[str] = []

    def bad(msg: can.Message) -> None:
        raise ValueError("node bug")

    hub.subscribe(0x181, bad)
    hub.subscribe(0x181, lambda m: calls.append("after"))
    hub.add_tap(lambda m, d: 1 / 0)
    hub.send(_frame(0x181))
    assert calls == ["after"]
    assert [type(e.exc) for e in loop.errors] == [ZeroDivisionError, ValueError]
    assert "node bug" in loop.errors[1].traceback


def test_send_on_a_dead_bus_is_counted_not_raised(loop: EmulationLoop) -> None:
    bus = can.Bus(interface="virtual", channel=_channel())
    hub = loop.add_hub("dead", bus, own_bus=True, reader=False)
    got: list[int] = []
    hub.subscribe(0x181, lambda m: got.append(1))
    bus.shutdown()
    hub.send(_frame(0x181))
    assert hub.send_errors == 1 and got == [1]


def test_error_frames_are_counted_and_reach_taps_only(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    taps: list[bool] = []
    subs: list[can.Message] = []
    hub.add_tap(lambda m, d: taps.append(m.is_error_frame))
    hub.subscribe(0x000, subs.append)
    ext.send(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False))
    ext.send(_frame(0x000, b"\x01\x00"))
    assert loop.run_until(lambda: len(taps) == 2)
    assert taps == [True, False] and len(subs) == 1 and hub.error_frames == 1


def test_subscribe_and_unsubscribe_inside_a_handler_take_effect_next_frame(
    hub: FrameHub,
) -> None:
    calls: list[str] = []

    def first(msg: can.Message) -> None:
        calls.append("first")
        hub.unsubscribe(sub)
        hub.subscribe(0x181, lambda m: calls.append("late"))

    sub = hub.subscribe(0x181, first)
    hub.subscribe(0x181, lambda m: calls.append("second"))
    hub.send(_frame(0x181))
    hub.send(_frame(0x181))
    assert calls == ["first", "second", "second", "late"]
    hub.unsubscribe(sub)  # idempotent


def test_extended_ids_do_not_collide_with_cob_ids(hub: FrameHub) -> None:
    std: list[int] = []
    ext_ids: list[int] = []
    hub.subscribe(0x181, lambda m: std.append(m.arbitration_id))
    hub.subscribe(0x181, lambda m: ext_ids.append(m.arbitration_id), extended=True)
    hub.send(can.Message(arbitration_id=0x181, is_extended_id=True))
    hub.send(_frame(0x181))
    assert std == [0x181] and ext_ids == [0x181]


def test_reader_thread_stops_on_close(channel: str) -> None:
    before = set(threading.enumerate())
    loop = EmulationLoop()
    hub = loop.add_hub("r", can.Bus(interface="virtual", channel=channel), own_bus=True)
    assert hub.reader_alive
    assert any(t.name == "hub-reader-r" for t in threading.enumerate())
    loop.close()
    assert not hub.reader_alive
    assert set(threading.enumerate()) <= before
    loop.close()  # idempotent


def test_frames_queued_while_idle_are_dispatched_when_the_loop_runs(
    loop: EmulationLoop, hub: FrameHub, ext: can.BusABC
) -> None:
    got: list[int] = []
    hub.subscribe(0x201, lambda m: got.append(m.data[0]))
    for i in range(3):
        ext.send(_frame(0x201, bytes([i])))
    for _ in range(100):
        if loop.inbox.qsize() == 3:
            break
        threading.Event().wait(0.005)
    assert got == []  # nothing runs behind the loop's back
    loop.advance_to(0)
    assert got == [0, 1, 2]


class _FlakyBus:
    """A bus whose recv fails a few times, then delivers one frame, then stays quiet."""

    def __init__(self) -> None:
        self.calls = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        if self.calls <= 3:
            raise can.CanOperationError("controller hiccup")
        if self.calls == 4:
            return _frame(0x181, b"\x01")
        threading.Event().wait(timeout or 0)
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def shutdown(self) -> None:
        pass


def test_bus_errors_are_counted_and_the_reader_keeps_reading(loop: EmulationLoop) -> None:
    hub = loop.add_hub("flaky", _FlakyBus())  # type: ignore[arg-type]
    got: list[can.Message] = []
    hub.subscribe(0x181, got.append)
    assert loop.run_until(lambda: bool(got), timeout_s=2.0)
    assert hub.bus_errors == 3 and hub.reader_alive
    assert hub.bus_lost is None  # hiccups, not a lost bus


class _GoneBus(_FlakyBus):
    """A bus whose every recv fails (a bridge that went away)."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        raise can.CanOperationError("Socket closed unexpectedly")


def test_a_bus_whose_recv_keeps_failing_is_lost(loop: EmulationLoop) -> None:
    hub = loop.add_hub("gone", _GoneBus())  # type: ignore[arg-type]
    start = time.monotonic()
    deadline = start + 10.0
    while hub.bus_lost is None and time.monotonic() < deadline:  # the reader thread sets it
        time.sleep(0.01)
    assert hub.bus_lost is not None
    assert time.monotonic() - start >= BUS_LOSS_S  # only once the failures have lasted
    assert hub.bus_lost.startswith("receive failing for ")
    assert hub.bus_lost.endswith("CanOperationError: Socket closed unexpectedly")
    assert hub.reader_alive  # it keeps reading (the owner decides), without spinning
    assert hub.bus_errors < (time.monotonic() - start) / 0.01 + 10


@given(st.lists(st.floats(0.0, 0.3), min_size=1, max_size=40), st.integers(0, 39))
def test_recv_failures_are_lost_only_after_a_run_of_bus_loss_s(gaps: list[float],
                                                               ok_at: int) -> None:
    """Failures at the given gaps, one success at index `ok_at`: lost exactly when a run
    of failures with no success in between has lasted BUS_LOSS_S."""
    now = [0.0]
    failures = RecvFailures(clock=lambda: now[0])
    run_start: float | None = None
    expected: str | None = None
    for i, gap in enumerate(gaps):
        now[0] += gap
        if i == ok_at:
            failures.ok()
            run_start = None
            continue
        run_start = now[0] if run_start is None else run_start
        got = failures.failed(OSError(5, "I/O error"))
        if expected is None and now[0] - run_start >= BUS_LOSS_S:
            expected = got
            assert got is not None and got.endswith("OSError: [Errno 5] I/O error")
        assert (got is None) == (expected is None)
