"""Bus load from frame bit counts (SPEC §6: vcan and the virtual bus model no timing).

`frame_bits(msg)` is the exact length on the wire of one classic CAN frame (2.0A or 2.0B,
data or remote), stuff bits included, computed from that frame's own bits: SOF,
arbitration and control fields, data, and its CRC-15 (polynomial 0x4599) are laid out
as the controller would send them and stuffed as ISO 11898-1 says (after five equal bits
a complementary bit is inserted, and that bit counts toward the next run; stuffing covers
SOF through the CRC sequence, so five equal bits at the end of the CRC still get a stuff
bit). Then the fixed-form tail: CRC delimiter, ACK slot, ACK delimiter, 7 EOF bits and
the 3-bit intermission.

Intermission is included, so a frame's count is the bus time it takes before the next
frame can start: an 8-byte 2.0A frame is 111 bits without stuffing and 135 worst case,
and 1 Mbit/s carries 1e6/111 = 9,009 such frames per second (SPEC §6). SPEC §6's SYNC
"55 bits (65 with a counter)" and heartbeat "65 bits" are the worst-case figures
(`max_frame_bits(0)` = 55, `max_frame_bits(1)` = 65); their unstuffed lengths are 47 and
55. A real frame's count lies between `nominal_frame_bits` and `max_frame_bits`.

CAN FD and error frames are refused (ValueError): nothing on these buses sends them.
"""

from __future__ import annotations

import bisect
import functools
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import can

__all__ = [
    "ERROR_FRAME_BITS",
    "BusLoad",
    "BusLoadMeter",
    "crc15",
    "frame_bits",
    "frame_bits_of",
    "load_per_window",
    "logged_frame_bits",
    "max_frame_bits",
    "max_frames_per_second",
    "nominal_frame_bits",
]

CRC15_POLY = 0x4599
_CRC_MASK = 0x7FFF

# Bits after the CRC sequence: CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3).
TAIL_BITS = 1 + 1 + 1 + 7 + 3
# Bits before the data field: SOF, 11-bit ID, RTR, IDE, r0, DLC (4) | SOF, 11-bit base ID,
# SRR, IDE, 18-bit extension, RTR, r1, r0, DLC (4).
HEADER_BITS_STD = 1 + 11 + 1 + 1 + 1 + 4
HEADER_BITS_EXT = 1 + 11 + 1 + 1 + 18 + 1 + 1 + 1 + 4
CRC_BITS = 15


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ CRC15_POLY) if crc & 0x4000 else (crc << 1)
            crc &= _CRC_MASK
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def _crc_bits(crc: int, value: int, nbits: int) -> int:
    """Feed the `nbits` low bits of `value`, MSB first, into a CRC-15 register."""
    for shift in range(nbits - 1, -1, -1):
        top = ((value >> shift) & 1) ^ ((crc >> 14) & 1)
        crc = (crc << 1) & _CRC_MASK
        if top:
            crc ^= CRC15_POLY
    return crc


def crc15(data: bytes, *, prefix: int = 0, prefix_bits: int = 0) -> int:
    """CAN CRC-15 (init 0, no reflection) of `prefix_bits` bits of `prefix`, then `data`.

    The frame's CRC covers SOF, arbitration, control and data fields: a bit string that
    is not byte-aligned, hence the bitwise prefix before the byte-wise table.
    """
    crc = _crc_bits(0, prefix, prefix_bits) if prefix_bits else 0
    table = _CRC_TABLE
    for byte in data:
        crc = ((crc << 8) & _CRC_MASK) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


# Stuffing as a state machine over bytes. State = last_bit * 5 + run (run 0..4; run 0
# only before the first bit). A run reaching 5 inserts the complement, which starts a
# run of 1 of the other value.
def _stuff_step(state: int, bit: int) -> tuple[int, int]:
    last, run = divmod(state, 5)
    run = run + 1 if (bit == last and run) else 1
    if run == 5:
        return (1 - bit) * 5 + 1, 1
    return bit * 5 + run, 0


def _stuff_table() -> tuple[tuple[int, ...], tuple[int, ...]]:
    next_state: list[int] = []
    count: list[int] = []
    for state in range(10):
        for byte in range(256):
            s, n = state, 0
            for shift in range(7, -1, -1):
                s, inserted = _stuff_step(s, (byte >> shift) & 1)
                n += inserted
            next_state.append(s)
            count.append(n)
    return tuple(next_state), tuple(count)


_STUFF_NEXT, _STUFF_COUNT = _stuff_table()
_START_STATE = 1 * 5 + 0  # bus idle is recessive; SOF (dominant) starts the first run


def _stuff_count(value: int, nbits: int) -> int:
    """Stuff bits ISO 11898-1 inserts into the `nbits`-bit sequence `value` (MSB first)."""
    head = nbits % 8
    state, stuffed = _START_STATE, 0
    for shift in range(nbits - 1, nbits - 1 - head, -1):
        state, inserted = _stuff_step(state, (value >> shift) & 1)
        stuffed += inserted
    nxt, cnt = _STUFF_NEXT, _STUFF_COUNT
    for byte in (value & ((1 << (nbits - head)) - 1)).to_bytes((nbits - head) // 8, "big"):
        key = state * 256 + byte
        stuffed += cnt[key]
        state = nxt[key]
    return stuffed


def frame_bits(msg: can.Message) -> int:
    """Exact bits of `msg` on the wire, stuff bits and intermission included."""
    return frame_bits_of(msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                         msg.is_fd, msg.is_error_frame, msg.dlc, bytes(msg.data))


# SYNC, heartbeats and most PDO contents repeat frame after frame: a bounded cache turns
# them into one lookup (the C-level lru_cache, ~0.3 µs); a fresh frame costs ~10 µs. A
# refused frame raises every time (exceptions are not cached).
@functools.lru_cache(maxsize=4096)
def frame_bits_of(arbitration_id: int, is_extended_id: bool, is_remote_frame: bool,
                  is_fd: bool, is_error_frame: bool, dlc: int, data: bytes) -> int:
    """`frame_bits` from the frame's fields (the bus-log writer has them as a tuple)."""
    if is_fd:
        raise ValueError("frame_bits counts classic CAN frames only, not CAN FD")
    if is_error_frame:
        raise ValueError("error frames have no defined bit count")
    if not 0 <= dlc <= 15:
        raise ValueError(f"DLC {dlc} out of range 0..15")
    if is_remote_frame:
        data = b""
    elif len(data) != min(dlc, 8):
        raise ValueError(f"DLC {dlc} does not match {len(data)} data bytes")
    rtr = 1 if is_remote_frame else 0
    can_id = arbitration_id
    if is_extended_id:
        if not 0 <= can_id < (1 << 29):
            raise ValueError(f"29-bit identifier out of range: 0x{can_id:X}")
        # SOF=0 | base ID 11 | SRR=1 | IDE=1 | extension 18 | RTR | r1=0 | r0=0 | DLC 4
        header = (
            ((can_id >> 18) << 27) | (1 << 26) | (1 << 25) | ((can_id & 0x3FFFF) << 7)
            | (rtr << 6) | dlc
        )
        return _bits_of(header, HEADER_BITS_EXT, data)
    if not 0 <= can_id < (1 << 11):
        raise ValueError(f"11-bit identifier out of range: 0x{can_id:X}")
    # SOF=0 | ID 11 | RTR | IDE=0 | r0=0 | DLC 4
    header = (can_id << 7) | (rtr << 6) | dlc
    return _bits_of(header, HEADER_BITS_STD, data)


def _bits_of(header: int, header_bits: int, payload: bytes) -> int:
    nbytes = len(payload)
    body_bits = header_bits + 8 * nbytes
    body = (header << (8 * nbytes)) | int.from_bytes(payload, "big")
    # CRC over SOF..data: the few leading bits that make it byte-aligned go bitwise.
    lead = body_bits % 8
    rest = body_bits - lead
    crc = _crc_bits(0, body >> rest, lead)
    table = _CRC_TABLE
    for byte in (body & ((1 << rest) - 1)).to_bytes(rest // 8, "big"):
        crc = ((crc << 8) & _CRC_MASK) ^ table[((crc >> 7) ^ byte) & 0xFF]
    nbits = body_bits + CRC_BITS
    return nbits + _stuff_count((body << CRC_BITS) | crc, nbits) + TAIL_BITS


#: Bits a logged error frame holds the bus at most (12 flag bits with superposition,
#: 8 delimiter, 3 intermission): the load a bus log counts for it.
ERROR_FRAME_BITS = 23


def logged_frame_bits(arbitration_id: int, is_extended_id: bool, is_remote_frame: bool,
                      is_fd: bool, is_error_frame: bool, dlc: int, data: bytes) -> int:
    """The bits a bus log counts for a frame: `frame_bits_of`, an error frame
    ERROR_FRAME_BITS, a CAN FD frame 0 (none of the emulated devices sends one, and there
    is no FD bit timing here)."""
    if is_error_frame:
        return ERROR_FRAME_BITS
    if is_fd:
        return 0
    return frame_bits_of(arbitration_id, is_extended_id, is_remote_frame, False, False, dlc,
                         data)


def load_per_window(times: Sequence[float], bits: Sequence[int], starts: Iterable[float],
                    window: float, bitrate: int) -> list[float]:
    """Bus load in % of `bitrate` over [start, start + window) for each start (s), from the
    frames' time stamps (s, ascending) and bit counts."""
    cumulative = [0]
    for b in bits:
        cumulative.append(cumulative[-1] + b)
    out = []
    for start in starts:
        i = bisect.bisect_left(times, start - 1e-9)
        j = bisect.bisect_left(times, start + window - 1e-9)
        out.append(100.0 * (cumulative[j] - cumulative[i]) / (window * bitrate))
    return out


def nominal_frame_bits(data_bytes: int, *, extended: bool = False) -> int:
    """Bits of a frame with `data_bytes` data bytes before any stuffing (8 bytes, 2.0A: 111)."""
    header = HEADER_BITS_EXT if extended else HEADER_BITS_STD
    return header + 8 * data_bytes + CRC_BITS + TAIL_BITS


def max_frame_bits(data_bytes: int, *, extended: bool = False) -> int:
    """Worst-case bits: at most one stuff bit per four bits after the first (8 bytes: 135)."""
    stuffable = (HEADER_BITS_EXT if extended else HEADER_BITS_STD) + 8 * data_bytes + CRC_BITS
    return nominal_frame_bits(data_bytes, extended=extended) + (stuffable - 1) // 4


def max_frames_per_second(bitrate: int, data_bytes: int = 8, *, worst_case: bool = False,
                          extended: bool = False) -> float:
    """Back-to-back frames per second on a saturated bus (1 Mbit/s, 8 bytes: 9,009 / 7,407)."""
    bits = (max_frame_bits if worst_case else nominal_frame_bits)(data_bytes, extended=extended)
    return bitrate / bits


# Windows are (end − window, end]. Timestamps are floats of bench seconds, so a frame exactly
# one window earlier can land inside by rounding; 1 ns is far below any frame's duration.
_BOUNDARY_S = 1e-9


@dataclass(frozen=True)
class BusLoad:
    """Frames and bits seen in a time window, and what share of the bus they took."""

    window_s: float
    frames: int
    bits: int
    bitrate: int

    @property
    def load(self) -> float:
        """Fraction of the window the bus was busy (1.0 = saturated)."""
        return self.bits / (self.bitrate * self.window_s) if self.window_s > 0 else 0.0

    @property
    def percent(self) -> float:
        return 100.0 * self.load

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.window_s if self.window_s > 0 else 0.0

    @property
    def bits_per_s(self) -> float:
        return self.bits / self.window_s if self.window_s > 0 else 0.0

    def __str__(self) -> str:
        return (f"{self.percent:.1f} % of {self.bitrate} bit/s: {self.frames} frames, "
                f"{self.bits} bits in {self.window_s:.6g} s")


class BusLoadMeter:
    """Accumulates frames with their times and answers load questions per window.

    Times are the frames' timestamps in seconds (on a hub: bench time, non-decreasing;
    out-of-order times are accepted and only make queries slower). Frames older than
    `horizon_s` before the newest one are forgotten for windowed queries; totals keep
    counting. `tap` has FrameHub's tap signature, so `hub.add_tap(meter.tap)` works:
    every frame on a hub is one frame on the wire, whichever way it went.
    """

    def __init__(self, bitrate: int, *, horizon_s: float | None = 60.0) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        self.bitrate = int(bitrate)
        self.horizon_s = horizon_s
        self._times: deque[float] = deque()
        self._bits: deque[int] = deque()
        self.frames_total = 0
        self.bits_total = 0
        self.first_s: float | None = None
        self.last_s: float | None = None
        self._last_bits = 0
        self._in_order = True  # times non-decreasing so far: windows can stop scanning early

    def add(self, msg: can.Message, t_s: float | None = None) -> int:
        """Count one frame at time `t_s` (default: its timestamp); returns its bits."""
        bits = frame_bits(msg)
        t = float(msg.timestamp if t_s is None else t_s)
        self._times.append(t)
        self._bits.append(bits)
        self.frames_total += 1
        self.bits_total += bits
        if self.first_s is None or t < self.first_s:
            self.first_s = t
        if self.last_s is not None and t < self.last_s:
            self._in_order = False
        else:
            self.last_s = t
            self._last_bits = bits
        if self.horizon_s is not None:
            cutoff = (self.last_s if self.last_s is not None else t) - self.horizon_s
            times, bits_q = self._times, self._bits
            while times and times[0] < cutoff:
                times.popleft()
                bits_q.popleft()
        return bits

    def tap(self, msg: can.Message, direction: Any = None) -> None:
        """FrameHub tap: `hub.add_tap(meter.tap)`."""
        self.add(msg)

    def add_all(self, frames: Iterable[tuple[can.Message, float]]) -> None:
        for msg, t in frames:
            self.add(msg, t)

    def load(self, window_s: float, end_s: float | None = None) -> BusLoad:
        """Frames with time in (end_s − window_s, end_s]; end_s defaults to the newest frame."""
        if window_s <= 0:
            raise ValueError(f"window must be positive, got {window_s}")
        end = self.last_s if end_s is None else end_s
        if end is None:
            return BusLoad(window_s, 0, 0, self.bitrate)
        frames = bits = 0
        start = end - window_s + _BOUNDARY_S
        in_order = self._in_order
        for t, b in zip(reversed(self._times), reversed(self._bits), strict=True):
            if t > end:
                continue
            if t <= start:
                if in_order:
                    break
                continue
            frames += 1
            bits += b
        return BusLoad(window_s, frames, bits, self.bitrate)

    def peak(self, window_s: float) -> BusLoad:
        """The busiest window of length `window_s` (ending at a frame) within the horizon."""
        if window_s <= 0:
            raise ValueError(f"window must be positive, got {window_s}")
        pairs = list(zip(self._times, self._bits, strict=True))
        if not self._in_order:
            pairs.sort(key=lambda p: p[0])
        times = [t for t, _ in pairs]
        bits = [b for _, b in pairs]
        best = BusLoad(window_s, 0, 0, self.bitrate)
        prefix = [0]
        for b in bits:
            prefix.append(prefix[-1] + b)
        for j, t in enumerate(times):
            i = bisect.bisect_right(times, t - window_s + _BOUNDARY_S, 0, j + 1)
            total = prefix[j + 1] - prefix[i]
            if total > best.bits:
                best = BusLoad(window_s, j + 1 - i, total, self.bitrate)
        return best

    def summary(self) -> BusLoad:
        """All frames so far over their span (first frame to the end of the last one)."""
        if self.first_s is None or self.last_s is None:
            return BusLoad(0.0, 0, 0, self.bitrate)
        span = self.last_s - self.first_s + self._last_bits / self.bitrate
        return BusLoad(span, self.frames_total, self.bits_total, self.bitrate)

    def reset(self) -> None:
        """Forget every frame and total."""
        self._times.clear()
        self._bits.clear()
        self.frames_total = self.bits_total = self._last_bits = 0
        self.first_s = self.last_s = None
        self._in_order = True
