"""A CiA 301 SDO server: expedited, segmented and block transfers in both directions.

Passive like every node part (see docs/design/canopen-core.md): `on_request` is called with
the data of each frame received on 0x600+ID, responses leave through `send` (the node puts
them on 0x580+ID), and the only notion of time is a bench-clock timer for the transfer
time-out. Object access goes through an `ObjectAccess` (the node: OD checks, its own rules,
device hooks), which refuses with `SdoAbort`; the server turns that into an abort frame.

Protocol choices where CiA 301 leaves room (all documented here, tested in
tests/canopen/test_sdo_server.py):

- Frames whose length is not 8 are ignored (CiA 301 SDO frames always have DLC 8).
- An abort from the client ends the transfer without a response, in any state; in idle it
  is ignored.
- A new initiate request (download, upload, block download, block upload) while a transfer
  is in progress silently drops that transfer and serves the new one: the client evidently
  gave up on the old one (e.g. after its own time-out), and refusing would only make the
  new request fail too. While block-download segments are expected, every frame is a
  segment (0x80 = abort), as the protocol says.
- A segment or block sub-command that does not fit the current state aborts with
  0x05040001, as does the reserved client command specifier 7.
- Segmented and block downloads pass the data to `write` when all of it has arrived; the
  written length must equal an indicated size (else 0x06070010). More than `max_buffer`
  bytes (indicated or received) aborts with 0x05040005.
- Expedited download without size indication: 4 bytes are written, or `size_of(index, sub)`
  bytes if the access object offers that method (see `SizedObjectAccess`).
- Block download: a segment with sequence number 0 or above the block size aborts with
  0x05040003. A gap (a lost or reordered segment) is not an abort: the rest of that
  sub-block is ignored and the sub-block acknowledge reports the last segment received in
  order, so the client retransmits from there (CiA 301 §7.2.4.3.9).
- Block upload: the client's protocol switch threshold is honoured (size ≤ pst → normal
  expedited or segmented upload response); block size 0 or > 127 in the initiate or an
  acknowledge aborts with 0x05040002; an acknowledged sequence number above the number of
  segments sent aborts with 0x05040003. The server always offers CRC (sc = 1); a block
  download's CRC is checked when the client asked for CRC too (cc = 1); a block upload's
  end frame always carries the true CRC (a client that did not ask may ignore it).
- Any exception other than `SdoAbort` from the access object aborts with 0x08000000 and is
  logged, so a device-hook bug cannot kill the emulation loop.
- Time-out: every state except idle arms a bench-clock timer (default 1 s), restarted by
  each request that moves the transfer on; when it fires the server sends abort 0x05040000.
"""

from __future__ import annotations

import binascii
import logging
import struct
from collections.abc import Callable
from enum import Enum, auto
from typing import Any, Final, Protocol, runtime_checkable

from hil.canopen.sdo_abort import (
    BAD_COMMAND,
    CRC_ERROR,
    GENERAL_ERROR,
    INVALID_BLOCK_SIZE,
    INVALID_SEQUENCE,
    LENGTH_MISMATCH,
    OUT_OF_MEMORY,
    TIMEOUT,
    TOGGLE_NOT_ALTERNATED,
    SdoAbort,
)

__all__ = [
    "DEFAULT_TIMEOUT_US",
    "MAX_BLOCK_SIZE",
    "ObjectAccess",
    "SdoClock",
    "SdoServer",
    "SizedObjectAccess",
    "StoreAccess",
    "crc16_ccitt",
]

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_US: Final = 1_000_000
MAX_BLOCK_SIZE: Final = 127
DEFAULT_MAX_BUFFER: Final = 1 << 20

_HDR = struct.Struct("<BHB")
_FRAME = struct.Struct("<BHBL")
_U32 = struct.Struct("<L")


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    """CRC-16/CCITT as CiA 301 block transfers use it (XMODEM: poly 0x1021, init 0, no xor)."""
    return binascii.crc_hqx(data, crc)


class ObjectAccess(Protocol):
    """What the SDO server needs from a node: byte-level reads and writes with CiA 301 checks."""

    def read(self, index: int, sub: int) -> bytes:
        """Bytes of (index, sub) for an upload; raise `SdoAbort` to refuse."""

    def write(self, index: int, sub: int, data: bytes) -> None:
        """Store a downloaded value; raise `SdoAbort` to refuse (then nothing changes)."""


@runtime_checkable
class SizedObjectAccess(ObjectAccess, Protocol):
    """Optional extension: the fixed size of an entry, for expedited writes without size."""

    def size_of(self, index: int, sub: int) -> int | None:
        """Size in bytes of a fixed-size entry; None if variable-length or unknown."""


class SdoClock(Protocol):
    """The part of `BenchClock` the server uses."""

    @property
    def now_us(self) -> int: ...

    def call_at(self, t_us: int, callback: Callable[[], Any]) -> Any: ...

    def cancel(self, timer: Any) -> None: ...


class StoreAccess:
    """`ObjectAccess` straight onto an `ObjectStore`: its SDO checks, then `set_raw`.

    A node with rules or hooks of its own wraps or replaces this; tests use it as is.
    """

    def __init__(self, store: Any) -> None:
        self.store = store

    def read(self, index: int, sub: int) -> bytes:
        return self.store.sdo_read(index, sub)

    def write(self, index: int, sub: int, data: bytes) -> None:
        self.store.sdo_check_write(index, sub, data)
        self.store.set_raw(index, sub, data)

    def size_of(self, index: int, sub: int) -> int | None:
        return self.store.size_of(index, sub)


class _State(Enum):
    IDLE = auto()
    DOWNLOAD = auto()  # segmented download: expecting download segments
    UPLOAD = auto()  # segmented upload: expecting upload segment requests
    BLK_DOWN_SUB = auto()  # block download: expecting sub-block segments
    BLK_DOWN_END = auto()  # block download: expecting the end request
    BLK_UP_START = auto()  # block upload: expecting the start request
    BLK_UP_ACK = auto()  # block upload: sub-block sent, expecting its acknowledge
    BLK_UP_END = auto()  # block upload: end sent, expecting the end response


class SdoServer:
    """The default SDO server of one node (CiA 301 §7.2.4), driven by `on_request`."""

    def __init__(
        self,
        node_id: int,
        access: ObjectAccess,
        send: Callable[[bytes], None],
        clock: SdoClock,
        *,
        timeout_us: int = DEFAULT_TIMEOUT_US,
        block_size: int = MAX_BLOCK_SIZE,
        max_buffer: int = DEFAULT_MAX_BUFFER,
    ) -> None:
        if not 1 <= block_size <= MAX_BLOCK_SIZE:
            raise ValueError(f"block size must be 1..{MAX_BLOCK_SIZE}")
        self.node_id = node_id
        self.access = access
        self.send = send
        self.clock = clock
        #: Transfer time-out in µs of bench time; 0 disables it.
        self.timeout_us = timeout_us
        #: Block size this server asks for in block downloads.
        self.block_size = block_size
        self.max_buffer = max_buffer
        #: Counters for diagnostics: aborts sent, by code.
        self.aborts_sent: dict[int, int] = {}
        self._timer: Any = None
        self._reset()

    # ------------------------------------------------------------------ public

    @property
    def busy(self) -> bool:
        """Whether a transfer is in progress."""
        return self._state is not _State.IDLE

    @property
    def state(self) -> str:
        """Name of the protocol state (for tests and diagnostics)."""
        return self._state.name

    def cancel(self) -> None:
        """Drop any transfer without a frame (e.g. on NMT reset or when SDO is not allowed)."""
        self._reset()

    def abort(self, code: int) -> None:
        """Abort the transfer in progress with `code` (e.g. a device-state change); no-op idle."""
        if self._state is not _State.IDLE:
            self._send_abort(code)

    def on_request(self, data: bytes | bytearray) -> None:
        """Handle one client request (the data of a frame on 0x600+ID)."""
        if len(data) != 8:
            return
        data = bytes(data)
        b0 = data[0]
        state = self._state
        if state is _State.BLK_DOWN_SUB:
            if b0 == 0x80:
                self._reset()
            else:
                self._on_block_segment(data)
            return
        ccs = b0 >> 5
        if ccs == 4:  # abort from the client
            self._reset()
            return
        if ccs == 1:
            self._begin(data)
            self._initiate_download(data)
        elif ccs == 2:
            self._begin(data)
            self._initiate_upload(data)
        elif ccs == 6 and b0 & 0x01 == 0:
            self._begin(data)
            self._initiate_block_download(data)
        elif ccs == 5 and b0 & 0x03 == 0:
            self._begin(data)
            self._initiate_block_upload(data)
        elif ccs == 0 and state is _State.DOWNLOAD:
            self._download_segment(data)
        elif ccs == 3 and state is _State.UPLOAD:
            self._upload_segment(data)
        elif ccs == 6 and state is _State.BLK_DOWN_END:  # cs = 1: end
            self._block_download_end(data)
        elif ccs == 5 and b0 & 0x03 == 3 and state is _State.BLK_UP_START:
            self._arm_timer()
            self._send_sub_block()
        elif ccs == 5 and b0 & 0x03 == 2 and state is _State.BLK_UP_ACK:
            self._block_upload_ack(data)
        elif ccs == 5 and b0 & 0x03 == 1 and state is _State.BLK_UP_END:
            self._reset()
        else:
            if state is _State.IDLE:
                self._index, self._sub = 0, 0
            self._send_abort(BAD_COMMAND)

    # ------------------------------------------------------------ transfers

    def _begin(self, data: bytes) -> None:
        """Start a new transfer, dropping whatever was in progress."""
        self._reset()
        _, self._index, self._sub = _HDR.unpack_from(data)

    def _initiate_download(self, data: bytes) -> None:
        b0 = data[0]
        expedited, sized = b0 & 0x02, b0 & 0x01
        if expedited:
            if sized:
                payload = data[4 : 8 - ((b0 >> 2) & 0x03)]
            else:
                size = None
                if isinstance(self.access, SizedObjectAccess):
                    try:
                        size = self._call(self.access.size_of, self._index, self._sub)
                    except SdoAbort as exc:
                        self._send_abort(exc.code)
                        return
                payload = data[4 : 4 + size] if size is not None and 0 < size <= 4 else data[4:8]
            if self._write(payload):
                self._respond(0x60)
            return
        self._size = _U32.unpack_from(data, 4)[0] if sized else None
        if self._size is not None and self._size > self.max_buffer:
            self._send_abort(OUT_OF_MEMORY)
            return
        self._state = _State.DOWNLOAD
        self._arm_timer()
        self._respond(0x60)

    def _download_segment(self, data: bytes) -> None:
        b0 = data[0]
        toggle = b0 & 0x10
        if toggle != self._toggle:
            self._send_abort(TOGGLE_NOT_ALTERNATED)
            return
        self._buf += data[1 : 8 - ((b0 >> 1) & 0x07)]
        limit = self.max_buffer if self._size is None else self._size
        if len(self._buf) > limit:
            self._send_abort(LENGTH_MISMATCH if self._size is not None else OUT_OF_MEMORY)
            return
        self._toggle ^= 0x10
        if b0 & 0x01:  # last segment
            if self._size is not None and len(self._buf) != self._size:
                self._send_abort(LENGTH_MISMATCH)
                return
            if not self._write(bytes(self._buf)):
                return
            self._reset()
        else:
            self._arm_timer()
        self.send(bytes((0x20 | toggle, 0, 0, 0, 0, 0, 0, 0)))

    def _initiate_upload(self, data: bytes) -> None:
        value = self._read()
        if value is not None:
            self._upload_response(value)

    def _upload_response(self, value: bytes) -> None:
        """Initiate-upload response: expedited for 1–4 bytes, else start a segmented upload."""
        n = len(value)
        if 0 < n <= 4:
            self._respond(0x43 | ((4 - n) << 2), value)
            self._reset()
            return
        self._data = value
        self._pos = 0
        self._state = _State.UPLOAD
        self._arm_timer()
        self._respond(0x41, _U32.pack(n))

    def _upload_segment(self, data: bytes) -> None:
        toggle = data[0] & 0x10
        if toggle != self._toggle:
            self._send_abort(TOGGLE_NOT_ALTERNATED)
            return
        chunk = self._data[self._pos : self._pos + 7]
        self._pos += len(chunk)
        last = self._pos >= len(self._data)
        self._toggle ^= 0x10
        if last:
            self._reset()
        else:
            self._arm_timer()
        self.send(bytes((toggle | ((7 - len(chunk)) << 1) | last,)) + chunk.ljust(7, b"\x00"))

    def _initiate_block_download(self, data: bytes) -> None:
        b0 = data[0]
        self._crc_used = bool(b0 & 0x04)
        self._size = _U32.unpack_from(data, 4)[0] if b0 & 0x02 else None
        if self._size is not None and self._size > self.max_buffer:
            self._send_abort(OUT_OF_MEMORY)
            return
        self._blksize = self.block_size
        self._seq = 0
        self._gap = False
        self._state = _State.BLK_DOWN_SUB
        self._arm_timer()
        self._respond(0xA4, bytes((self._blksize,)))  # sc = 1: server supports CRC

    def _on_block_segment(self, data: bytes) -> None:
        b0 = data[0]
        seq, last = b0 & 0x7F, bool(b0 & 0x80)
        if seq == 0 or seq > self._blksize:
            self._send_abort(INVALID_SEQUENCE)
            return
        self._arm_timer()
        if not self._gap and seq == self._seq + 1:
            self._seq = seq
            self._buf += data[1:8]
            if len(self._buf) > self.max_buffer + 7:
                self._send_abort(OUT_OF_MEMORY)
                return
            if last:
                self._state = _State.BLK_DOWN_END
                self._send_block_ack()
                return
        elif not self._gap:
            self._gap = True  # ignore the rest of this sub-block; the ack asks for a resend
        if seq == self._blksize or last:
            self._send_block_ack()

    def _send_block_ack(self) -> None:
        self.send(bytes((0xA2, self._seq, self._blksize, 0, 0, 0, 0, 0)))
        self._seq = 0
        self._gap = False

    def _block_download_end(self, data: bytes) -> None:
        unused = (data[0] >> 2) & 0x07
        value = bytes(self._buf[: len(self._buf) - unused])
        if self._size is not None and len(value) != self._size:
            self._send_abort(LENGTH_MISMATCH)
            return
        if self._crc_used and crc16_ccitt(value) != struct.unpack_from("<H", data, 1)[0]:
            self._send_abort(CRC_ERROR)
            return
        if self._write(value):
            self._reset()
            self.send(b"\xa1" + bytes(7))

    def _initiate_block_upload(self, data: bytes) -> None:
        b0 = data[0]
        blksize, pst = data[4], data[5]
        if not 1 <= blksize <= MAX_BLOCK_SIZE:
            self._send_abort(INVALID_BLOCK_SIZE)
            return
        value = self._read()
        if value is None:
            return
        if pst and len(value) <= pst:
            self._upload_response(value)  # protocol switch to a normal upload
            return
        self._data = value
        self._crc_used = bool(b0 & 0x04)
        self._blksize = blksize
        self._pos = 0
        self._state = _State.BLK_UP_START
        self._arm_timer()
        self._respond(0xC6, _U32.pack(len(value)))  # sc = 1, s = 1

    def _send_sub_block(self) -> None:
        data, pos = self._data, self._pos
        sent, last = 0, False
        while sent < self._blksize and not last:
            chunk = data[pos : pos + 7]
            pos += 7
            sent += 1
            last = pos >= len(data)
            self.send(bytes(((0x80 if last else 0) | sent,)) + chunk.ljust(7, b"\x00"))
        self._sent, self._sent_last = sent, last
        self._state = _State.BLK_UP_ACK

    def _block_upload_ack(self, data: bytes) -> None:
        ackseq, blksize = data[1], data[2]
        if ackseq > self._sent:
            self._send_abort(INVALID_SEQUENCE)
            return
        if not 1 <= blksize <= MAX_BLOCK_SIZE:
            self._send_abort(INVALID_BLOCK_SIZE)
            return
        self._arm_timer()
        if ackseq == self._sent and self._sent_last:
            length = len(self._data)
            unused = 7 - (length - (length - 1) // 7 * 7) if length else 7
            # Sent even when the client asked for no CRC: CiA 301 lets it ignore the field,
            # and canopen 2.4.1 checks it whenever the server offers CRC (sc = 1).
            crc = crc16_ccitt(self._data)
            self._state = _State.BLK_UP_END
            self.send(struct.pack("<BH5x", 0xC1 | (unused << 2), crc))
            return
        self._pos += ackseq * 7
        self._blksize = blksize
        self._send_sub_block()

    # --------------------------------------------------------------- helpers

    def _reset(self) -> None:
        if self._timer is not None:
            self.clock.cancel(self._timer)
            self._timer = None
        self._state = _State.IDLE
        self._index = 0
        self._sub = 0
        self._toggle = 0
        self._size: int | None = None
        self._buf = bytearray()
        self._data = b""
        self._pos = 0
        self._crc_used = False
        self._blksize = 0
        self._seq = 0
        self._gap = False
        self._sent = 0
        self._sent_last = False

    def _arm_timer(self) -> None:
        if self._timer is not None:
            self.clock.cancel(self._timer)
            self._timer = None
        if self.timeout_us > 0:
            timer = None

            def fire() -> None:
                if self._timer is timer:
                    self._timer = None
                    self._send_abort(TIMEOUT)

            timer = self.clock.call_at(self.clock.now_us + self.timeout_us, fire)
            self._timer = timer

    def _respond(self, command: int, payload: bytes = b"") -> None:
        self.send(_HDR.pack(command, self._index, self._sub) + payload.ljust(4, b"\x00"))

    def _send_abort(self, code: int) -> None:
        index, sub = self._index, self._sub
        self._reset()
        self.aborts_sent[code] = self.aborts_sent.get(code, 0) + 1
        self.send(_FRAME.pack(0x80, index, sub, code))

    def _call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Call into the access object; SdoAbort propagates, anything else becomes one."""
        try:
            return fn(*args)
        except SdoAbort:
            raise
        except Exception as exc:
            log.exception("node %d: SDO access to 0x%04X:%02X failed", self.node_id, *args[:2])
            raise SdoAbort(GENERAL_ERROR, repr(exc)) from exc

    def _read(self) -> bytes | None:
        try:
            value = self._call(self.access.read, self._index, self._sub)
        except SdoAbort as exc:
            self._send_abort(exc.code)
            return None
        if len(value) > self.max_buffer:
            self._send_abort(OUT_OF_MEMORY)
            return None
        return bytes(value)

    def _write(self, data: bytes) -> bool:
        try:
            self._call(self.access.write, self._index, self._sub, data)
        except SdoAbort as exc:
            self._send_abort(exc.code)
            return False
        return True
