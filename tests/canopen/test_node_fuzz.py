"""Property: whatever frames arrive, in whatever NMT state, the node stays sound.

Random frames (any COB-ID, the node's own COB-IDs weighted up, 0–8 bytes of anything) and
bench-time steps are fed straight to the node's handlers through a hub without a reader
thread, synchronously. After every frame: nothing raised in node code, read-only objects
unchanged, every stored value still of its type and inside its EDS limits, and the node's
answers are the prescribed ones (nothing but heartbeats while STOPPED, one SDO answer or
abort per SDO initiate request, EMCY 0x8210 for a short RPDO that leaves the OD alone).
"""

from __future__ import annotations

import math
import struct

import can
import canopen
from hypothesis import given
from hypothesis import strategies as st
from node_rig import EDS, NODE_ID, unique_channel

from hil.canopen.loop import EmulationLoop
from hil.canopen.nmt import NmtState
from hil.canopen.node import EmulatedNode
from hil.canopen.od import ObjectStore

OD = canopen.import_od(str(EDS), NODE_ID)  # parsed once; the node never changes it
SDO_RX, SDO_TX, HB = 0x600 + NODE_ID, 0x580 + NODE_ID, 0x700 + NODE_ID
STATUS = {0x1001, 0x1003}  # read-only for SDO, but the node itself writes them
NODE_IDS = [0x000, 0x080, SDO_RX, 0x701, 0x702]
NODE_IDS += [base + NODE_ID for base in (0x200, 0x300, 0x400, 0x500)]
INDICES = sorted(i for i in OD if isinstance(i, int))

sdo_frames = st.builds(
    lambda cmd, index, sub, payload: struct.pack("<BHB", cmd, index, sub) + payload,
    st.sampled_from([0x20, 0x21, 0x22, 0x23, 0x27, 0x2B, 0x2F, 0x40, 0x60, 0x70, 0x80, 0xA0,
                     0xC0, 0xC2, 0xC6, 0xA4, 0x00, 0x10, 0xE0]) | st.integers(0, 255),
    st.sampled_from(INDICES) | st.integers(0, 0xFFFF),
    st.integers(0, 8) | st.integers(0, 255),
    st.binary(min_size=4, max_size=4),
)
frames = st.one_of(
    st.tuples(st.sampled_from(NODE_IDS), st.binary(max_size=8)),
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)),
    st.tuples(st.just(SDO_RX), sdo_frames),
    st.tuples(st.just(0x000), st.tuples(st.sampled_from([1, 2, 0x80, 0x81, 0x82]),
                                        st.sampled_from([0, NODE_ID, 9])).map(bytes)),
)
steps = st.lists(st.one_of(frames, st.integers(1, 30_000)), max_size=25)


def _limits() -> list[tuple[tuple[int, int], int | None, object, object, object]]:
    """(key, size, min, max, codec) of every entry, computed once for all examples."""
    store = ObjectStore(OD)
    out = []
    for key in store:
        var = store.entry(*key)
        codec = var.STRUCT_TYPES.get(var.data_type)
        out.append((key, store.size_of(*key), var.min, var.max, codec))
    return out


LIMITS = _limits()


def check_store(store: ObjectStore, frozen: dict[tuple[int, int], bytes]) -> None:
    """Every value decodes to its type, lies within its limits; read-only ones unchanged."""
    get_raw = store.get_raw
    for key, raw in frozen.items():
        assert get_raw(*key) == raw, f"read-only 0x{key[0]:04X}:{key[1]:02X} changed"
    for key, size, low, high, codec in LIMITS:
        raw = get_raw(*key)
        if size is None:
            assert len(raw) <= store.max_length(*key)
            continue
        assert len(raw) == size, key
        value = codec.unpack(raw)[0]  # type: ignore[attr-defined]
        if isinstance(value, float) and math.isnan(value):
            continue
        assert low is None or value >= low, (key, value)
        assert high is None or value <= high, (key, value)


@given(start=st.sampled_from(["pre", "op", "stopped"]), script=steps)
def test_random_frames_never_break_the_node(start: str, script: list) -> None:
    loop = EmulationLoop()
    bus = can.Bus(interface="virtual", channel=unique_channel("fuzz"))
    hub = loop.add_hub("fuzz", bus, own_bus=True, reader=False)
    node = EmulatedNode(OD, NODE_ID, hub, loop.clock)
    sent: list[can.Message] = []
    hub.add_tap(lambda msg, d: sent.append(msg) if d == "tx" else None)
    try:
        node.power_on()
        node.write(0x1016, 1, ((1 << 16) | 20).to_bytes(4, "little"))  # watch node 1
        node.write(0x1017, 0, (10).to_bytes(2, "little"))
        if start != "pre":
            node.set_state(NmtState.OPERATIONAL if start == "op" else NmtState.STOPPED)
        store = node.od
        frozen = {
            k: store.get_raw(*k)
            for k in store
            if "w" not in (store.entry(*k).access_type or "").lower() and k[0] not in STATUS
        }
        for step in script:
            if isinstance(step, int):
                loop.advance_by(step)
                continue
            cob_id, data = step
            state = node.state
            short_rpdo = _short_rpdo(node, cob_id, data)
            before_od = _values(store) if short_rpdo else None
            was_8210 = node.emcy.is_active(0x8210)
            idle_sdo = not node.sdo.busy
            mark = len(sent)
            hub.receive(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
            out = sent[mark:]
            assert not loop.errors, [str(e) for e in loop.errors]
            check_store(store, frozen)
            if state is NmtState.STOPPED and node.state is NmtState.STOPPED:
                assert all(m.arbitration_id == HB for m in out), out
            answers = [m for m in out if m.arbitration_id == SDO_TX]
            assert all(len(m.data) == 8 for m in answers)
            if cob_id == SDO_RX and state.allows_sdo and len(data) == 8 and idle_sdo:
                if data[0] >> 5 in (1, 2):  # initiate download / upload
                    assert len(answers) == 1
                    scs = answers[0].data[0] >> 5
                    assert scs in (4, 3 if data[0] >> 5 == 1 else 2), answers
            elif cob_id != SDO_RX:
                assert answers == []
            if short_rpdo:
                emcys = [m for m in out if m.arbitration_id == 0x80 + NODE_ID]
                if was_8210:
                    assert emcys == []
                else:
                    assert [m.data[:2] for m in emcys] == [b"\x10\x82"]
                assert _values(store) == before_od
        loop.advance_by(100_000)  # timers too must run clean
        assert not loop.errors, [str(e) for e in loop.errors]
        check_store(store, frozen)
    finally:
        loop.close()


def _values(store: ObjectStore) -> dict[tuple[int, int], bytes]:
    """The dictionary's values except the status objects the EMCY producer keeps."""
    return {k: v for k, v in store.snapshot().items() if k[0] not in STATUS}


def _short_rpdo(node: EmulatedNode, cob_id: int, data: bytes) -> bool:
    if node.state is not NmtState.OPERATIONAL:
        return False
    return any(
        r.params.valid and r.params.cob_id == cob_id and len(data) < r.layout.size
        for r in node.rpdos.values()
    )
