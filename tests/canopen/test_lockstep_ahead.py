"""Lockstep running ahead (EmulationLoop.run_lockstep with ``next_sync``): while the other
side computes its answer to SYNC n, the loop runs the timers up to SYNC n+1 and then
``before_sync``; what they send waits until the answer is in (or goes out at once, after
them, when a delivery makes a node answer), and the answer is delivered at SYNC n+1's
bench time, right before it.

The rig: the hub on the bridge's attached bus, a python-can-remote client in a thread as
"the controller", a SYNC producer, a heartbeat between SYNCs, a TPDO per SYNC and an SDO
responder. The client answers every TPDO after 2 ms of wall clock (the loop has long
finished running ahead by then) and what has come by then, once with an SDO exchange first.
"""

from __future__ import annotations

import threading
import time

import can

from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import close_bus
from hil.canopen.clock import Timer
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop, ExpectedResponses
from tests.canopen.test_bridge import std, wait_until

PERIOD_US = 10_000
BEAT_US = 2_500  # four beats per cycle, at 1.25, 3.75, 6.25 and 8.75 ms into it
SYNC, TPDO, BEAT, ANSWER, SDO_RX, SDO_TX = 0x080, 0x185, 0x705, 0x201, 0x605, 0x585
CYCLES = 8
SDO_CYCLE = 3


class _Controller:
    """Answers each TPDO with ANSWER; in SDO_CYCLE first asks SDO_RX and waits for SDO_TX."""

    def __init__(self, client: can.BusABC) -> None:
        self.client = client
        self.received: list[int] = []
        self.before_answer: dict[int, list[int]] = {}  # cycle → frames since its SYNC
        self.sdo_wait: list[int] = []  # what came between the SDO request and its answer
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="test-controller")

    def _recv(self, timeout: float = 0.05) -> can.Message | None:
        msg = self.client.recv(timeout)
        if msg is not None:
            self.received.append(msg.arbitration_id)
        return msg

    def _run(self) -> None:
        cycle, since = 0, []
        while not self.stop.is_set():
            msg = self._recv()
            if msg is None:
                continue
            if msg.arbitration_id == SYNC:
                cycle, since = cycle + 1, []
            elif msg.arbitration_id == TPDO:
                time.sleep(0.002)
                while (more := self._recv(0.0)) is not None:  # whatever has come by now
                    since.append(more.arbitration_id)
                if cycle == SDO_CYCLE:
                    self.client.send(std(SDO_RX, b"\x40\x00\x10\x00"))
                    while (reply := self._recv()) is None or reply.arbitration_id != SDO_TX:
                        if reply is not None:
                            self.sdo_wait.append(reply.arbitration_id)
                self.before_answer[cycle] = list(since)
                self.client.send(std(ANSWER, bytes((cycle,))))
            else:
                since.append(msg.arbitration_id)


def _devices(loop: EmulationLoop, hub: FrameHub) -> Timer:
    """The devices of the rig; returns the SYNC timer (what the lockstep runs ahead to)."""
    sync = loop.clock.call_every(PERIOD_US, lambda: hub.send(std(SYNC), "producer"), name="sync")
    loop.clock.call_every(BEAT_US, lambda: hub.send(std(BEAT, b"\x05"), "n5"),
                          first_at_us=BEAT_US // 2, name="beat")
    hub.subscribe(SYNC, lambda m: hub.send(std(TPDO, b"\x01"), "n5"), owner="n5")
    hub.subscribe(SDO_RX, lambda m: hub.send(std(SDO_TX, b"\x60\x00\x10\x00"), "n5"),
                  owner="n5")
    return sync


def test_running_ahead_holds_a_cycles_frames_and_delivers_the_answer_before_the_next_sync(
) -> None:
    with LoopbackBridge() as bridge:
        loop = EmulationLoop()
        hub = loop.add_hub("host", bridge.open_attached_bus(), own_bus=True)
        client = bridge.open_remote_bus()
        sync = _devices(loop, hub)
        taps: list[tuple[int, int, str]] = []
        hub.add_tap(lambda m, d: taps.append((loop.clock.now_us, m.arbitration_id, d)))
        controller = _Controller(client)
        try:
            assert wait_until(lambda: bridge.client_count == 1)
            controller.thread.start()
            result = loop.run_lockstep(
                hub, ExpectedResponses({TPDO, ANSWER}), cycles=CYCLES, timeout_s=2.0,
                next_sync=lambda: sync,
                before_sync=lambda: taps.append((loop.clock.now_us, 0, "before_sync")))
            sent = [cob for _, cob, d in taps if d == "tx"]  # all written when it returns
            assert wait_until(lambda: len(controller.received) >= len(sent))
        finally:
            controller.stop.set()
            controller.thread.join()
            close_bus(client)
            loop.close()
    assert result.timeouts == 0 and result.cycles == CYCLES and loop.errors == []
    # Held: no beat of a cycle reached the controller before it answered that cycle.
    assert controller.before_answer == {k: [] for k in range(1, CYCLES + 1)}
    # The SDO answer went out at once, after the beats held before it (bus order).
    assert controller.sdo_wait == [BEAT] * 4
    # The controller saw exactly what the devices sent, in the order the hub sent it.
    assert controller.received == sent
    # Each answer (and the SDO request) is delivered at the next SYNC's time, right before it.
    for k in range(1, CYCLES + 1):
        at = [i for i, (_, cob, d) in enumerate(taps) if cob == ANSWER and d == "rx"][k - 1]
        t, _, _ = taps[at]
        assert t == (k + 1) * PERIOD_US
        assert k == CYCLES or taps[at + 1][:2] == ((k + 1) * PERIOD_US, SYNC)
    # before_sync ran once per cycle at the next SYNC's time, before the answer came in.
    for k in range(1, CYCLES + 1):
        at = [i for i, (_, _, d) in enumerate(taps) if d == "before_sync"][k - 1]
        assert taps[at][0] == (k + 1) * PERIOD_US
        assert all(cob != ANSWER or t < taps[at][0] for t, cob, _ in taps[:at])
        assert taps[at + 1][1] in (ANSWER, SDO_RX)
    sdo = next(t for t, cob, d in taps if cob == SDO_RX)
    assert sdo == (SDO_CYCLE + 1) * PERIOD_US
    # The beats kept their own times, all of them before the next SYNC's answer.
    beats = [t for t, cob, _ in taps if cob == BEAT]
    assert beats == list(range(BEAT_US // 2, beats[-1] + 1, BEAT_US))


def test_without_next_sync_the_answer_is_delivered_at_its_syncs_time() -> None:
    """The plain lockstep, for contrast: the clock waits at SYNC n for answer n."""
    with LoopbackBridge() as bridge:
        loop = EmulationLoop()
        hub = loop.add_hub("host", bridge.open_attached_bus(), own_bus=True)
        client = bridge.open_remote_bus()
        _devices(loop, hub)
        answers: list[int] = []
        hub.subscribe(ANSWER, lambda m: answers.append(loop.clock.now_us))
        controller = _Controller(client)
        try:
            assert wait_until(lambda: bridge.client_count == 1)
            controller.thread.start()
            result = loop.run_lockstep(hub, ExpectedResponses({TPDO, ANSWER}), cycles=4,
                                       timeout_s=2.0)
        finally:
            controller.stop.set()
            controller.thread.join()
            close_bus(client)
            loop.close()
    assert result.timeouts == 0
    assert answers == [k * PERIOD_US for k in range(1, 5)]


def test_an_answer_to_an_early_sync_waits_for_the_end_of_the_step() -> None:
    """The hub writes a SYNC as soon as it is dispatched; the producer still works on its
    own frame (here 30 ms of wall clock). The client answers the SYNC at once, so its answer
    reaches the bench during the step: it is still delivered at the next SYNC's time, as
    if the SYNC had gone out at the step's end (lockstep stays deterministic)."""
    with LoopbackBridge() as bridge:
        loop = EmulationLoop()
        hub = loop.add_hub("host", bridge.open_attached_bus(), own_bus=True)
        client = bridge.open_remote_bus()

        def produce() -> None:
            hub.send(std(SYNC), "producer")
            time.sleep(0.03)
            hub.send(std(TPDO, b"\x01"), "producer")

        sync = loop.clock.call_every(PERIOD_US, produce, name="sync")
        answers: list[int] = []
        hub.subscribe(ANSWER, lambda m: answers.append(loop.clock.now_us))
        stop = threading.Event()

        def answer_every_sync() -> None:
            while not stop.is_set():
                msg = client.recv(0.05)
                if msg is not None and msg.arbitration_id == SYNC:
                    client.send(std(ANSWER))

        thread = threading.Thread(target=answer_every_sync, name="test-client")
        try:
            assert wait_until(lambda: bridge.client_count == 1)
            thread.start()
            result = loop.run_lockstep(hub, ExpectedResponses({TPDO, ANSWER}), cycles=5,
                                       timeout_s=2.0, next_sync=lambda: sync)
        finally:
            stop.set()
            thread.join()
            close_bus(client)
            loop.close()
    assert result.timeouts == 0 and loop.errors == []
    assert answers == [(k + 1) * PERIOD_US for k in range(1, 6)]
