"""frame_bits against an independent bit-by-bit reference and SPEC §6; BusLoadMeter sums."""

from __future__ import annotations

import itertools

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.busload import (
    BusLoadMeter,
    crc15,
    frame_bits,
    frame_bits_of,
    max_frame_bits,
    max_frames_per_second,
    nominal_frame_bits,
)

# -- an independent reference: the frame as a list of bits, stuffed by literal insertion ----


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def ref_unstuffed(msg: can.Message) -> list[int]:
    """SOF .. CRC sequence, field by field as drawn in ISO 11898-1."""
    out = [0]  # SOF
    rtr = int(msg.is_remote_frame)
    if msg.is_extended_id:
        out += [*_bits(msg.arbitration_id >> 18, 11), 1, 1]  # base ID, SRR, IDE
        out += [*_bits(msg.arbitration_id & 0x3FFFF, 18), rtr, 0, 0]  # ext ID, RTR, r1, r0
    else:
        out += [*_bits(msg.arbitration_id, 11), rtr, 0, 0]  # ID, RTR, IDE, r0
    out += _bits(msg.dlc, 4)
    if not msg.is_remote_frame:
        for byte in msg.data:
            out += _bits(byte, 8)
    crc = 0
    for bit in out:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return out + _bits(crc, 15)


def ref_stuff(bits: list[int]) -> list[int]:
    out: list[int] = []
    run_bit, run = None, 0
    for bit in bits:
        out.append(bit)
        run = run + 1 if bit == run_bit else 1
        run_bit = bit
        if run == 5:
            out.append(1 - bit)
            run_bit, run = 1 - bit, 1
    return out


def ref_destuff(bits: list[int]) -> list[int]:
    out: list[int] = []
    run_bit, run, skip = None, 0, False
    for bit in bits:
        if skip:
            assert bit != run_bit, "stuff bit must be the complement"
            run_bit, run, skip = bit, 1, False
            continue
        out.append(bit)
        run = run + 1 if bit == run_bit else 1
        run_bit = bit
        skip = run == 5
    return out


def ref_frame_bits(msg: can.Message) -> int:
    stuffed = ref_stuff(ref_unstuffed(msg))
    return len(stuffed) + 1 + 2 + 7 + 3  # CRC delimiter, ACK slot + delimiter, EOF, IFS


def std(can_id: int, data: bytes = b"", **kw: object) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)


frames = st.one_of(
    st.builds(lambda i, d: std(i, d), st.integers(0, 0x7FF), st.binary(max_size=8)),
    st.builds(lambda i, d: can.Message(arbitration_id=i, data=d, is_extended_id=True),
              st.integers(0, (1 << 29) - 1), st.binary(max_size=8)),
    st.builds(lambda i, n, e: can.Message(arbitration_id=i & ((1 << 29) - 1 if e else 0x7FF),
                                          is_remote_frame=True, dlc=n, is_extended_id=e),
              st.integers(0, (1 << 29) - 1), st.integers(0, 8), st.booleans()),
    # runs of equal bits are where stuffing happens: bias towards them
    st.builds(lambda i, b, n: std(i, bytes([b]) * n), st.sampled_from([0, 0x7FF, 0x400, 0x3FF]),
              st.sampled_from([0x00, 0xFF, 0xF0, 0x0F, 0x83]), st.integers(0, 8)),
)


# -- CRC ------------------------------------------------------------------------------------


def test_crc15_catalogue_check_value() -> None:
    # CRC-15/CAN: width 15, poly 0x4599, init 0, no reflection, check("123456789") = 0x059E
    assert crc15(b"123456789") == 0x059E


@given(st.integers(0, (1 << 39) - 1), st.integers(0, 39), st.binary(max_size=8))
def test_crc15_with_bit_prefix_matches_bitwise(prefix: int, nbits: int, data: bytes) -> None:
    prefix &= (1 << nbits) - 1
    bits = _bits(prefix, nbits) + [b for byte in data for b in _bits(byte, 8)]
    crc = 0
    for bit in bits:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    assert crc15(data, prefix=prefix, prefix_bits=nbits) == crc


# -- stuffing reference sanity (so that the comparison below means something) ----------------


@given(frames)
def test_reference_stuffing_is_valid(msg: can.Message) -> None:
    raw = ref_unstuffed(msg)
    stuffed = ref_stuff(raw)
    longest = run = 1
    for a, b in itertools.pairwise(stuffed):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    assert longest <= 5
    assert ref_destuff(stuffed) == raw


# -- frame_bits ------------------------------------------------------------------------------


@given(frames)
def test_frame_bits_equals_bit_by_bit_reference(msg: can.Message) -> None:
    assert frame_bits(msg) == ref_frame_bits(msg)


@given(frames)
def test_frame_bits_between_nominal_and_worst_case(msg: can.Message) -> None:
    n = 0 if msg.is_remote_frame else len(msg.data)
    bits = frame_bits(msg)
    assert nominal_frame_bits(n, extended=msg.is_extended_id) <= bits
    assert bits <= max_frame_bits(n, extended=msg.is_extended_id)
    if not msg.is_extended_id and n == 8:
        assert 111 <= bits <= 135


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_eight_byte_standard_frames_never_exceed_135(can_id: int, data: bytes) -> None:
    assert 111 <= frame_bits(std(can_id, data)) <= 135


def test_spec_section_6_nominal_and_worst_case_lengths() -> None:
    assert nominal_frame_bits(8) == 111
    assert max_frame_bits(8) == 135
    assert max_frame_bits(0) == 55  # SYNC without counter (worst case)
    assert max_frame_bits(1) == 65  # SYNC with counter, heartbeat (worst case)
    assert nominal_frame_bits(0) == 47 and nominal_frame_bits(1) == 55
    assert nominal_frame_bits(8, extended=True) == 131
    assert max_frame_bits(8, extended=True) == 160


def test_spec_section_6_frames_per_second() -> None:
    assert round(max_frames_per_second(1_000_000)) == 9009
    assert round(max_frames_per_second(1_000_000, worst_case=True)) == 7407
    assert round(max_frames_per_second(500_000)) == 4505
    assert round(max_frames_per_second(500_000, worst_case=True)) == 3704


def test_all_zero_frame_has_many_stuff_bits() -> None:
    # SOF + ID 0 + RTR/IDE/r0 = 15 dominant bits: stuff after bits 5, 10, 15. DLC 1000:
    # the stuff bit and '1' make a recessive run of 2, then 3 + 64 dominant bits (DLC tail
    # and data) take one stuff bit per 5: 13. At least 16 stuff bits before the CRC.
    msg = std(0x000, bytes(8))
    assert frame_bits(msg) >= 111 + 16
    assert frame_bits(msg) == ref_frame_bits(msg)
    # alternating bits never stuff in the data; only the header/CRC can
    alternating = std(0x555, b"\x55" * 8)
    assert frame_bits(alternating) < frame_bits(msg)


def test_known_header_only_frame() -> None:
    # Remote frame, ID 0x555 (01010101010), RTR=1, IDE=0, r0=0, DLC=0: no five equal bits
    # before the CRC, so only the CRC can add stuff bits.
    msg = std(0x555, is_remote_frame=True, dlc=0)
    raw = ref_unstuffed(msg)
    assert len(raw) == 34
    expected_stuff = len(ref_stuff(raw)) - len(raw)
    assert frame_bits(msg) == 47 + expected_stuff


def test_remote_frame_carries_no_data_bits() -> None:
    remote = std(0x181, is_remote_frame=True, dlc=8)
    assert frame_bits(remote) <= max_frame_bits(0)


def test_dlc_is_part_of_the_crc_and_stuffing() -> None:
    # Two remote frames that differ only in DLC differ on the wire (in DLC and CRC bits).
    a = std(0x100, is_remote_frame=True, dlc=0)
    b = std(0x100, is_remote_frame=True, dlc=8)
    assert ref_unstuffed(a) != ref_unstuffed(b)
    assert frame_bits(a) == ref_frame_bits(a) and frame_bits(b) == ref_frame_bits(b)


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=1, data=bytes(12), is_fd=True, is_extended_id=False),
        can.Message(arbitration_id=1, is_error_frame=True, is_extended_id=False),
        can.Message(arbitration_id=0x800, is_extended_id=False),
        can.Message(arbitration_id=1 << 29, is_extended_id=True),
        can.Message(arbitration_id=1, data=b"\x01\x02", dlc=3, is_extended_id=False),
    ],
)
def test_refused_frames(msg: can.Message) -> None:
    for _ in range(2):  # the cache never turns a refusal into a count
        with pytest.raises(ValueError):
            frame_bits(msg)


@given(frames)
def test_fields_form_equals_reference_twice(msg: can.Message) -> None:
    """The writer's form (fields, cached) counts what the message form counts, also on a
    cache hit."""
    fields = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_fd,
              msg.is_error_frame, msg.dlc, bytes(msg.data))
    assert frame_bits_of(*fields) == frame_bits_of(*fields) == ref_frame_bits(msg)


# -- BusLoadMeter ----------------------------------------------------------------------------


def test_saturated_bus_is_100_percent() -> None:
    meter = BusLoadMeter(1_000_000)
    t = 0.0
    for i in range(500):
        msg = std(0x181 + i % 4, bytes([i & 0xFF]) * 8)
        meter.add(msg, t)
        t += frame_bits(msg) / 1_000_000  # next frame starts when this one has ended
    summary = meter.summary()
    assert summary.frames == 500
    assert summary.load == pytest.approx(1.0)
    assert summary.percent == pytest.approx(100.0)


def test_window_counts_only_recent_frames() -> None:
    meter = BusLoadMeter(500_000)
    sync = std(0x080)
    bits = frame_bits(sync)
    for k in range(100):  # one SYNC per ms for 100 ms
        meter.add(sync, k * 0.001)
    last_10ms = meter.load(0.010)  # (0.089, 0.099]: 10 frames
    assert last_10ms.frames == 10 and last_10ms.bits == 10 * bits
    assert last_10ms.load == pytest.approx(10 * bits / (500_000 * 0.010))
    assert last_10ms.frames_per_s == pytest.approx(1000)
    early = meter.load(0.010, end_s=0.0095)  # (-0.0005, 0.0095]: frames 0..9
    assert early.frames == 10
    assert meter.load(1.0).frames == 100


def test_cycle_estimate_of_spec_section_6() -> None:
    # ~3,200 bits per cycle need >= 4 ms at 1 Mbit/s to stay under 80 % load.
    meter = BusLoadMeter(1_000_000)
    meter.add(std(0x080, b"\x01"), 0.0)
    cycle_bits = frame_bits(std(0x080, b"\x01"))
    k = 0
    while cycle_bits < 3200:
        msg = std(0x181 + k % 20, bytes([k, 0xFF, 0, 0x0F, 0xF0, 1, 2, 3]))
        meter.add(msg, 0.0)
        cycle_bits += frame_bits(msg)
        k += 1
    assert meter.load(0.004, end_s=0.0).load == pytest.approx(cycle_bits / 4000)
    assert meter.load(0.004, end_s=0.0).percent <= 100 * (3200 + 135) / 4000
    assert meter.load(0.001, end_s=0.0).load > 3.0  # a 1 kHz SYNC does not fit


def test_peak_finds_the_burst() -> None:
    meter = BusLoadMeter(1_000_000)
    msg = std(0x181, bytes(8))
    for k in range(10):
        meter.add(msg, k * 0.1)  # sparse, up to 0.9 s
    for k in range(20):
        meter.add(msg, 0.55 + k * 0.0001)  # then (out of order) a burst of 20 in 2 ms
    peak = meter.peak(0.002)
    assert peak.frames == 20 and peak.bits == 20 * frame_bits(msg)
    assert meter.load(0.002, end_s=0.55105).frames == 11  # scans past older-looking ones
    assert meter.load(0.002, end_s=0.901).frames == 1


def test_horizon_forgets_old_frames_but_totals_keep_counting() -> None:
    meter = BusLoadMeter(1_000_000, horizon_s=1.0)
    msg = std(0x080)
    for k in range(50):
        meter.add(msg, float(k))
    assert meter.load(100.0).frames == 2  # frames at 48 and 49 within the horizon
    assert meter.frames_total == 50 and meter.bits_total == 50 * frame_bits(msg)
    meter.reset()
    assert meter.frames_total == 0 and meter.load(1.0).frames == 0


def test_tap_signature_and_timestamps() -> None:
    meter = BusLoadMeter(250_000)
    msg = std(0x701, b"\x05", timestamp=12.5)
    meter.tap(msg, "rx")
    assert meter.last_s == 12.5 and meter.frames_total == 1


def test_meter_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        BusLoadMeter(0)
    with pytest.raises(ValueError):
        BusLoadMeter(1000).load(0)
    assert BusLoadMeter(1000).load(1.0).frames == 0
    assert BusLoadMeter(1000).summary().load == 0.0


def test_periodic_frames_exactly_one_window_apart_count_once() -> None:
    """Windows are (end − w, end]: a frame one period earlier is outside despite float rounding."""
    meter = BusLoadMeter(1_000_000)
    frame = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    for k in range(10):
        meter.add(frame, k * 0.05)  # 0.15 - 0.05 < 0.1 in floats: the trap
    assert meter.peak(0.05).frames == 1
    assert meter.load(0.05).frames == 1
