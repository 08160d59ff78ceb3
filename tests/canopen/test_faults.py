"""Frame-level faults (drop, delay, corrupt), seeded reproducibility, the fault record."""

from __future__ import annotations

import threading
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.canopen.faults import (
    EMCY,
    HB,
    NMT,
    OTHER,
    RPDO,
    SDO,
    SYNC,
    TIME,
    TPDO,
    FaultInjector,
    FaultRecord,
    FaultRule,
    frame_kind,
)
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop


def _frame(cob_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


@pytest.fixture
def hub(loop: EmulationLoop, channel: str) -> FrameHub:
    bus = can.Bus(interface="virtual", channel=channel)
    return loop.add_hub("host", bus, own_bus=True, reader=False)


@pytest.fixture
def seen(hub: FrameHub) -> list[tuple[int, int, bytes]]:
    """(bench µs, COB-ID, data) of every frame that made it onto the hub."""
    out: list[tuple[int, int, bytes]] = []
    hub.add_tap(
        lambda m, d: out.append((round(m.timestamp * 1e6), m.arbitration_id, bytes(m.data)))
    )
    return out


@pytest.mark.parametrize(
    ("cob_id", "kind"),
    [
        (0x000, NMT),
        (0x080, SYNC),
        (0x081, EMCY),
        (0x0FF, EMCY),
        (0x100, TIME),
        (0x181, TPDO),
        (0x28B, TPDO),
        (0x3FF, TPDO),
        (0x494, TPDO),
        (0x201, RPDO),
        (0x30B, RPDO),
        (0x47F, RPDO),
        (0x515, RPDO),
        (0x58B, SDO),
        (0x60B, SDO),
        (0x701, HB),
        (0x77F, HB),
        (0x180, OTHER),
        (0x580, OTHER),
        (0x7E5, OTHER),
    ],
)
def test_frame_kind_follows_the_predefined_connection_set(cob_id: int, kind: str) -> None:
    assert frame_kind(cob_id) == kind


def test_extended_ids_are_other() -> None:
    assert frame_kind(0x181, extended=True) == OTHER


def test_drop_by_kind_with_count(hub: FrameHub, seen: list) -> None:
    faults = FaultInjector(hub)
    handle = faults.add(FaultRule("drop", match={"TPDO"}, count=2))
    for i in range(4):
        hub.send(_frame(0x181, bytes([i])), sender="n1")
        hub.send(_frame(0x701, b"\x05"), sender="n1")
    assert [(c, d) for _, c, d in seen] == [
        (0x701, b"\x05"),
        (0x701, b"\x05"),
        (0x181, b"\x02"),
        (0x701, b"\x05"),
        (0x181, b"\x03"),
        (0x701, b"\x05"),
    ]
    assert handle.exhausted and handle.fired == 2 and faults.rules == ()
    assert hub._filters == ()  # no rule left: the send path has no filter at all
    assert [r.kind for r in faults.records] == ["drop", "drop"]
    assert faults.records[0].detail == "TPDO 0x181 [00]"


def test_drop_by_cob_id_only_for_one_sender(hub: FrameHub, seen: list) -> None:
    faults = FaultInjector(hub)
    faults.add(FaultRule("drop", match={0x182}), sender="n2")
    hub.send(_frame(0x182, b"\x01"), sender="n2")
    hub.send(_frame(0x182, b"\x02"), sender="impostor")
    hub.send(_frame(0x181, b"\x03"), sender="n2")
    assert [d for _, _, d in seen] == [b"\x02", b"\x03"]
    assert faults.records[0].node == "n2"


def test_dropped_frames_never_reach_local_nodes_nor_the_bus(hub: FrameHub) -> None:
    ext = can.Bus(interface="virtual", channel=hub.bus.channel_id)
    try:
        got: list[int] = []
        hub.subscribe(0x080, lambda m: got.append(1), owner="drive")
        faults = FaultInjector(hub)
        faults.add(FaultRule("drop", match={"SYNC"}, count=1))
        hub.send(_frame(0x080), sender="maestro")
        hub.send(_frame(0x080), sender="maestro")
        assert got == [1] and hub.sync_count == 1
        assert ext.recv(0.5) is not None and ext.recv(0.05) is None
    finally:
        ext.shutdown()


def test_delay_holds_a_frame_in_bench_time_and_lets_others_overtake(
    loop: EmulationLoop, hub: FrameHub, seen: list
) -> None:
    faults = FaultInjector(hub)
    faults.add(FaultRule("delay", match={"EMCY"}, delay_us=1_500))
    loop.advance_to(1_000)
    original = _frame(0x081, b"\x11\x86\x00\x00\x00\x00\x00\x00")
    hub.send(original, sender="n1")
    hub.send(_frame(0x181, b"\x01"), sender="n1")
    assert [c for _, c, _ in seen] == [0x181]
    loop.advance_to(2_499)
    assert len(seen) == 1
    loop.advance_to(3_000)
    assert seen == [(1_000, 0x181, b"\x01"), (2_500, 0x081, bytes(original.data))]
    assert faults.records[0] == FaultRecord(
        0, 1_000, "n1", "delay", "EMCY 0x081 [11 86 00 00 00 00 00 00] +1500 µs"
    )


def test_corrupt_with_a_mask_and_with_random_bits(hub: FrameHub, seen: list) -> None:
    faults = FaultInjector(hub, rng_seed=1)
    mask = faults.add(FaultRule("corrupt", match={0x181}, xor=b"\xff\x00\x01", count=1))
    original = _frame(0x181, b"\x00\x00\x00\x00")
    hub.send(original, sender="n1")
    assert seen[-1][2] == b"\xff\x00\x01\x00"
    assert bytes(original.data) == b"\x00\x00\x00\x00"  # the sender's frame is untouched
    assert mask.exhausted
    faults.add(FaultRule("corrupt", match={"RPDO"}, bits=3))
    hub.send(_frame(0x201, bytes(8)), sender="n1")
    flipped = int.from_bytes(seen[-1][2], "little")
    assert bin(flipped).count("1") == 3
    hub.send(_frame(0x201), sender="n1")  # no data: nothing to corrupt, passes untouched
    assert seen[-1][1:] == (0x201, b"")
    assert [r.kind for r in faults.records] == ["corrupt", "corrupt"]
    assert faults.records[0].detail.endswith("-> [ff 00 01 00]")


def _drop_pattern(seed: int, rule_seed: int | None = None, n: int = 400) -> list[int]:
    """Indices of the heartbeats a 25 % drop rule removed."""
    with EmulationLoop() as loop:
        bus = can.Bus(interface="virtual", channel=f"fault-test-{uuid.uuid4().hex}")
        hub = loop.add_hub("h", bus, own_bus=True, reader=False)
        faults = FaultInjector(hub, rng_seed=seed)
        faults.add(FaultRule("drop", match={"HB"}, probability=0.25, seed=rule_seed))
        passed: set[int] = set()
        hub.subscribe(0x701, lambda m: passed.add(int.from_bytes(m.data, "little")))
        for i in range(n):
            hub.send(_frame(0x181, b"\x00"), sender="n1")  # not matched: draws nothing
            hub.send(_frame(0x701, i.to_bytes(2, "little")), sender="n1")
        dropped = sorted(set(range(n)) - passed)
        assert len(dropped) == len(faults.records)
        return dropped


def test_probability_is_reproducible_with_a_seed() -> None:
    a, b = _drop_pattern(7), _drop_pattern(7)
    assert a == b
    assert 60 <= len(a) <= 140  # ≈ 25 % of 400
    assert _drop_pattern(8) != a
    # a rule's own seed overrides the injector's
    assert _drop_pattern(1, rule_seed=99) == _drop_pattern(2, rule_seed=99)


def _drops_by_cob(order: list[int], seed: int = 3) -> dict[int, list[int]]:
    """Which of each COB-ID's frames (by its own sequence number) a 30 % rule dropped, with
    the frames sent in ``order`` (a list of COB-IDs)."""
    with EmulationLoop() as loop:
        bus = can.Bus(interface="virtual", channel=f"fault-test-{uuid.uuid4().hex}")
        hub = loop.add_hub("h", bus, own_bus=True, reader=False)
        FaultInjector(hub, rng_seed=seed).add(FaultRule("drop", match={"HB", "TPDO"},
                                                        probability=0.3))
        passed: dict[int, set[int]] = {}
        for cob in set(order):
            hub.subscribe(cob, lambda m, c=cob: passed.setdefault(c, set()).add(
                int.from_bytes(m.data, "little")))
        sent: dict[int, int] = {}
        for cob in order:
            n = sent.get(cob, 0)
            sent[cob] = n + 1
            hub.send(_frame(cob, n.to_bytes(2, "little")), sender=f"n{cob}")
        return {cob: sorted(set(range(sent[cob])) - passed.get(cob, set())) for cob in sent}


@given(st.permutations([0x181] * 40 + [0x701] * 40 + [0x295] * 40))
@settings(max_examples=25, deadline=None)
def test_which_frames_drop_does_not_depend_on_how_nodes_interleave(order: list[int]) -> None:
    """A lockstep bench may send one node's frame before or after another's within a step,
    depending on the machine's speed: each COB-ID's drops must stay the same."""
    reference = _drops_by_cob(sorted(order))
    assert _drops_by_cob(order) == reference
    assert any(reference.values())


def test_count_and_probability_together(hub: FrameHub, seen: list) -> None:
    faults = FaultInjector(hub, rng_seed=5)
    handle = faults.add(FaultRule("drop", match={"TPDO"}, probability=0.5, count=3))
    for _ in range(100):
        hub.send(_frame(0x181, b"\x01"), sender="n1")
    assert handle.fired == 3 and len(seen) == 97


def test_records_carry_the_sync_cycle(loop: EmulationLoop, hub: FrameHub) -> None:
    loop.clock.call_every(10_000, lambda: hub.send(_frame(0x080), sender="sync"))
    loop.clock.call_every(10_000, lambda: hub.send(_frame(0x181, b"\x01"), sender="n1"))
    faults = FaultInjector(hub)
    faults.add(FaultRule("drop", match={0x181}))
    loop.advance_to(30_000)
    assert [(r.cycle, r.time_us) for r in faults.records] == [
        (1, 10_000),
        (2, 20_000),
        (3, 30_000),
    ]


def test_remove_restores_the_frames(hub: FrameHub, seen: list) -> None:
    faults = FaultInjector(hub)
    handle = faults.add(FaultRule("drop"))
    hub.send(_frame(0x181), sender="n1")
    faults.remove(handle)
    faults.remove(handle)
    hub.send(_frame(0x181), sender="n1")
    assert len(seen) == 1 and len(faults.records) == 1
    faults.add(FaultRule("drop", match={"SDO"}))
    faults.close()
    hub.send(_frame(0x58B, b"\x60"), sender="n11")
    assert len(seen) == 2


class _FakeNode:
    name = "drive11"

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict, str]] = []

    def silence_heartbeat(self, on: bool = True) -> None:
        self.calls.append(("silence_heartbeat", {"on": on}, threading.current_thread().name))

    def power_cycle(self) -> None:
        raise RuntimeError("not now")


def test_node_faults_run_in_the_loop_thread_and_are_recorded(
    loop: EmulationLoop, hub: FrameHub
) -> None:
    faults = FaultInjector(hub)
    node = _FakeNode()
    loop.advance_to(5_000)
    loop.start_realtime()
    try:
        faults.node_fault(node, "silence_heartbeat", on=True)
        with pytest.raises(RuntimeError, match="not now"):
            faults.node_fault(node, "power_cycle")
        with pytest.raises(AttributeError):
            faults.node_fault(node, "no_such_fault")
    finally:
        loop.stop()
    assert node.calls == [("silence_heartbeat", {"on": True}, "emulation-loop")]
    first, second = faults.records
    assert (first.node, first.kind, first.detail) == ("drive11", "silence_heartbeat", "on=True")
    assert first.time_us >= 5_000 and first.cycle == 0
    assert second.kind == "power_cycle" and "failed" in second.detail
    assert loop.errors == []


@pytest.mark.parametrize(
    "kwargs",
    [
        {"action": "explode"},
        {"action": "drop", "match": {"TPDO7"}},
        {"action": "drop", "match": {1.5}},
        {"action": "drop", "count": 0},
        {"action": "drop", "probability": 1.5},
        {"action": "delay"},
        {"action": "corrupt", "bits": 0},
    ],
)
def test_invalid_rules_are_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        FaultRule(**kwargs)


def test_record_is_open_to_node_level_fault_helpers(hub: FrameHub) -> None:
    faults = FaultInjector(hub)
    rec = faults.record("maestro_a", "bus_off", "duration_us=50000")
    assert faults.records == [rec] and rec.cycle == hub.sync_count
