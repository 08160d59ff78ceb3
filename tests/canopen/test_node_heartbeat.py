"""Heartbeat producer (0x1017) and consumer (0x1016) of EmulatedNode, seen by canopen."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator

import pytest
from canopen.sdo.exceptions import SdoAbortedError
from node_rig import NODE_ID, ManualRig, MasterRig, wait_emcy, wait_for

from hil.canopen.nmt import NmtState
from hil.canopen.node import EmulatedNode

HB = 0x700 + NODE_ID
EMCY = 0x80 + NODE_ID
PEER = 1


class Watcher(EmulatedNode):
    """Records on_heartbeat_lost calls."""

    lost: list[int]

    def on_heartbeat_lost(self, node_id: int) -> None:
        self.lost = [*getattr(self, "lost", []), node_id]


@pytest.fixture
def rig() -> Iterator[MasterRig]:
    r = MasterRig(Watcher, tag="hb")
    r.boot()
    yield r
    r.close()


def beats(rig: MasterRig, since: int = 0) -> list[float]:
    """Bench timestamps (s) of the heartbeats the master received (boot-up excluded)."""
    return [
        m.timestamp
        for m in rig.recorder.snapshot()[since:]
        if m.arbitration_id == HB and bytes(m.data) != b"\x00"
    ]


def test_heartbeat_period_from_frame_timestamps(rig: MasterRig) -> None:
    rig.remote.sdo[0x1017].raw = 25
    wall0 = time.monotonic()
    wait_for(lambda: len(beats(rig)) >= 8, 3.0)
    wall = time.monotonic() - wall0
    stamps = beats(rig)[:8]
    gaps = {round((b - a) * 1e6) for a, b in itertools.pairwise(stamps)}
    assert gaps == {25_000}  # bench time is exact
    assert 0.15 < wall < 1.0  # and it follows the wall clock in real-time mode
    assert rig.remote.nmt.state == "PRE-OPERATIONAL"


def test_producer_time_change_takes_effect_at_once(rig: MasterRig) -> None:
    rig.remote.sdo[0x1017].raw = 500
    since = len(rig.sent)
    rig.remote.sdo[0x1017].raw = 10  # the next beat is 10 ms after this write, not 500
    wait_for(lambda: len(rig.sent_on(HB, since)) >= 3, 1.0)
    write_done = rig.sent_on(0x580 + NODE_ID, since)[0]  # the answer leaves at the write
    stamps = [m.timestamp for m in rig.sent_on(HB, since)]
    assert [round((t - write_done.timestamp) * 1e6) for t in stamps[:3]] == [
        10_000,
        20_000,
        30_000,
    ]
    rig.remote.sdo[0x1017].raw = 0  # 0 disables
    count = len(rig.recorder.snapshot())
    time.sleep(0.1)
    assert beats(rig, count) == []


def test_silence_heartbeat_fault(rig: MasterRig) -> None:
    rig.remote.sdo[0x1017].raw = 10
    rig.remote.nmt.wait_for_heartbeat(1)
    rig.call(lambda: rig.node.silence_heartbeat(True))
    count = len(rig.recorder.snapshot())
    time.sleep(0.1)
    assert beats(rig, count) == []
    assert rig.remote.sdo[0x1017].raw == 10  # the node itself is alive
    rig.call(lambda: rig.node.silence_heartbeat(False))
    rig.remote.nmt.wait_for_heartbeat(1)


def send_peer_heartbeats(rig: MasterRig, count: int, period_s: float = 0.01) -> None:
    for _ in range(count):
        rig.net.send_message(0x700 + PEER, b"\x05")
        time.sleep(period_s)


def test_consumer_loss_gives_emcy_8130_and_recovery_resets_it(rig: MasterRig) -> None:
    rig.remote.sdo[0x1016][1].raw = (PEER << 16) | 60
    send_peer_heartbeats(rig, 5)
    emcy = wait_emcy(rig.remote, 0x8130)
    assert emcy.register == 0x11  # generic + communication
    assert emcy.data[:1] == bytes((PEER,))
    wait_for(lambda: getattr(rig.node, "lost", None) == [PEER])  # hook runs after the EMCY
    assert rig.remote.sdo[0x1001].raw == 0x11
    assert rig.remote.sdo[0x1003][0].raw == 1
    assert rig.remote.sdo[0x1003][1].raw & 0xFFFF == 0x8130
    rig.net.send_message(0x700 + PEER, b"\x05")  # the peer is back
    wait_for(lambda: rig.remote.emcy.log[-1].code == 0x0000)
    assert rig.remote.emcy.active == []
    assert rig.remote.sdo[0x1001].raw == 0


def test_consumer_starts_only_on_the_first_heartbeat(rig: MasterRig) -> None:
    rig.remote.sdo[0x1016][2].raw = (PEER << 16) | 20
    time.sleep(0.1)
    assert rig.sent_on(EMCY) == []
    send_peer_heartbeats(rig, 1)
    wait_emcy(rig.remote, 0x8130)


def test_duplicate_consumer_entry_is_refused(rig: MasterRig) -> None:
    rig.remote.sdo[0x1016][1].raw = (PEER << 16) | 100
    with pytest.raises(SdoAbortedError) as err:
        rig.remote.sdo[0x1016][3].raw = (PEER << 16) | 200
    assert err.value.code == 0x06040043
    rig.remote.sdo[0x1016][3].raw = (PEER << 16)  # time 0: unused entry, allowed
    rig.remote.sdo[0x1016][1].raw = (PEER << 16) | 150  # rewriting the same entry is fine


def test_consumer_deadline_is_exact_in_bench_time() -> None:
    rig = ManualRig(tag="hbm")
    try:
        node = rig.node
        node.power_on()
        node.write(0x1016, 1, ((PEER << 16) | 50).to_bytes(4, "little"))
        rig.advance(1_000)
        rig.inject(0x700 + PEER, b"\x7f")  # first heartbeat at 1 ms: watch starts
        assert rig.advance(30_000) == []
        rig.inject(0x700 + PEER, b"\x7f")  # at 31 ms: deadline moves to 81 ms
        assert rig.advance(49_999) == []
        out = rig.advance(1)
        assert [(m.arbitration_id, m.data[:3].hex()) for m in out] == [(EMCY, "308111")]
        assert rig.advance(500_000) == []  # lost once, not again and again
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("behaviour", "after"),
    [(0, NmtState.PRE_OPERATIONAL), (1, NmtState.OPERATIONAL), (2, NmtState.STOPPED)],
)
def test_error_behaviour_1029_on_heartbeat_loss(behaviour: int, after: NmtState) -> None:
    rig = ManualRig(tag="hb1029")
    try:
        node = rig.node
        node.power_on()
        node.write(0x1029, 1, bytes((behaviour,)))
        node.write(0x1016, 1, ((PEER << 16) | 20).to_bytes(4, "little"))
        rig.nmt(0x01)
        rig.inject(0x700 + PEER, b"\x05")
        out = rig.advance(20_000)
        assert [m.arbitration_id for m in out] == [EMCY]
        assert node.state is after
    finally:
        rig.close()
