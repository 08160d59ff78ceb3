"""The cyclic phase's bus I/O. BusPump (controller/master/bus_pump.py): while pumping,
the run loop's own thread reads the bus and every subscriber gets every frame, in bus
order, with no notifier thread alive; `threaded()` and `stop()` give the notifier back
(SDO answers need it). `tcp_burst` (pdo_io.py): a cycle's set-points in one TCP segment."""

from __future__ import annotations

import select
import socket
import threading
import time
import uuid
from collections.abc import Iterator

import can
import canopen
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.master.boot import NOTIFIER_CYCLE_S
from controller.master.bus_pump import BusPump
from controller.runtime.pdo_io import tcp_burst


def _notifier_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("Notifier")]


@pytest.fixture
def network_and_peer() -> Iterator[tuple[canopen.Network, can.BusABC]]:
    network, peer = _open()
    try:
        yield network, peer
    finally:
        network.disconnect()
        peer.shutdown()


def _open() -> tuple[canopen.Network, can.BusABC]:
    """A network as the controller's Master makes it (short notifier read time-out)."""
    channel = f"pump-{uuid.uuid4().hex}"
    network = canopen.Network()
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    network.connect(interface="virtual", channel=channel)
    return network, can.Bus(interface="virtual", channel=channel)


def _frame(cob_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


@settings(max_examples=20, deadline=None)
@given(ids=st.lists(st.integers(0x181, 0x185), min_size=1, max_size=30))
def test_pumping_delivers_every_frame_in_order_in_the_calling_thread(ids: list[int]) -> None:
    network, peer = _open()
    got: list[tuple[int, int, int]] = []  # (COB-ID, data byte, thread)
    for cob in range(0x181, 0x186):
        network.subscribe(cob, lambda c, d, t: got.append((c, d[0], threading.get_ident())))
    pump = BusPump(network)
    try:
        pump.start()
        before = len(_notifier_threads())
        for i, cob in enumerate(ids):
            peer.send(_frame(cob, bytes((i % 256,))))
        assert pump.wait_for(lambda: len(got) == len(ids), timeout=5.0)
        assert [(c, d) for c, d, _ in got] == [(c, i % 256) for i, c in enumerate(ids)]
        assert {t for _, _, t in got} == {threading.get_ident()}
        assert not any(t.is_alive() for t in _notifier_threads()[before:])
    finally:
        pump.stop()
        network.disconnect()
        peer.shutdown()


def test_no_notifier_while_pumping_and_it_comes_back(network_and_peer) -> None:
    network, peer = network_and_peer
    got: list[int] = []
    network.subscribe(0x281, lambda c, d, t: got.append(threading.get_ident()))
    pump = BusPump(network)
    pump.start()
    peer.send(_frame(0x281, b"\x01"))
    time.sleep(0.1)
    assert got == []  # nobody read it: the loop had not waited yet
    assert pump.wait_for(lambda: len(got) == 1, timeout=2.0)
    with pump.threaded():  # SDO work: the notifier thread reads again
        peer.send(_frame(0x281, b"\x02"))
        deadline = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(got) == 2 and got[1] != threading.get_ident()
        with pytest.raises(RuntimeError, match="notifier"):
            pump.wait_for(lambda: True, 0.1)
    assert pump.pumping
    peer.send(_frame(0x281, b"\x03"))
    assert pump.wait_for(lambda: len(got) == 3, timeout=2.0)
    assert got[2] == threading.get_ident()
    pump.stop()
    peer.send(_frame(0x281, b"\x04"))
    deadline = time.monotonic() + 2.0
    while len(got) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(got) == 4 and got[3] != threading.get_ident()


def test_wait_for_times_out_and_a_failing_subscriber_does_not_stop_the_others(
    network_and_peer,
) -> None:
    network, peer = network_and_peer
    got: list[int] = []

    def broken(c: int, d: bytearray, t: float) -> None:
        raise ValueError("broken subscriber")

    network.subscribe(0x381, broken)
    network.subscribe(0x382, lambda c, d, t: got.append(c))
    pump = BusPump(network)
    pump.start()
    try:
        t0 = time.monotonic()
        assert not pump.wait_for(lambda: False, timeout=0.1)
        assert time.monotonic() - t0 >= 0.1
        peer.send(_frame(0x381, b"\x00"))
        peer.send(_frame(0x382, b"\x00"))
        assert pump.wait_for(lambda: got == [0x382], timeout=2.0)
    finally:
        pump.stop()


class _TcpBus:
    """Stands for python-can-remote's RemoteBus: a bus whose `socket` is a TCP socket."""

    def __init__(self, sock: socket.socket) -> None:
        self.socket = sock


def test_tcp_burst_sends_the_blocks_frames_as_one_segment() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as python-can-remote
    peer, _ = server.accept()
    try:
        with tcp_burst(_TcpBus(client)):
            for i in range(7):
                client.sendall(bytes((i,)) * 12)
            assert select.select([peer], [], [], 0.05)[0] == []  # held back in the block
        assert select.select([peer], [], [], 2.0)[0] == [peer]
        time.sleep(0.05)
        data = peer.recv(4096)
        assert data == b"".join(bytes((i,)) * 12 for i in range(7))
        assert client.getsockopt(socket.IPPROTO_TCP, socket.TCP_CORK) == 0
    finally:
        for s in (client, peer, server):
            s.close()


def test_tcp_burst_leaves_other_buses_alone() -> None:
    a, b = socket.socketpair()  # AF_UNIX: not a TCP socket
    try:
        with tcp_burst(_TcpBus(a)):
            a.sendall(b"x")
            assert b.recv(1) == b"x"  # not held
        with tcp_burst(object()):  # no socket at all (virtual, a test double)
            pass
    finally:
        a.close()
        b.close()
