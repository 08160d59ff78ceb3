"""The attached path of the loopback bridge (hil/canopen/bridge_direct.py): python-can-remote
clients unchanged, the owner's frames written without a thread in between, nothing lost,
nothing duplicated, nothing left behind."""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Iterator

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.canopen.bridge import LoopbackBridge
from hil.canopen.bridge_direct import (
    BINARY,
    TEXT,
    AttachedBus,
    FrameReader,
    ProtocolError,
    decode_binary,
    encode_frame,
)
from hil.canopen.busconfig import close_bus
from hil.canopen.loop import EmulationLoop
from tests.canopen.test_bridge import port_is_free, recv_n, std, wait_until


@pytest.fixture
def attached() -> Iterator[tuple[LoopbackBridge, AttachedBus]]:
    with LoopbackBridge() as bridge:
        bus = bridge.open_attached_bus()
        try:
            yield bridge, bus
        finally:
            close_bus(bus)


# -- codec ------------------------------------------------------------------------------------

messages = st.builds(
    lambda ext, arb, data, rtr: can.Message(
        arbitration_id=arb if ext else arb & 0x7FF, is_extended_id=ext,
        is_remote_frame=rtr, data=b"" if rtr else data, dlc=len(data) if rtr else None),
    st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8), st.booleans())


def _masked(opcode: int, payload: bytes, mask: bytes) -> bytes:
    """A client's websocket message (RFC 6455: clients always mask)."""
    n = len(payload)
    head = bytes((0x80 | opcode,))
    if n <= 125:
        head += bytes((0x80 | n,))
    elif n <= 0xFFFF:
        head += bytes((0x80 | 126,)) + n.to_bytes(2, "big")
    else:
        head += bytes((0x80 | 127,)) + n.to_bytes(8, "big")
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=300), st.binary(min_size=4, max_size=4)),
                max_size=12), st.lists(st.integers(1, 64), min_size=1, max_size=20))
def test_reader_decodes_any_chunking(items: list[tuple[bytes, bytes]], cuts: list[int]) -> None:
    stream = b"".join(_masked(BINARY, p, m) for p, m in items)
    reader, out, pos, k = FrameReader(), [], 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)]
        out += list(reader.feed(stream[pos:pos + step]))
        pos, k = pos + step, k + 1
    assert out == [(BINARY, p) for p, _ in items]


@settings(max_examples=200, deadline=None)
@given(messages)
def test_binary_encoding_round_trips(msg: can.Message) -> None:
    frame = encode_frame(msg, True, 12.5)
    (opcode, payload), = FrameReader().feed(frame)  # server frames are unmasked
    assert opcode == BINARY
    got = decode_binary(payload)
    assert got is not None and got.timestamp == 12.5
    assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc,
            bytes(got.data)) == (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                                 msg.dlc, bytes(msg.data))


def test_json_encoding_is_python_can_remotes() -> None:
    (opcode, payload), = FrameReader().feed(encode_frame(std(0x181, b"\x01\x02"), False, 1.0))
    assert opcode == TEXT
    event = json.loads(payload)
    assert event["type"] == "message"
    assert event["payload"]["arbitration_id"] == 0x181 and event["payload"]["data"] == [1, 2]
    assert can.Message(**event["payload"]).data == b"\x01\x02"


def test_fragments_and_oversize_are_protocol_errors() -> None:
    with pytest.raises(ProtocolError):
        list(FrameReader().feed(b"\x02\x81" + b"\0\0\0\0" + b"x"))  # FIN clear
    with pytest.raises(ProtocolError):
        list(FrameReader(max_payload=10).feed(b"\x82\xfe\x00\x20"))


# -- frames both ways ------------------------------------------------------------------------


def test_owner_clients_and_local_users_all_see_each_other(attached) -> None:
    bridge, owner = attached
    a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
    local = bridge.open_local_bus()  # another in-process user of the virtual channel
    try:
        assert wait_until(lambda: bridge.client_count == 2)
        owner.send(std(0x181, b"\x01"))
        for bus in (a, b, local):
            got = bus.recv(2.0)
            assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x181, b"\x01")
        a.send(std(0x201, b"\x02"))
        for bus in (owner, b, local):
            got = bus.recv(2.0)
            assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x201, b"\x02")
        local.send(std(0x301, b"\x03"))  # relayed to the clients by whoever reads the owner
        got = owner.recv(2.0)
        assert got is not None and got.arbitration_id == 0x301
        for bus in (a, b):
            got = bus.recv(2.0)
            assert got is not None and got.arbitration_id == 0x301
        b.send(can.Message(arbitration_id=0x18FF50E5, data=b"\xAA", is_extended_id=True))
        got = owner.recv(2.0)
        assert got is not None and got.is_extended_id and got.arbitration_id == 0x18FF50E5
        for bus in (a, local):  # they hear b's frame once
            got = bus.recv(2.0)
            assert got is not None and got.arbitration_id == 0x18FF50E5
        for bus in (a, b, owner, local):  # and nobody hears anything twice, or its own
            assert bus.recv(0.2) is None
    finally:
        for bus in (a, b, local):
            close_bus(bus)


def test_many_frames_in_order_both_ways(attached) -> None:
    bridge, owner = attached
    n = 5000
    client = bridge.open_remote_bus()
    try:
        assert wait_until(lambda: bridge.client_count == 1)
        for sender, receiver, cob_id in ((owner, client, 0x181), (client, owner, 0x201)):
            for seq in range(n):
                sender.send(std(cob_id, seq.to_bytes(4, "little")))
            got = recv_n(receiver, n, timeout=30)
            assert [int.from_bytes(m.data, "little") for m in got] == list(range(n))
    finally:
        close_bus(client)


def test_a_client_that_does_not_read_never_blocks_the_owner(attached) -> None:
    bridge, owner = attached
    stuck = socket.create_connection(("127.0.0.1", bridge.port))
    stuck.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                  b"Sec-WebSocket-Protocol: can.binary+json.v1\r\n\r\n")
    response = b""
    while b"\r\n\r\n" not in response:  # a client sends nothing before the 101
        response += stuck.recv(4096)
    assert response.startswith(b"HTTP/1.1 101")
    stuck.sendall(_masked(TEXT, json.dumps({"type": "bus_request",
                                            "payload": {"config": {}}}).encode(), os.urandom(4)))
    reader = bridge.open_remote_bus()
    n = 50_000  # ~1.9 MB for the stuck client: far more than its socket buffers
    try:
        assert wait_until(lambda: bridge.client_count == 2)
        done = threading.Event()

        def flood() -> None:
            for seq in range(n):
                owner.send(std(0x181, seq.to_bytes(4, "little")))
            done.set()

        sender = threading.Thread(target=flood, daemon=True)
        sender.start()
        assert done.wait(60), "the owner's send blocked on a client that does not read"
        got = recv_n(reader, n, timeout=60)  # the reading client still gets everything
        assert len(got) == n
        # and the stuck one gets its backlog, in order, once it reads
        stuck.settimeout(10)
        frames: list[tuple[int, bytes]] = []
        fr = FrameReader()
        frames += list(fr.feed(response.split(b"\r\n\r\n", 1)[1]))
        while len(frames) < n + 1:  # + the bus_response
            chunk = stuck.recv(1 << 16)
            assert chunk, "connection closed before the backlog was delivered"
            frames += list(fr.feed(chunk))
        seqs = [int.from_bytes(decode_binary(p).data, "little")  # type: ignore[union-attr]
                for op, p in frames if op == BINARY]
        assert seqs == list(range(n))
    finally:
        stuck.close()
        close_bus(reader)


def test_periodic_requests_get_an_error_event(attached) -> None:
    bridge, _owner = attached
    client = bridge.open_remote_bus()
    try:
        client.remote_protocol.send("periodic_start", {"period": 0.1, "duration": None,
                                                       "msg": {"arbitration_id": 1}})
        with pytest.raises(can.CanError, match="periodic"):
            for _ in range(10):
                client.recv(1.0)
    finally:
        close_bus(client)


# -- with a hub ------------------------------------------------------------------------------


def test_hub_gets_client_frames_in_its_loop_and_batches_its_own() -> None:
    with LoopbackBridge() as bridge:
        loop = EmulationLoop()
        hub = loop.add_hub("host", bridge.open_attached_bus(), own_bus=True)
        client = bridge.open_remote_bus()
        seen: list[tuple[int, int]] = []
        hub.subscribe(0x201, lambda m: seen.append((threading.get_ident(), m.data[0])))
        try:
            assert wait_until(lambda: bridge.client_count == 1)
            for i in range(5):
                client.send(std(0x201, bytes((i,))))
            assert loop.run_until(lambda: len(seen) == 5, timeout_s=5.0)
            assert [v for _, v in seen] == list(range(5))
            assert {t for t, _ in seen} == {threading.get_ident()}  # the loop thread (ours)
            assert hub.frames_rx == 5
            hub.send(std(0x181, b"\x00"))  # manual mode: written when the call returns
            assert client.recv(2.0) is not None
            loop._enter()  # act as the loop thread: sends are held until the loop waits
            try:
                for i in range(3):
                    hub.send(std(0x181, bytes((i,))))
                assert client.recv(0.3) is None
                loop.hold(0.05)  # waits on the inbox
            finally:
                loop._leave()
            got = recv_n(client, 3, timeout=5)
            assert [m.data[0] for m in got] == [0, 1, 2]
        finally:
            close_bus(client)
            loop.close()


def test_poll_reads_client_frames_in_the_calling_thread_in_order(attached) -> None:
    """`poll()` (the lockstep loop while it waits) and the handler thread both read the
    client's socket: every frame reaches the sink once, in order, and the poller does read
    (it needs no thread to wake)."""
    bridge, owner = attached
    got: list[tuple[int, int]] = []
    owner.set_sink(lambda msgs: got.extend((threading.get_ident(), int.from_bytes(
        m.data, "little")) for m in msgs))
    client = bridge.open_remote_bus()
    me = threading.get_ident()
    try:
        assert wait_until(lambda: bridge.client_count == 1)
        sent = 0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (sent < 2000 or all(t != me for t, _ in got)):
            for _ in range(7):  # a cycle's burst
                client.send(std(0x201, sent.to_bytes(4, "little")))
                sent += 1
            until = time.monotonic() + 0.002
            while time.monotonic() < until:
                owner.poll()
        assert wait_until(lambda: len(got) >= sent)
        assert [v for _, v in got] == list(range(sent))
        assert any(t == me for t, _ in got), "poll() never read a frame"
    finally:
        close_bus(client)


def test_a_sync_and_its_answers_go_out_before_the_producer_answers() -> None:
    """In the loop thread, the hub writes a SYNC and what the other nodes sent while it was
    dispatched at once; the producer's own answer waits for the step's flush."""
    with LoopbackBridge() as bridge:
        loop = EmulationLoop()
        hub = loop.add_hub("host", bridge.open_attached_bus(), own_bus=True)
        client = bridge.open_remote_bus()
        hub.subscribe(0x080, lambda m: hub.send(std(0x182, b"\x02"), "b"), owner="b")
        try:
            assert wait_until(lambda: bridge.client_count == 1)
            loop._enter()
            try:
                hub.send(std(0x181, b"\x00"), "a")  # held: no SYNC in it
                hub.send(std(0x080), "a")
                got = recv_n(client, 3, timeout=5)
                assert [m.arbitration_id for m in got] == [0x181, 0x080, 0x182]
                hub.send(std(0x181, b"\x01"), "a")  # the producer's own answer
                assert client.recv(0.3) is None
                loop.hold(0.05)  # waits on the inbox: the step's flush
            finally:
                loop._leave()
            assert [m.data[0] for m in recv_n(client, 1, timeout=5)] == [1]
        finally:
            close_bus(client)
            loop.close()


# -- shutdown ---------------------------------------------------------------------------------


def test_stop_with_direct_clients_leaves_nothing() -> None:
    before = set(threading.enumerate())
    bridge = LoopbackBridge().start()
    port = bridge.port
    owner = bridge.open_attached_bus()
    a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
    try:
        assert wait_until(lambda: bridge.client_count == 2)
        owner.send(std(0x181))
        assert a.recv(2.0) is not None and b.recv(2.0) is not None
        t0 = time.monotonic()
        bridge.stop()
        assert time.monotonic() - t0 < 3.0
        assert [t.name for t in set(threading.enumerate()) - before] == []
        assert port_is_free(port)
    finally:
        close_bus(a)
        close_bus(b)
        close_bus(owner)


def test_one_attached_bus_per_bridge(attached) -> None:
    bridge, _owner = attached
    with pytest.raises(RuntimeError, match="already has an attached bus"):
        bridge.open_attached_bus()
