"""LoopbackBridge: frames both ways, across processes, loopback only, and nothing left behind."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from hil.canopen.bridge import LoopbackBridge, is_loopback_host
from hil.canopen.busconfig import BusConfig, close_bus

PEER = Path(__file__).with_name("bridge_peer.py")


def std(can_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def wait_until(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def recv_n(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(0.5)
        if msg is not None:
            out.append(msg)
    return out


def port_is_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:port (SO_REUSEADDR: TIME_WAIT leftovers do not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


@pytest.fixture
def bridge() -> Iterator[LoopbackBridge]:
    with LoopbackBridge() as b:
        yield b


# -- basics -----------------------------------------------------------------------------------


def test_url_and_configs(bridge: LoopbackBridge) -> None:
    assert bridge.port > 0
    assert bridge.url == f"ws://127.0.0.1:{bridge.port}/"
    assert bridge.bus_config() == BusConfig("remote", bridge.url)
    assert bridge.local_config() == BusConfig("virtual", bridge.channel)
    assert bridge.running


def test_two_bridges_share_nothing() -> None:
    with LoopbackBridge() as a, LoopbackBridge() as b:
        assert a.port != b.port and a.channel != b.channel
        ra, rb = a.open_remote_bus(), b.open_remote_bus()
        la = a.open_local_bus()
        try:
            ra.send(std(0x100, b"\x01"))
            assert la.recv(2.0) is not None  # a's own channel hears it
            assert rb.recv(0.3) is None  # b's does not
        finally:
            for bus in (ra, rb, la):
                close_bus(bus)


def test_frames_both_ways_between_clients_and_local(bridge: LoopbackBridge) -> None:
    a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
    local = bridge.open_local_bus()
    try:
        assert wait_until(lambda: bridge.client_count == 2)
        a.send(std(0x181, b"\x01\x02"))
        for bus in (b, local):
            got = bus.recv(2.0)
            assert got is not None and got.arbitration_id == 0x181
            assert bytes(got.data) == b"\x01\x02" and not got.is_extended_id
        local.send(std(0x201, b"\x03"))
        for bus in (a, b):
            got = bus.recv(2.0)
            assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x201, b"\x03")
        # extended identifiers and remote frames survive the binary protocol
        b.send(can.Message(arbitration_id=0x18FF50E5, data=b"\xAA", is_extended_id=True))
        b.send(can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1,
                           is_extended_id=False))
        got = recv_n(a, 2)
        assert got[0].is_extended_id and got[0].arbitration_id == 0x18FF50E5
        assert got[1].is_remote_frame and got[1].dlc == 1
        assert a.recv(0.2) is None  # no echo of its own frames
    finally:
        for bus in (a, b, local):
            close_bus(bus)


def test_many_frames_in_order_without_loss(bridge: LoopbackBridge) -> None:
    n = 3000
    sender, receiver = bridge.open_remote_bus(), bridge.open_remote_bus()
    try:
        for seq in range(n):
            sender.send(std(0x181, seq.to_bytes(4, "little")))
        got = recv_n(receiver, n, timeout=30)
        assert [int.from_bytes(m.data, "little") for m in got] == list(range(n))
    finally:
        close_bus(sender)
        close_bus(receiver)


# -- loopback only ----------------------------------------------------------------------------


@pytest.mark.parametrize("host", ["127.0.0.1", "127.8.9.10", "::1", "[::1]", "localhost"])
def test_loopback_hosts(host: str) -> None:
    assert is_loopback_host(host)


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "10.1.2.3", "192.168.0.1"])
def test_non_loopback_host_needs_explicit_permission(host: str) -> None:
    assert not is_loopback_host(host)
    with pytest.raises(ValueError, match=re.escape(f"'{host}'")):
        LoopbackBridge(host=host)
    # Allowed when asked for (not started: this test opens no public port).
    assert LoopbackBridge(host=host, allow_non_loopback=True).host == host


def test_bad_port_and_not_running() -> None:
    with pytest.raises(ValueError, match="port"):
        LoopbackBridge(port=70000)
    stopped = LoopbackBridge()
    with pytest.raises(RuntimeError, match="not running"):
        _ = stopped.url
    stopped.stop()  # stopping a bridge that never ran is fine


def test_ipv6_loopback() -> None:
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this host")
    try:
        bridge = LoopbackBridge(host="::1").start()
    except OSError as exc:
        pytest.skip(f"cannot bind ::1 here: {exc}")
    try:
        assert bridge.url.startswith("ws://[::1]:")
        a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
        try:
            a.send(std(0x123, b"\x06"))
            got = b.recv(2.0)
            assert got is not None and bytes(got.data) == b"\x06"
        finally:
            close_bus(a)
            close_bus(b)
    finally:
        bridge.stop()


# -- nothing left behind --------------------------------------------------------------------


def test_stop_leaves_no_thread_socket_or_port() -> None:
    before = set(threading.enumerate())
    bridge = LoopbackBridge().start()
    port = bridge.port
    a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
    half_open = socket.create_connection(("127.0.0.1", port))  # a client stuck in its handshake
    try:
        a.send(std(0x181, b"\x01"))
        assert b.recv(2.0) is not None
        server = bridge._require()  # held, so only stop() (not the GC) can close its socket
        assert wait_until(lambda: len(server.tracked()[1]) == 3)
        assert len(set(threading.enumerate()) - before) >= 5  # accept + 3 handlers + forwarders
        t0 = time.monotonic()
        bridge.stop()  # clients still connected: the bridge must cut them off
        assert time.monotonic() - t0 < 3.0
        leftover = [t.name for t in set(threading.enumerate()) - before]
        assert leftover == []
        assert not bridge.running
        assert server.socket.fileno() == -1
        assert server.tracked() == ([], [])
        assert port_is_free(port)
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        assert half_open.recv(1) == b""  # the server side of that connection is closed
        with pytest.raises(Exception):  # noqa: B017 - python-can-remote raises its own type
            for _ in range(3):
                a.recv(1.0)
    finally:
        half_open.close()
        close_bus(a)
        close_bus(b)
    bridge.stop()  # idempotent


def test_client_disconnect_ends_its_threads(bridge: LoopbackBridge) -> None:
    before = set(threading.enumerate())
    client = bridge.open_remote_bus()
    assert wait_until(lambda: bridge.client_count == 1)
    assert len(set(threading.enumerate()) - before) == 2  # handler + forwarder
    close_bus(client)
    assert wait_until(lambda: bridge.client_count == 0)
    assert wait_until(lambda: not (set(threading.enumerate()) - before))
    # the bridge keeps serving others
    a, b = bridge.open_remote_bus(), bridge.open_remote_bus()
    try:
        a.send(std(0x222))
        assert b.recv(2.0) is not None
    finally:
        close_bus(a)
        close_bus(b)


def test_restart_on_the_same_port() -> None:
    with LoopbackBridge() as first:
        port = first.port
    with LoopbackBridge(port=port) as second:
        assert second.port == port


# -- across processes -------------------------------------------------------------------------


@pytest.mark.parametrize("side", ["local", "remote"])
def test_cross_process_both_ways_no_loss_in_order(bridge: LoopbackBridge, side: str) -> None:
    n = 2000
    ours = bridge.open_local_bus() if side == "local" else bridge.open_remote_bus()
    peer = subprocess.Popen([sys.executable, str(PEER), bridge.url, str(n)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert peer.stdout is not None
        assert peer.stdout.readline().strip() == "ready"
        own: list[int] = []
        echoes: list[int] = []

        def collect() -> None:
            deadline = time.monotonic() + 60
            while (len(own) < n or len(echoes) < n) and time.monotonic() < deadline:
                msg = ours.recv(0.5)
                if msg is None:
                    continue
                seq = int.from_bytes(msg.data, "little")
                (own if msg.arbitration_id == 0x182 else echoes).append(seq)

        reader = threading.Thread(target=collect)
        reader.start()
        for seq in range(n):
            ours.send(std(0x201, seq.to_bytes(4, "little")))
        reader.join(70)
        out, err = peer.communicate(timeout=60)
        assert peer.returncode == 0, err
        assert out.strip() == f"echoed {n}"
        assert own == list(range(n))  # peer → us
        assert echoes == list(range(n))  # us → peer → us
    finally:
        if peer.poll() is None:
            peer.kill()
            peer.communicate()
        close_bus(ours)


# -- the command ------------------------------------------------------------------------------


def test_hil_bridge_command_serves_until_ctrl_c() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "bridge"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()
        flags = proc.stdout.readline().strip()
        assert first.startswith("channel: ws://127.0.0.1:")
        url = first.removeprefix("channel: ")
        assert flags == f"client flags: -i remote -c {url}"
        a = can.Bus(interface="remote", channel=url, ignore_config=True)
        b = can.Bus(interface="remote", channel=url, ignore_config=True)
        try:
            a.send(std(0x305, b"\x09"))
            got = b.recv(2.0)
            assert got is not None and bytes(got.data) == b"\x09"
        finally:
            close_bus(a)
            close_bus(b)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "bridge stopped" in out
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_hil_bridge_port_in_use_is_an_error(bridge: LoopbackBridge) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bridge", "--port", str(bridge.port)],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 5
    assert f"cannot listen on 127.0.0.1:{bridge.port}" in result.stderr


def test_hil_bridge_refuses_public_host_without_flag() -> None:
    result = subprocess.run([sys.executable, "-m", "hil.cli", "bridge", "--host", "0.0.0.0"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "'0.0.0.0'" in result.stderr and "--allow-non-loopback" in result.stderr


# -- a peer's death is an expected event (issue 14) ----------------------------------------------


def test_the_quiet_hook_knows_the_forwarder_after_its_target_is_gone(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """Thread.run deletes its target before the excepthook runs: the forwarder is known by
    the name threading gives it; any other thread's exception still reaches the old hook."""
    from hil.canopen import bridge as bridge_module

    passed: list[str] = []
    monkeypatch.setattr(bridge_module, "_previous_excepthook",
                        lambda args: passed.append(args.thread.name))
    monkeypatch.setattr(threading, "excepthook", bridge_module._quiet_vanished_client)

    def _send_to_client() -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def other() -> None:
        raise BrokenPipeError(32, "Broken pipe")

    caplog.set_level("DEBUG", logger="hil.canopen.bridge")
    for target in (_send_to_client, other):
        thread = threading.Thread(target=target)
        thread.start()
        thread.join()
    assert len(passed) == 1 and passed[0].endswith("(other)")
    gone = [r for r in caplog.records if "went away" in r.getMessage()]
    assert len(gone) == 1 and gone[0].levelname == "DEBUG"


# A client that never reads: the bridge's writes to it pile up in the socket buffers, so a
# SIGKILL resets the connection under its forwarder (the traceback of issue 14).
_DEAF_PEER = ("import can, sys, time; bus = can.Bus(interface='remote', channel=sys.argv[1], "
              "ignore_config=True); print('ready', flush=True); time.sleep(600)")


def test_hil_bridge_prints_nothing_when_a_peer_is_sigkilled() -> None:
    """Frames flow to a peer process that does not read them and is SIGKILLed; the bridge
    goes on forwarding (200 frames from one client to another after the kill, each also
    for the dead peer) and prints no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "bridge"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peer: subprocess.Popen[str] | None = None
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip().removeprefix("channel: ")
        sender = can.Bus(interface="remote", channel=url, ignore_config=True)
        probe = can.Bus(interface="remote", channel=url, ignore_config=True)
        try:
            peer = subprocess.Popen([sys.executable, "-c", _DEAF_PEER, url],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            assert peer.stdout is not None and peer.stdout.readline().strip() == "ready"
            flood = std(0x202, bytes(8))
            for _ in range(5000):
                sender.send(flood)
            peer.kill()
            peer.wait(10)
            seen = 0
            deadline = time.monotonic() + 30
            while seen < 200 and time.monotonic() < deadline:
                sender.send(std(0x201, seen.to_bytes(4, "little")))
                while (msg := probe.recv(0.5)) is not None and msg.arbitration_id != 0x201:
                    pass  # the flood
                seen += msg is not None
            assert seen == 200
        finally:
            close_bus(sender)
            close_bus(probe)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "Traceback" not in err and "Error" not in err, err
    finally:
        for p in (peer, proc):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate()
