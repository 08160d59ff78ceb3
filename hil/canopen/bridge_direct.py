"""The bench's own hub attached to the loopback bridge: no thread between it and a client.

python-can-remote's server gives every client a python-can virtual bus and a thread that
forwards that bus's frames, one websocket message and one wake-up each; a client's frames
go back into the virtual channel, where the hub's reader thread picks them up and queues
them for the loop. So each frame crossed three threads, and python-can's virtual bus
deep-copied it for every receiver: in lockstep those GIL hand-offs inside the bench
process were a third of the cycle (docs/benchmarks.md). When the bench's hub opens the
bridge's channel with `LoopbackBridge.open_attached_bus()`, a client connection instead:

- has every frame the hub sends written to its socket by the sending thread (the loop
  thread), encoded once for all clients; a client that does not read fast enough gets a
  backlog drained by a writer thread of its own, so nothing blocks the loop;
- hands the frames it sends to the hub as one loop-inbox item per socket read, writes
  them to the other clients, and sends them on the in-process virtual channel for any
  other user of ``local_config()`` (whose own frames the attached bus relays to the
  clients when the hub's reader reads them). Its handler thread sleeps in poll(2) and
  reads without blocking; the lockstep loop, while it waits for the controller's answer,
  reads the socket itself (`AttachedBus.poll`), so the answer needs no thread to wake
  (one reader at a time, under a lock: the bytes stay in order).

The wire protocol stays python-can-remote 0.3.0's (``can.binary+json.v1`` or
``can.json.v1``, RFC 6455 framing), so clients are unchanged: ``-i remote -c ws://…``.
Not supported on this path: periodic tasks requested by a client (the client gets an
error event; DESIGN.md forbids ``send_periodic`` anyway) and a client's
``receive_own_messages``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can

__all__ = ["AttachedBus", "DirectClient", "DirectFanout", "FrameReader", "encode_frame"]

log = logging.getLogger(__name__)

# RFC 6455 opcodes
CONTINUATION, TEXT, BINARY, CLOSE, PING, PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA

# python-can-remote 0.3.0's binary CAN message: type 1, then timestamp, id, DLC, flags, data
BINARY_CAN = 1
_CAN_HEADER = struct.Struct(">dIBB")
EXTENDED, REMOTE, ERROR, FD, BRS, ESI = 0x1, 0x2, 0x4, 0x8, 0x10, 0x20

Sink = Callable[[list[can.Message]], None]


class ProtocolError(Exception):
    """The client broke the websocket framing; the connection is closed with 1002."""


# -- encoding (server → client: never masked) --------------------------------------------


def _ws_frame(opcode: int, payload: bytes) -> bytes:
    n = len(payload)
    if n <= 125:
        head = bytes((0x80 | opcode, n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x80 | opcode, 127)) + n.to_bytes(8, "big")
    return head + payload


def encode_frame(msg: can.Message, binary: bool, timestamp: float) -> bytes:
    """One CAN frame as one websocket message in the client's protocol."""
    if binary:
        flags = ((EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0)
                 | (ERROR if msg.is_error_frame else 0) | (FD if msg.is_fd else 0)
                 | (BRS if msg.bitrate_switch else 0)
                 | (ESI if msg.error_state_indicator else 0))
        header = _CAN_HEADER.pack(timestamp, msg.arbitration_id, msg.dlc, flags)
        body = bytes((BINARY_CAN,)) + header + bytes(msg.data)
        return _ws_frame(BINARY, body)
    payload: dict[str, Any] = {
        "timestamp": timestamp, "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id, "is_remote_frame": msg.is_remote_frame,
        "is_error_frame": msg.is_error_frame, "dlc": msg.dlc, "data": list(msg.data),
    }
    if msg.is_fd:
        payload.update(is_fd=True, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator)
    return _event(TEXT, "message", payload)


def _event(opcode: int, kind: str, payload: object) -> bytes:
    return _ws_frame(opcode, json.dumps({"type": kind, "payload": payload}).encode())


def decode_binary(payload: bytes) -> can.Message | None:
    """A python-can-remote binary CAN message; None for another binary type."""
    if len(payload) < 1 + _CAN_HEADER.size or payload[0] != BINARY_CAN:
        return None
    timestamp, arb_id, dlc, flags = _CAN_HEADER.unpack_from(payload, 1)
    return can.Message(timestamp=timestamp, arbitration_id=arb_id, dlc=dlc,
                       is_extended_id=bool(flags & EXTENDED), is_remote_frame=bool(flags & REMOTE),
                       is_error_frame=bool(flags & ERROR), is_fd=bool(flags & FD),
                       bitrate_switch=bool(flags & BRS), error_state_indicator=bool(flags & ESI),
                       data=payload[1 + _CAN_HEADER.size:])


# -- decoding (client → server: always masked) -------------------------------------------


class FrameReader:
    """Websocket messages out of a byte stream that arrives in arbitrary pieces."""

    def __init__(self, max_payload: int = 1 << 20) -> None:
        self._buf = bytearray()
        self.max_payload = max_payload

    def feed(self, data: bytes | memoryview) -> Iterator[tuple[int, bytes]]:
        """Append `data`; yield (opcode, unmasked payload) of every complete message."""
        buf = self._buf
        buf += data
        pos = 0
        while True:
            if len(buf) - pos < 2:
                break
            b1, b2 = buf[pos], buf[pos + 1]
            n = b2 & 0x7F
            at = pos + 2
            if n == 126:
                if len(buf) - at < 2:
                    break
                n = int.from_bytes(buf[at:at + 2], "big")
                at += 2
            elif n == 127:
                if len(buf) - at < 8:
                    break
                n = int.from_bytes(buf[at:at + 8], "big")
                at += 8
            if n > self.max_payload:
                raise ProtocolError(f"websocket message of {n} bytes (limit {self.max_payload})")
            masked = b2 & 0x80
            end = at + (4 if masked else 0) + n
            if len(buf) < end:
                break
            if not b1 & 0x80 or (b1 & 0x0F) == CONTINUATION:
                raise ProtocolError("fragmented websocket messages are not supported")
            if masked:
                mask = bytes(buf[at:at + 4])
                body = bytes(buf[at + 4:end])
                key = (mask * (n // 4 + 1))[:n]
                xored = int.from_bytes(body, "big") ^ int.from_bytes(key, "big")
                payload = xored.to_bytes(n, "big")
            else:
                payload = bytes(buf[at:end])
            pos = end
            yield b1 & 0x0F, payload
        del buf[:pos]


# -- one client ---------------------------------------------------------------------------


class DirectClient:
    """One websocket client on the attached path: non-blocking writes, a lazy backlog."""

    def __init__(self, sock: socket.socket, binary: bool, fanout: DirectFanout, name: str) -> None:
        self.sock = sock
        self.binary = binary
        self.fanout = fanout
        self.name = name
        self.requested = False  # the client's bus_request was answered
        self._lock = threading.Lock()
        self._pending = threading.Condition(self._lock)
        self._backlog = bytearray()
        self._in_flight = False  # the writer thread is sending part of the backlog
        self._closed = False
        self.writer: threading.Thread | None = None
        self._read_lock = threading.Lock()  # one reader at a time: bytes stay in order
        self._frames_in = FrameReader()
        self._rbuf = bytearray(65536)

    # -- writing (any thread) --------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Queue `data` in order; written now if the socket takes it without blocking."""
        with self._lock:
            if self._closed:
                return
            if not self._backlog and not self._in_flight:
                try:
                    sent = self.sock.send(data, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    sent = 0
                except OSError:
                    self._closed = True  # the client went away; its reader ends the session
                    self._pending.notify_all()
                    return
                if sent == len(data):
                    return
                data = data[sent:]
            self._backlog += data
            if self.writer is None:
                self.writer = threading.Thread(target=self._drain, daemon=True,
                                               name=f"hil-bridge-writer-{self.name}")
                self.writer.start()
            self._pending.notify()

    def _drain(self) -> None:
        """Writer thread: blocking sends of the backlog, in order, until closed."""
        while True:
            with self._lock:
                while not self._backlog and not self._closed:
                    self._pending.wait()
                if self._closed:
                    return
                chunk = bytes(self._backlog)
                self._backlog.clear()
                self._in_flight = True
            try:
                self.sock.sendall(chunk)
            except OSError:
                with self._lock:
                    self._closed = True
                return
            finally:
                with self._lock:
                    self._in_flight = False

    # -- reading (the connection's handler thread, or the loop thread's poll) ------------

    def serve(self) -> None:
        """Read until the client closes: answer its bus request, pass its frames on. The
        thread sleeps in poll(2) and reads without blocking, so `poll_read` (the lockstep
        loop, while it waits for an answer) can take the bytes first, without waking it."""
        poller = select.poll()
        poller.register(self.sock, select.POLLIN | select.POLLPRI)
        try:
            while not self._closed:
                try:
                    poller.poll()
                except OSError:
                    return
                with self._read_lock:
                    if not self._read_available():
                        return
        finally:
            with self._lock:
                self._closed = True
                self._pending.notify_all()

    def poll_read(self) -> None:
        """What the client has sent so far, read and passed on by the calling thread;
        returns at once if nothing came or the handler thread is reading. A session that
        ends here (EOF, close, protocol error) is ended by the handler thread, which the
        same condition wakes."""
        if self._closed or not self._read_lock.acquire(blocking=False):
            return
        try:
            self._read_available()
        finally:
            self._read_lock.release()

    def _read_available(self) -> bool:
        """One non-blocking read (under `_read_lock`, so bytes are handled in order);
        False once the session is over."""
        try:
            n = self.sock.recv_into(self._rbuf, 0, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return True  # the other reader took it
        except OSError:
            return False
        if n == 0:
            return False
        frames: list[can.Message] = []
        try:
            for opcode, payload in self._frames_in.feed(memoryview(self._rbuf)[:n]):
                if self._handle(opcode, payload, frames):
                    return False
        except ProtocolError as exc:
            log.info("bridge client %s: %s", self.name, exc)
            self.close(1002, str(exc))
            return False
        finally:
            if frames:
                self.fanout.from_client(self, frames)
        return True

    def _handle(self, opcode: int, payload: bytes, frames: list[can.Message]) -> bool:
        """One message; True when the session is over."""
        if opcode == BINARY:
            if self.requested and (msg := decode_binary(payload)) is not None:
                frames.append(msg)
        elif opcode == TEXT:
            self._event(payload, frames)
        elif opcode == PING:
            self.write(_ws_frame(PONG, payload))
        elif opcode == CLOSE:
            status = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1000
            self.close(status)
            return True
        return False

    def _event(self, payload: bytes, frames: list[can.Message]) -> None:
        try:
            event = json.loads(payload)
            kind, body = event["type"], event.get("payload")
        except (ValueError, TypeError, KeyError) as exc:
            self.write(_event(TEXT, "error", f"bad event: {exc}"))
            return
        if kind == "bus_request":
            self.requested = True
            self.write(_event(TEXT, "bus_response",
                              {"channel_info": self.fanout.channel_info}))
        elif kind == "message" and self.requested:
            try:
                frames.append(can.Message(**body))
            except (TypeError, ValueError) as exc:
                self.write(_event(TEXT, "error", f"bad message: {exc}"))
        elif kind in ("periodic_start", "periodic_stop"):
            self.write(_event(TEXT, "error", "this bridge does not run periodic tasks for "
                              "clients: send the frames yourself"))

    # -- ending -----------------------------------------------------------------------------

    def close(self, status: int = 1000, reason: str = "") -> None:
        """Send a close message (best effort) and stop writing; the reader ends on EOF."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._pending.notify_all()
        with contextlib.suppress(OSError):
            self.sock.settimeout(1.0)
            self.sock.sendall(_ws_frame(CLOSE, status.to_bytes(2, "big") + reason.encode()))
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_WR)

    @property
    def closed(self) -> bool:
        return self._closed


# -- the channel ----------------------------------------------------------------------------


class DirectFanout:
    """Every client of the attached path plus the attached bus: who gets which frame."""

    def __init__(self, channel_info: str) -> None:
        self.channel_info = channel_info
        self._lock = threading.Lock()
        self._clients: tuple[DirectClient, ...] = ()
        self.bus: AttachedBus | None = None

    @property
    def clients(self) -> tuple[DirectClient, ...]:
        return self._clients

    def add(self, client: DirectClient) -> None:
        with self._lock:
            self._clients = (*self._clients, client)

    def remove(self, client: DirectClient) -> None:
        with self._lock:
            self._clients = tuple(c for c in self._clients if c is not client)

    def to_clients(self, msgs: Sequence[can.Message], exclude: DirectClient | None = None) -> None:
        """Write `msgs` to every client that asked for a bus, except `exclude`."""
        clients = self._clients
        if not clients:
            return
        now = time.time()  # as python-can's virtual bus stamps what it delivers
        encoded: dict[bool, bytes] = {}
        for client in clients:
            if client is exclude or not client.requested:
                continue
            data = encoded.get(client.binary)
            if data is None:
                data = b"".join(encode_frame(m, client.binary, now) for m in msgs)
                encoded[client.binary] = data
            client.write(data)

    def poll_clients(self) -> None:
        """`DirectClient.poll_read` of every client, in the calling thread."""
        for client in self._clients:
            client.poll_read()

    def from_client(self, client: DirectClient, msgs: list[can.Message]) -> None:
        self.to_clients(msgs, exclude=client)
        bus = self.bus
        if bus is not None:
            bus.from_clients(msgs)


# -- the bus the hub holds ------------------------------------------------------------------


class AttachedBus(can.BusABC):
    """The bridge's channel for the one in-process owner that talks to clients directly.

    `send` goes to the clients (written by the calling thread) and to the in-process
    virtual channel. Frames from clients reach `set_sink`'s callable as one list per
    socket read (the hub posts it to its loop) or, without a sink, `recv`. `recv` also
    returns frames of other in-process users of the virtual channel and relays them to the
    clients, so whoever reads this bus keeps the clients in the picture.
    """

    def __init__(self, channel: str, fanout: DirectFanout, **virtual_kwargs: Any) -> None:
        self._fanout = fanout
        self._virtual = can.Bus(interface="virtual", channel=channel, **virtual_kwargs)
        self._from_clients: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._sink: Sink | None = None
        self._outbox: list[can.Message] = []
        self.channel_info = f"bridge channel {channel!r} (attached)"
        super().__init__(channel=channel)
        fanout.bus = self

    def set_sink(self, sink: Sink | None) -> None:
        """Deliver client frames to `sink(list)` from now on (None: back to `recv`)."""
        self._sink = sink

    def from_clients(self, msgs: list[can.Message]) -> None:
        """Client frames: to the sink (or `recv`) and to the in-process virtual channel."""
        sink = self._sink
        if sink is not None:
            sink(msgs)
        else:
            for msg in msgs:
                self._from_clients.put(msg)
            self._virtual.queue.put(_WAKE)  # type: ignore[attr-defined]
        for msg in msgs:
            with contextlib.suppress(can.CanError):
                self._virtual.send(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """To the in-process virtual channel and, written now, to every client."""
        self._virtual.send(msg, timeout)
        self._fanout.to_clients((msg,))

    def send_held(self, msg: can.Message) -> None:
        """As `send`, but the clients get it at the next `flush`: the owner's loop sends a
        whole step this way and flushes when it waits, one write per client per step."""
        self._virtual.send(msg)
        self._outbox.append(msg)

    def flush(self) -> None:
        """Write the held frames to the clients (from the thread that holds them)."""
        if self._outbox:
            msgs, self._outbox = self._outbox, []
            self._fanout.to_clients(msgs)

    def poll(self) -> None:
        """Read what the clients have sent so far in the calling thread (the owner's loop,
        while it waits for them): their frames reach the sink without a thread hop."""
        self._fanout.poll_clients()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with contextlib.suppress(queue.Empty):
            return self._from_clients.get_nowait(), False
        msg = self._virtual.recv(timeout)
        if msg is None:
            return None, False
        if msg is _WAKE:
            with contextlib.suppress(queue.Empty):
                return self._from_clients.get_nowait(), False
            return None, False
        self._fanout.to_clients((msg,))  # another in-process user's frame: clients see it
        return msg, False

    def shutdown(self) -> None:
        if self._fanout.bus is self:
            self._fanout.bus = None
        self._sink = None
        self.flush()
        self._virtual.shutdown()
        super().shutdown()


# Wakes a `recv` blocked on the virtual channel when a client frame arrives without a sink.
_WAKE = can.Message(arbitration_id=0x7FF, data=b"\xde\xad")
