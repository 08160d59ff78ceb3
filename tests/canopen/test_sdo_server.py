"""SdoServer: raw-frame unit tests, interoperability with canopen's SDO client, fuzzing.

Raw tests feed 8-byte requests and check each response byte; interoperability tests run
canopen 2.4.1's `RemoteNode` against the server over a python-can `virtual` bus (a harness
thread plays the node's frame plumbing); the fuzz test throws random request sequences at
the server and checks every response is a well-formed SDO server frame.
"""

from __future__ import annotations

import itertools
import logging
import struct
import threading
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError
from hypothesis import given
from hypothesis import strategies as st

import hil.canopen
from hil.canopen import sdo_abort as ab
from hil.canopen.od import ObjectStore
from hil.canopen.sdo_server import SdoServer, StoreAccess, crc16_ccitt

EDS = Path(hil.canopen.__file__).parent / "data" / "generic_301.eds"
NODE_ID = 5
_OD = canopen.import_od(str(EDS), NODE_ID)


class FakeClock:
    """Just enough of BenchClock: call_at / cancel / now_us, advanced by hand."""

    def __init__(self) -> None:
        self.now_us = 0
        self._timers: list[list[Any]] = []  # [due, callback, armed]

    def call_at(self, t_us: int, callback: Callable[[], Any]) -> list[Any]:
        assert t_us >= self.now_us
        timer = [t_us, callback, True]
        self._timers.append(timer)
        return timer

    def cancel(self, timer: list[Any]) -> None:
        timer[2] = False

    def pending(self) -> int:
        return sum(1 for t in self._timers if t[2])

    def advance(self, delta_us: int) -> None:
        target = self.now_us + delta_us
        while True:
            due = [t for t in self._timers if t[2] and t[0] <= target]
            if not due:
                break
            timer = min(due, key=lambda t: t[0])
            timer[2] = False
            self.now_us = timer[0]
            timer[1]()
        self._timers = [t for t in self._timers if t[2]]
        self.now_us = target


class Rig:
    """A server on the generic EDS with its sent frames collected."""

    def __init__(self, access: Any = None, **kwargs: Any) -> None:
        self.store = ObjectStore(_OD)
        self.clock = FakeClock()
        self.sent: list[bytes] = []
        self.server = SdoServer(
            NODE_ID, access or StoreAccess(self.store), self.sent.append, self.clock, **kwargs
        )

    def req(self, *data: int | bytes) -> list[bytes]:
        """Send one request (ints and bytes concatenated, zero-padded to 8) and return responses."""
        frame = b"".join(bytes([d]) if isinstance(d, int) else d for d in data).ljust(8, b"\0")
        start = len(self.sent)
        self.server.on_request(frame)
        return self.sent[start:]

    def one(self, *data: int | bytes) -> bytes:
        responses = self.req(*data)
        assert len(responses) == 1, responses
        return responses[0]


def hdr(index: int, sub: int) -> bytes:
    return struct.pack("<HB", index, sub)


def abort_frame(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBL", 0x80, index, sub, code)


def code_of(frame: bytes) -> int:
    assert frame[0] == 0x80, frame.hex()
    return struct.unpack_from("<L", frame, 4)[0]


@pytest.fixture
def rig() -> Rig:
    return Rig()


# --------------------------------------------------------------------------- expedited


def test_crc16_is_ccitt_xmodem() -> None:
    assert crc16_ccitt(b"123456789") == 0x31C3
    assert crc16_ccitt(b"") == 0
    assert crc16_ccitt(b"6789", crc16_ccitt(b"12345")) == 0x31C3


@pytest.mark.parametrize(
    ("index", "command", "payload"),
    [(0x2000, 0x4F, b"\x12"), (0x2001, 0x4B, b"\x34\x12"), (0x2002, 0x43, b"\x78\x56\x34\x12")],
)
def test_expedited_upload(rig: Rig, index: int, command: int, payload: bytes) -> None:
    assert rig.one(0x40, hdr(index, 0)) == bytes([command]) + hdr(index, 0) + payload.ljust(
        4, b"\0"
    )
    assert not rig.server.busy and rig.clock.pending() == 0


def test_expedited_download_with_size(rig: Rig) -> None:
    assert rig.one(0x2B, hdr(0x2001, 0), b"\xcd\xab\xff\xff") == b"\x60" + hdr(0x2001, 0) + bytes(4)
    assert rig.store.get(0x2001) == 0xABCD
    assert rig.one(0x23, hdr(0x2002, 0), b"\x01\x02\x03\x04")[0] == 0x60
    assert rig.store.get(0x2002) == 0x04030201


def test_expedited_download_without_size_uses_the_entry_size(rig: Rig) -> None:
    assert rig.one(0x22, hdr(0x2000, 0), b"\x07\xee\xee\xee")[0] == 0x60
    assert rig.store.get(0x2000) == 7
    assert rig.one(0x22, hdr(0x200C, 0), b"abcd")[0] == 0x60  # variable length: all 4
    assert rig.store.get(0x200C) == "abcd"


def test_expedited_download_without_size_and_without_size_of() -> None:
    class Plain:
        def __init__(self, store: ObjectStore) -> None:
            self.store = store

        def read(self, index: int, sub: int) -> bytes:
            return self.store.sdo_read(index, sub)

        def write(self, index: int, sub: int, data: bytes) -> None:
            self.store.sdo_check_write(index, sub, data)
            self.store.set_raw(index, sub, data)

    rig = Rig()
    rig.server.access = Plain(rig.store)
    assert code_of(rig.one(0x22, hdr(0x2000, 0), b"\x07")) == ab.LENGTH_MISMATCH
    assert rig.one(0x22, hdr(0x2002, 0), b"\x07\0\0\0")[0] == 0x60


@pytest.mark.parametrize(
    ("request_", "code"),
    [
        ((0x40, hdr(0x3000, 0)), ab.NO_OBJECT),
        ((0x40, hdr(0x2000, 3)), ab.NO_SUBINDEX),
        ((0x40, hdr(0x2008, 0)), ab.WRITE_ONLY),
        ((0x2F, hdr(0x2007, 0), b"\x01"), ab.READ_ONLY),
        ((0x23, hdr(0x2009, 0), b"\x01\0\0\0"), ab.READ_ONLY),
        ((0x2F, hdr(0x2001, 0), b"\x01"), ab.LENGTH_MISMATCH),
        ((0x2B, hdr(0x200A, 0), b"\x05\x00"), ab.VALUE_TOO_LOW),
        ((0x2B, hdr(0x200A, 0), b"\xe9\x03"), ab.VALUE_TOO_HIGH),
        ((0x23, hdr(0x200B, 0), struct.pack("<l", -5000)), ab.VALUE_TOO_LOW),
        ((0x2F, hdr(0x2014, 0), b"\x03"), ab.VALUE_RANGE),
        ((0x23, hdr(0x3000, 0), bytes(4)), ab.NO_OBJECT),
    ],
)
def test_expedited_aborts_carry_index_and_sub(rig: Rig, request_: tuple, code: int) -> None:
    index, sub = struct.unpack_from("<HB", request_[1])
    before = rig.store.snapshot()
    assert rig.one(*request_) == abort_frame(index, sub, code)
    assert rig.store.snapshot() == before
    assert not rig.server.busy and rig.server.aborts_sent == {code: 1}


# --------------------------------------------------------------------------- segmented


def upload_segments(rig: Rig, index: int, sub: int) -> bytes:
    first = rig.one(0x40, hdr(index, sub))
    assert first[:4] == b"\x41" + hdr(index, sub)
    size = struct.unpack_from("<L", first, 4)[0]
    data = b""
    for toggle in itertools.cycle((0x00, 0x10)):
        seg = rig.one(0x60 | toggle)
        assert seg[0] & 0xE0 == 0 and seg[0] & 0x10 == toggle
        n = (seg[0] >> 1) & 7
        data += seg[1 : 8 - n]
        if seg[0] & 1:
            break
        assert n == 0
    assert len(data) == size
    return data


def test_segmented_upload(rig: Rig) -> None:
    assert upload_segments(rig, 0x200C, 0) == b"hello HIL"
    assert upload_segments(rig, 0x200D, 0) == rig.store.get_raw(0x200D)
    assert not rig.server.busy and rig.clock.pending() == 0


def test_segmented_upload_of_empty_value(rig: Rig) -> None:
    assert rig.one(0x40, hdr(0x2015, 0)) == b"\x41" + hdr(0x2015, 0) + bytes(4)
    assert rig.one(0x60) == b"\x0f" + bytes(7)  # n = 7, c = 1
    assert not rig.server.busy


def download_segments(rig: Rig, index: int, data: bytes, sized: bool = True) -> bytes:
    """Download `data`; return the last response."""
    init = struct.pack("<BHBL", 0x21 if sized else 0x20, index, 0, len(data) if sized else 0)
    assert rig.one(init) == b"\x60" + hdr(index, 0) + bytes(4)
    chunks = [data[i : i + 7] for i in range(0, len(data), 7)] or [b""]
    for i, chunk in enumerate(chunks):
        toggle = 0x10 * (i % 2)
        last = i == len(chunks) - 1
        response = rig.one(toggle | ((7 - len(chunk)) << 1) | last, chunk)
        if response[0] == 0x80:
            return response
        assert response == bytes([0x20 | toggle]) + bytes(7)
    return response


@pytest.mark.parametrize("sized", [True, False])
@pytest.mark.parametrize("length", [0, 5, 7, 14, 100, 1200])
def test_segmented_download(rig: Rig, sized: bool, length: int) -> None:
    data = bytes((i * 13) & 0xFF for i in range(length))
    download_segments(rig, 0x200D, data, sized)
    assert rig.store.get_raw(0x200D) == data
    assert not rig.server.busy and rig.clock.pending() == 0


def test_segmented_download_of_a_fixed_size_value(rig: Rig) -> None:
    download_segments(rig, 0x2002, b"\x01\x02\x03\x04")
    assert rig.store.get(0x2002) == 0x04030201
    assert code_of(download_segments(rig, 0x2002, b"\x01\x02\x03")) == ab.LENGTH_MISMATCH
    assert code_of(download_segments(rig, 0x2007, b"\x01\x02\x03\x04")) == ab.READ_ONLY


def test_segmented_download_size_mismatch(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 10))
    assert rig.one(0x00, b"1234567")[0] == 0x20
    assert rig.one(0x10 | (5 << 1) | 1, b"89") == abort_frame(0x200D, 0, ab.LENGTH_MISMATCH)
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 3))
    assert rig.one(0x00, b"1234567") == abort_frame(0x200D, 0, ab.LENGTH_MISMATCH)


def test_download_toggle_error(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    assert rig.one(0x00, b"1234567")[0] == 0x20
    assert rig.one(0x00, b"1234567") == abort_frame(0x200D, 0, ab.TOGGLE_NOT_ALTERNATED)
    assert not rig.server.busy
    assert code_of(rig.one(0x10, b"1234567")) == ab.BAD_COMMAND  # the transfer is gone


def test_upload_toggle_error(rig: Rig) -> None:
    rig.one(0x40, hdr(0x200C, 0))
    assert rig.one(0x70) == abort_frame(0x200C, 0, ab.TOGGLE_NOT_ALTERNATED)
    assert not rig.server.busy


def test_upload_toggle_error_on_a_later_segment(rig: Rig) -> None:
    rig.one(0x40, hdr(0x200D, 0))
    rig.one(0x60)
    rig.one(0x70)
    assert rig.one(0x70) == abort_frame(0x200D, 0, ab.TOGGLE_NOT_ALTERNATED)


def test_download_over_max_buffer() -> None:
    rig = Rig(max_buffer=10)
    assert rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 11)) == abort_frame(
        0x200D, 0, ab.OUT_OF_MEMORY
    )
    rig.one(struct.pack("<BHBL", 0x20, 0x200D, 0, 0))
    rig.one(0x00, b"1234567")
    assert rig.one(0x10, b"1234567") == abort_frame(0x200D, 0, ab.OUT_OF_MEMORY)
    assert rig.one(0x40, hdr(0x200D, 0)) == abort_frame(0x200D, 0, ab.OUT_OF_MEMORY)


def test_variable_length_over_maximum_is_refused_at_the_end() -> None:
    rig = Rig()
    rig.store = ObjectStore(_OD, max_lengths={(0x200D, 0): 20})
    rig.server.access = StoreAccess(rig.store)
    assert code_of(download_segments(rig, 0x200D, bytes(21))) == ab.LENGTH_TOO_HIGH
    download_segments(rig, 0x200D, bytes(20))


# --------------------------------------------------------------------------- commands


@pytest.mark.parametrize(
    "first", [0x00, 0x10, 0x01, 0x60, 0x70, 0xA1, 0xA2, 0xA3, 0xC1, 0xE0, 0xFF]
)
def test_out_of_place_commands_in_idle(rig: Rig, first: int) -> None:
    assert rig.one(first, b"\x11\x22\x33") == abort_frame(0, 0, ab.BAD_COMMAND)


def test_wrong_segment_command_aborts_the_transfer(rig: Rig) -> None:
    rig.one(0x40, hdr(0x200C, 0))
    assert rig.one(0x00, b"1234567") == abort_frame(0x200C, 0, ab.BAD_COMMAND)
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    assert rig.one(0x60) == abort_frame(0x200D, 0, ab.BAD_COMMAND)
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    assert rig.one(0xE0) == abort_frame(0x200D, 0, ab.BAD_COMMAND)


def test_client_abort_ends_the_transfer_silently(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    assert rig.req(abort_frame(0x200D, 0, ab.GENERAL_ERROR)) == []
    assert not rig.server.busy and rig.clock.pending() == 0
    assert rig.req(abort_frame(0, 0, ab.GENERAL_ERROR)) == []  # in idle: ignored
    before = rig.store.get_raw(0x200D)
    assert code_of(rig.one(0x01)) == ab.BAD_COMMAND
    assert rig.store.get_raw(0x200D) == before


def test_new_initiate_replaces_a_transfer_in_progress(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    rig.one(0x00, b"1234567")
    assert upload_segments(rig, 0x200C, 0) == b"hello HIL"
    rig.one(0x40, hdr(0x200D, 0))
    rig.one(0x60)
    download_segments(rig, 0x200C, b"new text")
    assert rig.store.get(0x200C) == "new text"


@pytest.mark.parametrize("length", [0, 1, 7, 9])
def test_frames_not_8_bytes_long_are_ignored(rig: Rig, length: int) -> None:
    rig.server.on_request(bytes([0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0, 0])[:length])
    assert rig.sent == []


def test_access_exceptions_become_general_error(caplog: pytest.LogCaptureFixture) -> None:
    class Broken:
        def read(self, index: int, sub: int) -> bytes:
            raise RuntimeError("device hook bug")

        def write(self, index: int, sub: int, data: bytes) -> None:
            raise ZeroDivisionError

        def size_of(self, index: int, sub: int) -> int | None:
            raise RuntimeError("size bug")

    rig = Rig(access=Broken())
    with caplog.at_level(logging.ERROR, logger="hil.canopen.sdo_server"):
        assert code_of(rig.one(0x40, hdr(0x2000, 0))) == ab.GENERAL_ERROR
        assert code_of(rig.one(0x2F, hdr(0x2000, 0), b"\x01")) == ab.GENERAL_ERROR
        assert code_of(rig.one(0x22, hdr(0x2000, 0), b"\x01")) == ab.GENERAL_ERROR
    assert "device hook bug" in caplog.text


def test_server_abort_and_cancel(rig: Rig) -> None:
    rig.server.abort(ab.DEVICE_STATE)
    assert rig.sent == []
    rig.one(0x40, hdr(0x200C, 0))
    rig.server.abort(ab.DEVICE_STATE)
    assert rig.sent[-1] == abort_frame(0x200C, 0, ab.DEVICE_STATE)
    rig.one(0x40, hdr(0x200C, 0))
    rig.server.cancel()
    assert not rig.server.busy and rig.clock.pending() == 0 and len(rig.sent) == 3


# --------------------------------------------------------------------------- time-out


def test_timeout_of_a_segmented_download(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0x21, 0x200D, 0, 20))
    rig.clock.advance(600_000)
    rig.one(0x00, b"1234567")  # restarts the timer
    rig.clock.advance(999_999)
    assert len(rig.sent) == 2
    rig.clock.advance(1)
    assert rig.sent[-1] == abort_frame(0x200D, 0, ab.TIMEOUT)
    assert not rig.server.busy and rig.clock.pending() == 0
    assert code_of(rig.one(0x10, b"1234567")) == ab.BAD_COMMAND


def test_timeout_is_configurable_and_can_be_off() -> None:
    rig = Rig(timeout_us=5_000)
    rig.one(0x40, hdr(0x200C, 0))
    rig.clock.advance(5_000)
    assert code_of(rig.sent[-1]) == ab.TIMEOUT
    rig = Rig(timeout_us=0)
    rig.one(0x40, hdr(0x200C, 0))
    assert rig.clock.pending() == 0
    rig.clock.advance(10**9)
    assert rig.server.busy


@pytest.mark.parametrize(
    "start",
    [
        lambda r: r.one(0x40, hdr(0x200D, 0)),
        lambda r: r.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 100)),
        lambda r: r.one(0xA4, hdr(0x200D, 0), 127, 0),
        lambda r: (r.one(0xA4, hdr(0x200D, 0), 4, 0), r.req(0xA3)),
        lambda r: (r.one(0xC6, hdr(0x2000, 0), b"\x01\0\0\0"), r.req(0x81, b"\x01")),
    ],
)
def test_timeout_in_every_state(start: Callable[[Rig], Any]) -> None:
    rig = Rig()
    start(rig)
    assert rig.server.busy
    rig.clock.advance(1_000_000)
    assert code_of(rig.sent[-1]) == ab.TIMEOUT and not rig.server.busy


def test_timeout_with_the_real_bench_clock() -> None:
    from hil.canopen.clock import BenchClock

    clock = BenchClock()
    sent: list[bytes] = []
    server = SdoServer(NODE_ID, StoreAccess(ObjectStore(_OD)), sent.append, clock)
    server.on_request(b"\x40" + hdr(0x200C, 0) + bytes(4))
    clock.advance_to(999_999)
    assert len(sent) == 1
    clock.advance_to(1_000_000)
    assert sent[-1] == abort_frame(0x200C, 0, ab.TIMEOUT)
    server.on_request(b"\x40" + hdr(0x200C, 0) + bytes(4))
    server.on_request(b"\x80" + bytes(7))
    assert clock.next_due() is None


# --------------------------------------------------------------------------- block download


def block_download(
    rig: Rig,
    index: int,
    data: bytes,
    *,
    crc: bool = True,
    sized: bool = True,
    lose: set[int] | None = None,
) -> list[bytes]:
    """Run a block download as a client would (resending after a short ack); return acks."""
    command = 0xC0 | (0x04 if crc else 0) | (0x02 if sized else 0)
    response = rig.one(struct.pack("<BHBL", command, index, 0, len(data) if sized else 0))
    assert response[:4] == b"\xa4" + hdr(index, 0)
    blksize = response[4]
    assert 1 <= blksize <= 127
    chunks = [data[i : i + 7] for i in range(0, len(data), 7)] or [b""]
    lose = set(lose or ())
    acks: list[bytes] = []
    pos, sent_total = 0, 0
    while pos < len(chunks):
        block = chunks[pos : pos + blksize]
        result: list[bytes] = []
        for seq, chunk in enumerate(block, 1):
            sent_total += 1
            last = pos + seq == len(chunks)
            if sent_total in lose:
                continue
            result = rig.req(bytes([seq | (0x80 if last else 0)]) + chunk.ljust(7, b"\0"))
            if result and result[0][0] == 0x80:
                return result
        if not result:  # the frame that ends the sub-block was lost: client would time out
            raise AssertionError("no acknowledge")
        ack = result[0]
        assert ack[0] == 0xA2 and len(result) == 1
        acks.append(ack)
        pos += ack[1]
        blksize = ack[2]
    unused = 7 - len(chunks[-1])
    end = struct.pack("<BH5x", 0xC1 | (unused << 2), crc16_ccitt(data) if crc else 0)
    acks.append(rig.one(end))
    return acks


@pytest.mark.parametrize("length", [0, 1, 7, 8, 126 * 7, 127 * 7, 127 * 7 + 1, 1200, 3000])
def test_block_download(rig: Rig, length: int) -> None:
    data = bytes((i * 29 + 3) & 0xFF for i in range(length))
    acks = block_download(rig, 0x200D, data)
    assert acks[-1] == b"\xa1" + bytes(7)
    assert rig.store.get_raw(0x200D) == data
    assert not rig.server.busy and rig.clock.pending() == 0


@pytest.mark.parametrize(("crc", "sized"), [(False, True), (True, False), (False, False)])
def test_block_download_without_crc_or_size(rig: Rig, crc: bool, sized: bool) -> None:
    data = bytes(range(200))
    assert block_download(rig, 0x200D, data, crc=crc, sized=sized)[-1][0] == 0xA1
    assert rig.store.get_raw(0x200D) == data


def test_block_download_sub_blocks_of_the_configured_size() -> None:
    rig = Rig(block_size=4)
    data = bytes(range(100))
    acks = block_download(rig, 0x200D, data)
    assert [a[1] for a in acks[:-1]] == [4, 4, 4, 3]
    assert all(a[2] == 4 for a in acks[:-1])
    assert rig.store.get_raw(0x200D) == data


@pytest.mark.parametrize("lost", [1, 2, 3, 126, 127 + 5])
def test_block_download_gap_is_reacknowledged_and_resent(rig: Rig, lost: int) -> None:
    data = bytes((i * 7) & 0xFF for i in range(1500))
    acks = block_download(rig, 0x200D, data, lose={lost})
    first_short = next(a for a in acks if a[1] != 127)
    assert first_short[1] == (lost - 1) % 127
    assert acks[-1][0] == 0xA1
    assert rig.store.get_raw(0x200D) == data


def test_block_download_reordered_segments_are_not_spliced(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 35))
    for seq in (1, 2, 4, 3):
        assert rig.req(bytes([seq]) + bytes([seq]) * 7) == []
    assert rig.one(bytes([0x85]) + b"\x05" * 7) == b"\xa2\x02\x7f" + bytes(5)
    for seq, byte in ((1, 3), (2, 4)):
        assert rig.req(bytes([seq]) + bytes([byte]) * 7) == []
    assert rig.one(bytes([0x83]) + b"\x05" * 7) == b"\xa2\x03\x7f" + bytes(5)
    data = b"".join(bytes([b]) * 7 for b in range(1, 6))
    assert rig.one(struct.pack("<BH5x", 0xC1, crc16_ccitt(data))) == b"\xa1" + bytes(7)
    assert rig.store.get_raw(0x200D) == data


@pytest.mark.parametrize("seq", [0, 5, 127])
def test_block_download_invalid_sequence_number(seq: int) -> None:
    rig = Rig(block_size=4)
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 100))
    rig.req(0x01, b"abcdefg")
    assert rig.one(seq, b"abcdefg") == abort_frame(0x200D, 0, ab.INVALID_SEQUENCE)
    assert not rig.server.busy


def test_block_download_crc_error(rig: Rig) -> None:
    before = rig.store.get_raw(0x200D)
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 10))
    rig.req(0x01, b"abcdefg")
    assert rig.one(0x82, b"hij")[:3] == b"\xa2\x02\x7f"
    good = crc16_ccitt(b"abcdefghij")
    assert rig.one(struct.pack("<BH5x", 0xC1 | (4 << 2), good ^ 1)) == abort_frame(
        0x200D, 0, ab.CRC_ERROR
    )
    assert rig.store.get_raw(0x200D) == before


def test_block_download_crc_ignored_when_client_does_not_support_it(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0xC2, 0x200D, 0, 3))
    rig.one(0x81, b"abc")
    assert rig.one(struct.pack("<BH5x", 0xC1 | (4 << 2), 0xBEEF))[0] == 0xA1
    assert rig.store.get_raw(0x200D) == b"abc"


def test_block_download_bytes_not_valid_and_size_mismatch(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 10))
    rig.req(0x01, b"abcdefg")
    rig.one(0x82, b"hij")
    assert rig.one(struct.pack("<BH5x", 0xC1 | (5 << 2), crc16_ccitt(b"abcdefghi"))) == (
        abort_frame(0x200D, 0, ab.LENGTH_MISMATCH)
    )


def test_block_download_refused_by_the_object(rig: Rig) -> None:
    assert block_download(rig, 0x2007, b"\x01\x02\x03\x04")[-1] == abort_frame(
        0x2007, 0, ab.READ_ONLY
    )
    assert block_download(rig, 0x2001, b"\x01\x02\x03")[-1] == abort_frame(
        0x2001, 0, ab.LENGTH_MISMATCH
    )


def test_block_download_out_of_memory() -> None:
    rig = Rig(max_buffer=20)
    assert rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 21)) == abort_frame(
        0x200D, 0, ab.OUT_OF_MEMORY
    )
    rig.one(struct.pack("<BHBL", 0xC4, 0x200D, 0, 0))
    for seq in (1, 2, 3):
        assert rig.req(seq, b"abcdefg") == []
    assert rig.one(4, b"abcdefg") == abort_frame(0x200D, 0, ab.OUT_OF_MEMORY)


def test_block_download_client_abort_during_sub_block(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 100))
    rig.req(0x01, b"abcdefg")
    assert rig.req(abort_frame(0x200D, 0, ab.GENERAL_ERROR)) == []
    assert not rig.server.busy


def test_block_download_end_expected_but_other_command(rig: Rig) -> None:
    rig.one(struct.pack("<BHBL", 0xC6, 0x200D, 0, 3))
    rig.one(0x81, b"abc")
    assert rig.one(0x60) == abort_frame(0x200D, 0, ab.BAD_COMMAND)


# --------------------------------------------------------------------------- block upload


def block_upload(
    rig: Rig,
    index: int,
    *,
    blksize: int = 127,
    crc: bool = True,
    drop_after: dict[int, int] | None = None,
) -> tuple[bytes, int, list[int]]:
    """Block-upload (index, 0) as a client; `drop_after[block] = k` acks only k segments of
    that sub-block (forcing a resend). Returns (data, CRC from the server, segments per block)."""
    first = rig.one(0xA0 | (0x04 if crc else 0), hdr(index, 0), blksize, 0)
    assert first[:4] == b"\xc6" + hdr(index, 0)
    size = struct.unpack_from("<L", first, 4)[0]
    drop_after = dict(drop_after or {})
    segments = rig.req(0xA3)
    data = b""
    counts: list[int] = []
    for block in itertools.count():
        counts.append(len(segments))
        assert [s[0] & 0x7F for s in segments] == list(range(1, len(segments) + 1))
        assert all(s[0] & 0x80 == 0 for s in segments[:-1])
        keep = drop_after.get(block, len(segments))
        data += b"".join(s[1:] for s in segments[:keep])
        last = segments[-1][0] & 0x80 and keep == len(segments)
        responses = rig.req(0xA2, keep, blksize)
        if last:
            assert len(responses) == 1 and responses[0][0] & 0xE3 == 0xC1
            end = responses[0]
            unused = (end[0] >> 2) & 7
            data = data[: len(data) - unused]
            assert len(data) == size
            assert rig.req(0xA1) == []
            assert not rig.server.busy and rig.clock.pending() == 0
            return data, struct.unpack_from("<H", end, 1)[0], counts
        segments = responses


@pytest.mark.parametrize("length", [0, 1, 5, 7, 8, 127 * 7, 127 * 7 + 1, 1200, 3000])
def test_block_upload(rig: Rig, length: int) -> None:
    value = bytes((i * 31 + 1) & 0xFF for i in range(length))
    rig.store.set_raw(0x200D, 0, value)
    data, crc, counts = block_upload(rig, 0x200D)
    assert data == value and crc == crc16_ccitt(value)
    assert sum(counts) == max(1, -(-length // 7))


def test_block_upload_without_crc_still_sends_the_crc(rig: Rig) -> None:
    data, crc, _ = block_upload(rig, 0x200D, crc=False)
    assert data == rig.store.get_raw(0x200D) and crc == crc16_ccitt(data)


def test_block_upload_small_blocks_and_resend(rig: Rig) -> None:
    value = rig.store.get_raw(0x200D)
    data, crc, counts = block_upload(rig, 0x200D, blksize=10, drop_after={0: 3, 2: 0, 5: 9})
    assert data == value and crc == crc16_ccitt(value)
    assert counts[:7] == [10] * 7


@pytest.mark.parametrize("blksize", [0, 128, 255])
def test_block_upload_invalid_block_size(rig: Rig, blksize: int) -> None:
    assert rig.one(0xA4, hdr(0x200D, 0), blksize, 0) == abort_frame(
        0x200D, 0, ab.INVALID_BLOCK_SIZE
    )
    rig.one(0xA4, hdr(0x200D, 0), 10, 0)
    rig.req(0xA3)
    assert rig.one(0xA2, 10, blksize) == abort_frame(0x200D, 0, ab.INVALID_BLOCK_SIZE)


def test_block_upload_ack_beyond_what_was_sent(rig: Rig) -> None:
    rig.one(0xA4, hdr(0x200D, 0), 10, 0)
    assert len(rig.req(0xA3)) == 10
    assert rig.one(0xA2, 11, 10) == abort_frame(0x200D, 0, ab.INVALID_SEQUENCE)


def test_block_upload_refused_by_the_object(rig: Rig) -> None:
    assert rig.one(0xA4, hdr(0x2008, 0), 127, 0) == abort_frame(0x2008, 0, ab.WRITE_ONLY)
    assert rig.one(0xA4, hdr(0x3000, 0), 127, 0) == abort_frame(0x3000, 0, ab.NO_OBJECT)


def test_block_upload_protocol_switch(rig: Rig) -> None:
    # size 4 <= pst: expedited upload response
    assert rig.one(0xA4, hdr(0x2002, 0), 127, 4) == b"\x43" + hdr(0x2002, 0) + b"\x78\x56\x34\x12"
    assert not rig.server.busy
    # 9 bytes <= pst 20: segmented upload follows
    assert rig.one(0xA4, hdr(0x200C, 0), 127, 20) == b"\x41" + hdr(0x200C, 0) + b"\x09\0\0\0"
    assert rig.one(0x60) == b"\x00hello H"
    assert rig.one(0x70) == b"\x1b" + b"IL" + bytes(5)
    # 9 bytes > pst 8: block upload
    assert rig.one(0xA4, hdr(0x200C, 0), 127, 8)[0] == 0xC6


def test_block_upload_wrong_command_in_each_phase(rig: Rig) -> None:
    rig.one(0xA4, hdr(0x200D, 0), 10, 0)
    assert rig.one(0xA2, 0, 10) == abort_frame(0x200D, 0, ab.BAD_COMMAND)  # ack before start
    rig.one(0xA4, hdr(0x200D, 0), 10, 0)
    rig.req(0xA3)
    assert rig.one(0xA3) == abort_frame(0x200D, 0, ab.BAD_COMMAND)  # start again
    rig.one(0xA4, hdr(0x2000, 0), 10, 0)
    rig.req(0xA3)
    assert rig.one(0xA2, 1, 10)[0] == 0xC1 | (6 << 2)
    assert rig.one(0x60) == abort_frame(0x2000, 0, ab.BAD_COMMAND)  # not the end response


def test_block_upload_client_abort(rig: Rig) -> None:
    rig.one(0xA4, hdr(0x200D, 0), 10, 0)
    rig.req(0xA3)
    assert rig.req(0x80, bytes(7)) == []
    assert not rig.server.busy


# --------------------------------------------------------------------------- canopen master


@pytest.fixture
def remote() -> Iterator[tuple[canopen.RemoteNode, ObjectStore]]:
    """canopen's RemoteNode talking to our SdoServer over a virtual bus."""
    channel = f"sdo-{uuid.uuid4().hex}"
    store = ObjectStore(canopen.import_od(str(EDS), NODE_ID))
    server_bus = can.Bus(interface="virtual", channel=channel)
    lock = threading.Lock()

    def send(data: bytes) -> None:
        server_bus.send(
            can.Message(arbitration_id=0x580 + NODE_ID, data=data, is_extended_id=False)
        )

    server = SdoServer(NODE_ID, StoreAccess(store), send, FakeClock())
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            msg = server_bus.recv(timeout=0.02)
            if msg is not None and msg.arbitration_id == 0x600 + NODE_ID:
                with lock:
                    server.on_request(bytes(msg.data))

    thread = threading.Thread(target=serve, name="sdo-harness", daemon=True)
    thread.start()
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02  # quick teardown
    network.connect(interface="virtual", channel=channel)
    node = canopen.RemoteNode(NODE_ID, str(EDS))
    node.sdo.RESPONSE_TIMEOUT = 2.0  # a loaded CI machine (benches on the other worker)
    network.add_node(node)
    try:
        yield node, store
    finally:
        network.disconnect()
        stop.set()
        thread.join(2)
        server_bus.shutdown()


def test_canopen_expedited(remote: tuple[canopen.RemoteNode, ObjectStore]) -> None:
    node, store = remote
    assert node.sdo[0x2000].raw == 0x12
    assert node.sdo[0x2003].raw == -5
    assert node.sdo[0x2006].raw == 1.5
    assert node.sdo[0x1018][2].raw == 0x301
    assert node.sdo[0x1014].raw == 0x80 + NODE_ID
    node.sdo[0x2005].raw = -123456
    node.sdo[0x2006].raw = -2.25
    node.sdo[0x200E][2].raw = 0xBEEF
    assert store.get(0x2005) == -123456 and store.get(0x2006) == -2.25
    assert store.get(0x200E, 2) == 0xBEEF
    assert node.sdo.upload(0x2001, 0) == b"\x34\x12"
    node.sdo.download(0x2001, 0, b"\x01\x02")
    assert store.get(0x2001) == 0x0201


def test_canopen_segmented(remote: tuple[canopen.RemoteNode, ObjectStore]) -> None:
    node, store = remote
    assert node.sdo[0x200C].raw == "hello HIL"
    assert node.sdo[0x1008].raw == "Generic CiA 301 device"
    assert node.sdo.upload(0x200D, 0) == store.get_raw(0x200D)
    data = bytes((i * 3) & 0xFF for i in range(1000))
    node.sdo.download(0x200D, 0, data)
    assert store.get_raw(0x200D) == data
    node.sdo.download(0x2002, 0, b"\x0a\x0b\x0c\x0d", force_segment=True)
    assert store.get(0x2002) == 0x0D0C0B0A
    node.sdo[0x200C].raw = "a longer visible string"
    assert store.get(0x200C) == "a longer visible string"
    assert node.sdo.upload(0x2015, 0) == b""
    with node.sdo.open(0x200D, 0, "wb") as fp:  # size not indicated: ends with an empty segment
        fp.write(data[:100])
    assert store.get_raw(0x200D) == data[:100]


@pytest.mark.parametrize("crc", [True, False])
@pytest.mark.parametrize("length", [1, 7, 889, 890, 2500])
def test_canopen_block_transfers(
    remote: tuple[canopen.RemoteNode, ObjectStore], crc: bool, length: int
) -> None:
    node, store = remote
    data = bytes((i * 17 + length) & 0xFF for i in range(length))
    with node.sdo[0x200D].open(
        "wb", block_transfer=True, size=len(data), request_crc_support=crc
    ) as fp:
        fp.write(data)
    assert store.get_raw(0x200D) == data
    with node.sdo[0x200D].open("rb", block_transfer=True, request_crc_support=crc) as fp:
        assert fp.read() == data


def test_canopen_block_upload_of_the_default_domain(
    remote: tuple[canopen.RemoteNode, ObjectStore],
) -> None:
    node, store = remote
    with node.sdo.open(0x200D, 0, "rb", block_transfer=True) as fp:
        assert fp.read() == store.get_raw(0x200D)


@pytest.mark.parametrize(
    ("action", "code"),
    [
        (lambda n: n.sdo.upload(0x3000, 0), ab.NO_OBJECT),
        (lambda n: n.sdo.upload(0x2000, 1), ab.NO_SUBINDEX),
        (lambda n: n.sdo.upload(0x2008, 0), ab.WRITE_ONLY),
        (lambda n: n.sdo.download(0x2007, 0, b"\0\0\0\0"), ab.READ_ONLY),
        (lambda n: n.sdo.download(0x2009, 0, b"\0\0\0\0"), ab.READ_ONLY),
        (lambda n: n.sdo.download(0x2001, 0, b"\0\0\0"), ab.LENGTH_MISMATCH),
        (lambda n: n.sdo.download(0x2001, 0, b"\0\0\0\0\0\0\0\0\0"), ab.LENGTH_MISMATCH),
        (lambda n: n.sdo.download(0x200A, 0, struct.pack("<H", 9)), ab.VALUE_TOO_LOW),
        (lambda n: n.sdo.download(0x200A, 0, struct.pack("<H", 1001)), ab.VALUE_TOO_HIGH),
        (lambda n: n.sdo.download(0x200B, 0, struct.pack("<l", 2000)), ab.VALUE_TOO_HIGH),
        (lambda n: n.sdo.download(0x200D, 0, bytes(5000)), ab.LENGTH_TOO_HIGH),
        (lambda n: n.sdo.download(0x1018, 1, b"\0\0\0\0"), ab.READ_ONLY),
        (lambda n: n.sdo.open(0x3000, 0, "rb", block_transfer=True), ab.NO_OBJECT),
        (lambda n: n.sdo.open(0x2008, 0, "rb", block_transfer=True), ab.WRITE_ONLY),
        (lambda n: _block_write(n, 0x2007, b"\1\2\3\4"), ab.READ_ONLY),
        (lambda n: _block_write(n, 0x2002, b"\1\2\3"), ab.LENGTH_MISMATCH),
        (lambda n: _block_write(n, 0x200D, bytes(5000)), ab.LENGTH_TOO_HIGH),
    ],
)
def test_canopen_sees_abort_codes(
    remote: tuple[canopen.RemoteNode, ObjectStore], action: Callable[[Any], Any], code: int
) -> None:
    node, store = remote
    before = store.snapshot()
    with pytest.raises(SdoAbortedError) as info:
        action(node)
    assert info.value.code == code
    assert store.snapshot() == before
    assert node.sdo[0x2000].raw == 0x12  # the server is ready for the next transfer


def _block_write(node: canopen.RemoteNode, index: int, data: bytes) -> None:
    with node.sdo.open(index, 0, "wb", block_transfer=True, size=len(data)) as fp:
        fp.write(data)


def test_canopen_range_abort_through_raw(remote: tuple[canopen.RemoteNode, ObjectStore]) -> None:
    node, _ = remote
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x200A].raw = 5  # canopen only logs a warning for the limit, then sends
    assert info.value.code == ab.VALUE_TOO_LOW


# --------------------------------------------------------------------------- fuzzing

_KEYS = list(ObjectStore(_OD))
_keys = st.one_of(
    st.sampled_from(
        [
            (0x200D, 0),
            (0x200C, 0),
            (0x2000, 0),
            (0x2002, 0),
            (0x2007, 0),
            (0x2008, 0),
            (0x2015, 0),
            (0x3000, 0),
            (0x2000, 1),
        ]
    ),
    st.sampled_from(_KEYS),
    st.tuples(st.integers(0, 0xFFFF), st.integers(0, 255)),
)
_small_u32 = st.one_of(st.integers(0, 40), st.integers(0, 2**32 - 1)).map(
    lambda n: struct.pack("<L", n)
)
_b = st.binary(min_size=7, max_size=7)


def _init(commands: list[int], tail: st.SearchStrategy[bytes]) -> st.SearchStrategy[bytes]:
    return st.builds(
        lambda b0, key, t: bytes([b0]) + struct.pack("<HB", *key) + t,
        st.sampled_from(commands),
        _keys,
        tail,
    )


_frames = st.one_of(
    _init([0x20, 0x21, 0x22, 0x23, 0x27, 0x2B, 0x2F], _small_u32),  # initiate download
    st.builds(lambda b0, d: bytes([b0]) + d, st.integers(0, 0x1F), _b),  # download segment
    _init([0x40], st.just(bytes(4))),  # initiate upload
    st.sampled_from([b"\x60" + bytes(7), b"\x70" + bytes(7)]),  # upload segment
    _init([0xC0, 0xC2, 0xC4, 0xC6], _small_u32),  # initiate block download
    st.builds(  # block download segment
        lambda seq, c, d: bytes([seq | (0x80 if c else 0)]) + d,
        st.integers(1, 6),
        st.booleans(),
        _b,
    ),
    st.builds(
        lambda n, crc: struct.pack("<BH5x", 0xC1 | (n << 2), crc),  # block download end
        st.integers(0, 7),
        st.integers(0, 0xFFFF),
    ),
    _init(
        [0xA0, 0xA4],
        st.tuples(
            st.sampled_from([0, 1, 2, 4, 127, 128]),  # block upload
            st.sampled_from([0, 0, 0, 4, 10, 255]),
        ).map(lambda t: bytes([t[0], t[1], 0, 0])),
    ),
    st.just(b"\xa3" + bytes(7)),  # block upload start
    st.builds(
        lambda a, b: bytes([0xA2, a, b]) + bytes(5),  # block upload ack
        st.integers(0, 8),
        st.sampled_from([0, 1, 4, 127, 128]),
    ),
    st.just(b"\xa1" + bytes(7)),  # block upload end response
    st.just(b"\x80" + bytes(7)),  # abort
    st.binary(min_size=8, max_size=8),  # anything
)
_UPLOAD_INIT = {0x41, 0x43, 0x47, 0x4B, 0x4F}


def _check_response(frame: bytes, request: bytes | None) -> None:
    assert len(frame) == 8
    b0 = frame[0]
    if b0 == 0x80:
        assert struct.unpack_from("<L", frame, 4)[0] in ab.ABORT_NAMES
        return
    if b0 in _UPLOAD_INIT or b0 in (0x60, 0xA4, 0xC6):  # initiate responses echo the address
        assert request is not None and frame[1:4] == request[1:4]
        if b0 == 0xA4:
            assert 1 <= frame[4] <= 127
        return
    if b0 == 0xA2:
        assert frame[1] <= frame[2] and 1 <= frame[2] <= 127
        return
    assert b0 < 0x20 or b0 in (0x20, 0x30, 0xA1) or (b0 & 0xE3 == 0xC1), frame.hex()


def _next_frame(data: st.DataObject, state: str, next_seq: int, segments: int) -> bytes | int:
    """A request that fits the server's state most of the time, anything otherwise."""
    if data.draw(st.integers(0, 9), label="kind") < 3:
        return data.draw(st.one_of(_frames, st.sampled_from([250_000, 1_000_000])))
    b = data.draw(_b)
    if state == "DOWNLOAD":
        return bytes([data.draw(st.integers(0, 0x1F))]) + b
    if state == "UPLOAD":
        return data.draw(st.sampled_from([b"\x60", b"\x70"])) + bytes(7)
    if state == "BLK_DOWN_SUB":
        seq = data.draw(st.one_of(st.just(next_seq), st.integers(0, 8)))
        return bytes([seq | (0x80 if data.draw(st.integers(0, 3)) == 0 else 0)]) + b
    if state == "BLK_DOWN_END":
        return data.draw(_frames.filter(lambda f: f[0] & 0xE3 == 0xC1) | st.just(b"\xc1" + b))
    if state == "BLK_UP_START":
        return b"\xa3" + bytes(7)
    if state == "BLK_UP_ACK":
        ackseq = data.draw(st.one_of(st.just(segments), st.integers(0, segments + 1)))
        return bytes([0xA2, ackseq, data.draw(st.sampled_from([1, 4, 127, 0, 128]))]) + bytes(5)
    if state == "BLK_UP_END":
        return b"\xa1" + bytes(7)
    return data.draw(_frames)


@given(data=st.data(), block_size=st.sampled_from([1, 4, 127]))
def test_fuzz_requests_never_raise_and_responses_are_valid(
    data: st.DataObject, block_size: int
) -> None:
    rig = Rig(block_size=block_size, max_buffer=3000)
    next_seq, segments = 1, 0
    for _ in range(data.draw(st.integers(1, 60), label="steps")):
        action = _next_frame(data, rig.server.state, next_seq, segments)
        if isinstance(action, int):
            start = len(rig.sent)
            rig.clock.advance(action)
            for frame in rig.sent[start:]:
                assert code_of(frame) == ab.TIMEOUT
            continue
        state = rig.server.state
        responses = rig.req(action)
        if state == "BLK_DOWN_SUB" and action[0] & 0x7F == next_seq:
            next_seq += 1
        if responses and responses[0][0] in (0xA4, 0xA2):
            next_seq = 1
        # as the server decodes them (CiA 301: ccs 5, cs in bits 0-1; the unused bits 2-4
        # are not checked): start and acknowledge of a block upload
        segmented_up = (state, action[0] & 0xE3) in (
            ("BLK_UP_START", 0xA3),
            ("BLK_UP_ACK", 0xA2),
        ) and responses
        if segmented_up and responses[0][0] != 0x80 and responses[0][0] & 0xE3 != 0xC1:
            # a sub-block of block-upload segments: sequence 1..n, only the last may end it
            assert [r[0] & 0x7F for r in responses] == list(range(1, len(responses) + 1))
            assert all(r[0] & 0x80 == 0 for r in responses[:-1]) and len(responses) <= 127
            assert all(len(r) == 8 for r in responses)
            segments = len(responses)
            continue
        assert len(responses) <= 1, [r.hex() for r in responses]
        for frame in responses:
            _check_response(frame, action)
        if not rig.server.busy:
            assert rig.clock.pending() == 0
