"""The frame decoder: every kind of CiA 301 frame, SDO aborts, PDO unpacking, block SDO."""

from __future__ import annotations

import struct

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.decode import (
    EMCY_CODE_NAMES,
    KINDS,
    DecodedFrame,
    FrameDecoder,
    MappedField,
    decode_frame,
    emcy_code_name,
    format_frame,
    unpack_pdo,
)


def std(can_id: int, data: bytes | str = b"", **kw: object) -> can.Message:
    if isinstance(data, str):
        data = bytes.fromhex(data)
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)


# -- routing ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cob_id", "kind", "node"),
    [
        (0x000, "NMT", None), (0x080, "SYNC", None), (0x081, "EMCY", 1), (0x0FF, "EMCY", 127),
        (0x100, "TIME", None), (0x185, "TPDO1", 5), (0x285, "TPDO2", 5), (0x385, "TPDO3", 5),
        (0x485, "TPDO4", 5), (0x205, "RPDO1", 5), (0x305, "RPDO2", 5), (0x405, "RPDO3", 5),
        (0x505, "RPDO4", 5), (0x58B, "SDO_TX", 11), (0x60B, "SDO_RX", 11),
        (0x70B, "HEARTBEAT", 11), (0x180, "UNKNOWN", None), (0x7E5, "UNKNOWN", None),
    ],
)
def test_cob_id_routes(cob_id: int, kind: str, node: int | None) -> None:
    data = {"NMT": b"\x01\x00", "HEARTBEAT": b"\x05", "TIME": bytes(6)}.get(kind, bytes(8))
    decoded = decode_frame(std(cob_id, data))
    assert (decoded.kind, decoded.node_id) == (kind, node)
    assert decoded.kind in KINDS


def test_extended_identifiers_are_unknown() -> None:
    decoded = decode_frame(can.Message(arbitration_id=0x185, data=b"\x01", is_extended_id=True))
    assert decoded.kind == "UNKNOWN" and "0x00000185" in decoded.summary


# -- NMT, SYNC, TIME, heartbeat -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("cs", "name"),
    [(0x01, "start"), (0x02, "stop"), (0x80, "pre-operational"), (0x81, "reset node"),
     (0x82, "reset communication")],
)
def test_nmt_commands(cs: int, name: str) -> None:
    one = decode_frame(std(0x000, bytes([cs, 12])))
    assert one.fields == {"command": name, "cs": cs, "target": 12}
    assert one.node_id == 12 and name in one.summary and "node 12" in one.summary
    everyone = decode_frame(std(0x000, bytes([cs, 0])))
    assert everyone.fields["target"] == "all" and everyone.node_id is None
    assert "all" in everyone.summary


def test_nmt_unknown_and_malformed() -> None:
    assert "unknown command 0x55" in decode_frame(std(0x000, "55 01")).summary
    assert decode_frame(std(0x000, "01")).fields["error"] == "length"


def test_sync_with_and_without_counter() -> None:
    assert decode_frame(std(0x080)).fields == {}
    counted = decode_frame(std(0x080, "2A"))
    assert counted.fields == {"counter": 42} and "42" in counted.summary
    assert decode_frame(std(0x080, "01 02")).fields["error"] == "length"


def test_time_stamp() -> None:
    # 1 day and 1.5 s after the CANopen epoch (1984-01-01)
    ms = 1500
    decoded = decode_frame(std(0x100, struct.pack("<IH", ms, 1)))
    assert decoded.fields["time"] == "1984-01-02T00:00:01.500+00:00"
    assert decoded.fields["days"] == 1 and decoded.fields["ms"] == 1500


@pytest.mark.parametrize(
    ("byte", "state"),
    [(0x00, "boot-up"), (0x04, "stopped"), (0x05, "operational"), (0x7F, "pre-operational")],
)
def test_heartbeat_states(byte: int, state: str) -> None:
    decoded = decode_frame(std(0x714, bytes([byte])))
    assert decoded.kind == "HEARTBEAT" and decoded.node_id == 20
    assert decoded.fields["state"] == state and state in decoded.summary


def test_heartbeat_toggle_unknown_and_guarding_request() -> None:
    toggled = decode_frame(std(0x701, "85"))
    assert toggled.fields["state"] == "operational" and toggled.fields["toggle"] == 1
    assert "unknown state 0x33" in decode_frame(std(0x701, "33")).summary
    rtr = decode_frame(std(0x701, is_remote_frame=True, dlc=1))
    assert rtr.fields == {"request": True}


# -- EMCY ---------------------------------------------------------------------------------------

SPEC_EMCY = {
    0x8611: "following error", 0x8311: "over-current", 0x2340: "short circuit",
    0x3120: "under-voltage", 0x3310: "over-voltage", 0x4310: "over-temperature",
    0x7121: "motor stuck", 0x7300: "feedback loss", 0x7380: "feedback loss",
    0x8680: "position limit", 0x8130: "heartbeat", 0x8210: "length", 0x8110: "lost",
    0xFF02: "IP buffer", 0x0000: "error reset",
}


@pytest.mark.parametrize(("code", "words"), sorted(SPEC_EMCY.items()))
def test_emcy_spec_codes_have_names(code: int, words: str) -> None:
    assert code in EMCY_CODE_NAMES
    decoded = decode_frame(std(0x08B, struct.pack("<HBB4s", code, 0x01, 0x00, bytes(4))))
    assert decoded.kind == "EMCY" and decoded.node_id == 11
    assert decoded.fields["code"] == code
    assert words in decoded.fields["code_name"] and words in decoded.summary


def test_emcy_fields_register_bits_and_elmo_byte() -> None:
    decoded = decode_frame(std(0x08C, "02 FF 81 8A 01 02 03 04"))
    f = decoded.fields
    assert f["code"] == 0xFF02 and f["error_register"] == 0x81
    assert f["register_bits"] == ["generic", "manufacturer"]
    assert f["elmo_error"] == 0x8A and f["elmo_error_name"] == "IP buffer empty"
    assert f["data"] == "01 02 03 04"
    assert "0xFF02" in decoded.summary and "IP buffer empty" in decoded.summary
    full = decode_frame(std(0x08C, "02 FF 80 BA 00 00 00 00")).fields
    assert full["elmo_error_name"] == "IP buffer full"
    regs = decode_frame(std(0x08C, "10 23 1E 00 00 00 00 00")).fields["register_bits"]
    assert regs == ["current", "voltage", "temperature", "communication"]


def test_emcy_generic_classes_by_high_byte() -> None:
    assert emcy_code_name(0x2310) == "current, device output side (class)"
    assert emcy_code_name(0x5123) == "device hardware (class)"
    assert emcy_code_name(0x8F00) == "monitoring (class)"  # no 0x8F class: nibble 0x80
    assert emcy_code_name(0xFF77) == "device specific (class)"
    assert emcy_code_name(0xA000) == "unknown"


def test_emcy_short_frame_is_malformed() -> None:
    assert decode_frame(std(0x081, "11 86")).fields["error"] == "length"


# -- SDO ----------------------------------------------------------------------------------------

SPEC_ABORTS = [
    0x05030000, 0x05040000, 0x05040001, 0x05040002, 0x05040003, 0x05040004, 0x05040005,
    0x06010000, 0x06010001, 0x06010002, 0x06020000, 0x06040041, 0x06040042, 0x06040043,
    0x06070010, 0x06090011, 0x06090030, 0x06090031, 0x06090032, 0x08000000, 0x08000020,
    0x08000022,
]


@pytest.mark.parametrize("code", SPEC_ABORTS)
@pytest.mark.parametrize("cob_base", [0x580, 0x600])
def test_sdo_abort_codes_are_named(code: int, cob_base: int) -> None:
    decoded = decode_frame(std(cob_base + 5, struct.pack("<BHBI", 0x80, 0x6040, 0x01, code)))
    f = decoded.fields
    assert f["command"] == "abort" and f["abort_code"] == code
    assert f["index"] == 0x6040 and f["sub"] == 1
    assert not f["abort_name"].startswith("unknown")
    assert f"0x{code:08X}" in decoded.summary and f["abort_name"] in decoded.summary


def test_sdo_unknown_abort_code() -> None:
    decoded = decode_frame(std(0x585, struct.pack("<BHBI", 0x80, 0x1000, 0, 0x12345678)))
    assert decoded.fields["abort_name"] == "unknown abort code"


def test_sdo_expedited_download_and_response() -> None:
    req = decode_frame(std(0x60B, "2B 40 60 00 0F 00 00 00"))  # 2 bytes, n=2
    assert req.kind == "SDO_RX" and req.node_id == 11
    assert req.fields["command"] == "initiate download request"
    assert (req.fields["index"], req.fields["sub"]) == (0x6040, 0)
    assert req.fields["expedited"] and req.fields["size"] == 2 and req.fields["data"] == "0F 00"
    assert "0x6040:00" in req.summary
    rsp = decode_frame(std(0x58B, "60 40 60 00 00 00 00 00"))
    assert rsp.kind == "SDO_TX" and rsp.fields["command"] == "initiate download response"
    one = decode_frame(std(0x60B, "2F 60 60 00 07 00 00 00")).fields  # 1 byte
    assert one["size"] == 1 and one["data"] == "07"
    four = decode_frame(std(0x60B, "23 7A 60 00 01 02 03 04")).fields
    assert four["size"] == 4 and four["data"] == "01 02 03 04"
    unsized = decode_frame(std(0x60B, "22 7A 60 00 01 02 03 04")).fields  # e=1, s=0
    assert unsized["size_indicated"] is False and unsized["size"] == 4


def test_sdo_upload_expedited_and_segmented() -> None:
    req = decode_frame(std(0x605, "40 18 10 01 00 00 00 00")).fields
    assert req["command"] == "initiate upload request" and (req["index"], req["sub"]) == (
        0x1018, 1)
    exp = decode_frame(std(0x585, "43 18 10 01 9A 00 00 00")).fields
    assert exp["command"] == "initiate upload response" and exp["data"] == "9A 00 00 00"
    seg = decode_frame(std(0x585, "41 08 10 00 1A 00 00 00")).fields
    assert seg["expedited"] is False and seg["size"] == 26


def test_sdo_segments() -> None:
    # download segment, toggle 1, 3 bytes used (n=4), last
    down = decode_frame(std(0x605, "19 41 42 43 00 00 00 00")).fields
    assert down["command"] == "download segment request"
    assert down["toggle"] == 1 and down["last"] and down["data"] == "41 42 43"
    ack = decode_frame(std(0x585, "30 00 00 00 00 00 00 00")).fields
    assert ack["command"] == "download segment response" and ack["toggle"] == 1
    up_req = decode_frame(std(0x605, "70 00 00 00 00 00 00 00")).fields
    assert up_req["command"] == "upload segment request" and up_req["toggle"] == 1
    up = decode_frame(std(0x585, "00 61 62 63 64 65 66 67")).fields
    assert up["command"] == "upload segment response" and up["size"] == 7 and not up["last"]


def test_sdo_block_commands_stateless() -> None:
    init = decode_frame(std(0x605, "C6 00 20 00 E8 03 00 00")).fields  # cc, s, size 1000
    assert init["command"] == "block download initiate request"
    assert init["crc"] and init["size"] == 1000 and init["index"] == 0x2000
    rsp = decode_frame(std(0x585, "A4 00 20 00 7F 00 00 00")).fields
    assert rsp["command"] == "block download initiate response" and rsp["blksize"] == 127
    ack = decode_frame(std(0x585, "A2 7F 7F 00 00 00 00 00")).fields
    assert ack["command"] == "block download ack" and ack["ackseq"] == 127
    end = decode_frame(std(0x605, "C9 34 12 00 00 00 00 00")).fields  # n=2
    assert end["command"] == "block download end request"
    assert end["crc_value"] == 0x1234 and end["unused_bytes"] == 2
    up = decode_frame(std(0x605, "A4 00 20 00 10 00 00 00")).fields
    assert up["command"] == "block upload initiate request" and up["blksize"] == 16
    assert decode_frame(std(0x605, "A3 00 00 00 00 00 00 00")).fields["command"] == (
        "block upload start")
    up_rsp = decode_frame(std(0x585, "C6 00 20 00 00 01 00 00")).fields
    assert up_rsp["command"] == "block upload initiate response" and up_rsp["size"] == 256


def test_sdo_wrong_length_is_malformed() -> None:
    assert decode_frame(std(0x605, "40 00 10 00")).fields["error"] == "length"


def _block_download_frames() -> list[can.Message]:
    return [
        std(0x605, "C6 00 20 00 0E 00 00 00"),  # initiate, 14 bytes
        std(0x585, "A4 00 20 00 7F 00 00 00"),  # response, blksize 127
        std(0x605, "01 00 01 02 03 04 05 06"),  # segment 1 (looks like "download segment")
        std(0x605, "82 07 08 09 0A 0B 0C 0D"),  # segment 2, last (looks like ccs=4 abort!)
        std(0x585, "A2 02 7F 00 00 00 00 00"),  # ack seq 2
        std(0x605, "C1 34 12 00 00 00 00 00"),  # end, CRC
        std(0x585, "A1 00 00 00 00 00 00 00"),  # end response
        std(0x605, "01 00 01 02 03 04 05 06"),  # after the end: a plain download segment
    ]


def test_stream_decoder_follows_block_download() -> None:
    dec = FrameDecoder()
    out = [dec.decode(m) for m in _block_download_frames()]
    commands = [d.fields["command"] for d in out]
    assert commands == [
        "block download initiate request", "block download initiate response",
        "block segment", "block segment", "block download ack",
        "block download end request", "block download end response",
        "download segment request",
    ]
    assert out[2].fields["seqno"] == 1 and not out[2].fields["last"]
    assert out[3].fields["seqno"] == 2 and out[3].fields["last"]
    assert out[3].fields["data"] == "07 08 09 0A 0B 0C 0D"
    # the stateless decoder cannot know: it reads the segment as an abort
    assert decode_frame(_block_download_frames()[3]).fields["command"] == "abort"


@pytest.mark.parametrize(
    "interruption",
    [
        std(0x705, "00"),  # the node boots again
        std(0x000, "81 05"),  # NMT reset node
        std(0x000, "02 00"),  # NMT stop, broadcast
        std(0x605, "40 00 10 00 00 00 00 00"),  # the client starts a new transfer
    ],
    ids=["boot-up", "reset-node", "stop-all", "new-initiate"],
)
def test_stream_decoder_forgets_an_interrupted_block_upload(interruption: can.Message) -> None:
    dec = FrameDecoder()
    for frame in (
        std(0x605, "A4 00 20 00 02 00 00 00"),  # block upload initiate
        std(0x585, "C6 00 20 00 15 00 00 00"),
        std(0x605, "A3 00 00 00 00 00 00 00"),  # start: server frames are segments now
        interruption,
    ):
        dec.decode(frame)
    if interruption.arbitration_id != 0x605:
        dec.decode(std(0x605, "40 00 10 00 00 00 00 00"))
    answer = dec.decode(std(0x585, "43 00 10 00 92 01 02 00"))
    assert answer.fields["command"] == "initiate upload response"


def test_stream_decoder_follows_block_upload_with_retransmission() -> None:
    dec = FrameDecoder()
    frames = [
        std(0x605, "A4 00 20 00 02 00 00 00"),  # initiate, blksize 2
        std(0x585, "C6 00 20 00 15 00 00 00"),  # response, 21 bytes
        std(0x605, "A3 00 00 00 00 00 00 00"),  # start
        std(0x585, "01 41 41 41 41 41 41 41"),  # seg 1
        std(0x585, "02 42 42 42 42 42 42 42"),  # seg 2
        std(0x605, "A2 02 02 00 00 00 00 00"),  # ack 2, blksize 2
        std(0x585, "81 43 43 43 43 43 43 43"),  # next sub-block: seg 1, last
        std(0x605, "A2 00 02 00 00 00 00 00"),  # ack 0: it was lost, send again
        std(0x585, "81 43 43 43 43 43 43 43"),  # seg 1 again, last
        std(0x605, "A2 01 02 00 00 00 00 00"),  # ack 1 = seqno of the last: done
        std(0x585, "C9 AA BB 00 00 00 00 00"),  # end (scs 6, ss 1)
        std(0x605, "A1 00 00 00 00 00 00 00"),  # end response
    ]
    out = [dec.decode(m).fields["command"] for m in frames]
    assert out == [
        "block upload initiate request", "block upload initiate response",
        "block upload start", "block segment", "block segment", "block upload ack",
        "block segment", "block upload ack", "block segment", "block upload ack",
        "block upload end request", "block upload end response",
    ]


def test_stream_decoder_abort_ends_block_and_nodes_are_separate() -> None:
    dec = FrameDecoder()
    dec.decode(std(0x605, "C6 00 20 00 0E 00 00 00"))
    dec.decode(std(0x585, "A4 00 20 00 7F 00 00 00"))
    # another node's traffic is not affected by node 5's block
    assert dec.decode(std(0x606, "01 00 01 02 03 04 05 06")).fields["command"] == (
        "download segment request")
    abort = dec.decode(std(0x605, struct.pack("<BHBI", 0x80, 0x2000, 0, 0x05040003)))
    assert abort.fields["command"] == "abort" and abort.fields["abort_code"] == 0x05040003
    assert dec.decode(std(0x605, "01 00 01 02 03 04 05 06")).fields["command"] == (
        "download segment request")


# -- PDO ----------------------------------------------------------------------------------------

MIXED = [
    MappedField("Statusword", 0x6041, 0, 16, 0x06),  # UNSIGNED16
    MappedField("Modes of operation display", 0x6061, 0, 8, 0x02),  # INTEGER8
    MappedField("Position actual value", 0x6064, 0, 32, 0x04),  # INTEGER32
    MappedField("Digital in", 0x2001, 1, 8, 0x05),  # UNSIGNED8
]


def test_pdo_mixed_8_16_32_bit_signed_values() -> None:
    data = struct.pack("<HbiB", 0x0637, -3, -123456, 0xA5)
    decoded = decode_frame(std(0x18B, data), lambda cob: MIXED if cob == 0x18B else None)
    assert decoded.kind == "TPDO1" and decoded.node_id == 11
    assert decoded.fields["values"] == {
        "Statusword": 0x0637, "Modes of operation display": -3,
        "Position actual value": -123456, "Digital in": 0xA5,
    }
    assert "error" not in decoded.fields
    assert "Position actual value=-123456" in decoded.summary


def test_pdo_without_layout_is_raw_hex() -> None:
    decoded = decode_frame(std(0x28B, "01 02 03"), lambda cob: None)
    assert decoded.kind == "TPDO2" and decoded.fields == {"data": "01 02 03"}
    assert decode_frame(std(0x30B, "01")).fields == {"data": "01"}


def test_pdo_real_bits_bool_and_dummies() -> None:
    layout = [
        MappedField("flag", 0x2000, 1, 1, 0x01),  # BOOLEAN, 1 bit
        MappedField("nibble", 0x2000, 2, 4, 0x05),  # 4-bit unsigned
        MappedField("small", 0x2000, 3, 3, 0x02),  # 3-bit signed: 0b101 = -3
        MappedField("dummy", 0x0005, 0, 8, 0x05),  # dummy UNSIGNED8: skipped
        MappedField("Torque", 0x2000, 4, 32, 0x08),  # REAL32
        MappedField("speed", 0x2000, 5, 16, 0x03),  # INTEGER16
    ]
    first = 1 | (0xC << 1) | (0b101 << 5)
    data = bytes([first, 0xEE]) + struct.pack("<fh", -2.5, -2)
    values, problem = unpack_pdo(data, layout)
    assert problem is None
    assert values == {"flag": True, "nibble": 0xC, "small": -3, "Torque": -2.5, "speed": -2}


def test_pdo_64_bit_and_real64() -> None:
    u64 = [MappedField("u", 0x2000, 1, 64, 0x1B)]
    assert unpack_pdo(struct.pack("<Q", 2**64 - 1), u64)[0] == {"u": 2**64 - 1}
    i64 = [MappedField("i", 0x2000, 1, 64, 0x15)]
    assert unpack_pdo(struct.pack("<q", -(2**63)), i64)[0] == {"i": -(2**63)}
    r64 = [MappedField("r", 0x2000, 1, 64, 0x11)]
    assert unpack_pdo(struct.pack("<d", 1e-300), r64)[0] == {"r": 1e-300}
    i24 = [MappedField("i", 0x2000, 1, 24, 0x10)]
    assert unpack_pdo(b"\xFF\xFF\xFF", i24)[0] == {"i": -1}


def test_pdo_short_frame_is_reported() -> None:
    decoded = decode_frame(std(0x18B, struct.pack("<Hb", 0x0637, -3)), lambda cob: MIXED)
    assert decoded.fields["values"] == {"Statusword": 0x0637, "Modes of operation display": -3}
    assert "mapping needs" in decoded.fields["error"]
    long = decode_frame(std(0x18B, bytes(8)), lambda cob: MIXED[:1]).fields
    assert "mapping has 2 B" in long["error"]


def test_pdo_duplicate_names_are_kept_apart() -> None:
    layout = [MappedField("Target", 0x607A, 0, 16, 0x03), MappedField("Target", 0x687A, 0, 16,
                                                                       0x03)]
    values, _ = unpack_pdo(struct.pack("<hh", 1, -1), layout)
    assert values == {"Target": 1, "Target@0x687A:00": -1}


def test_pdo_remapped_onto_a_free_cob_id() -> None:
    decoded = decode_frame(std(0x680, "05 00"),
                           lambda cob: [MappedField("x", 0x2000, 0, 16, 0x06)] if cob == 0x680
                           else None)
    assert decoded.kind == "PDO" and decoded.fields["values"] == {"x": 5}
    assert decode_frame(std(0x680, "05 00")).kind == "UNKNOWN"


def test_pdo_remote_request() -> None:
    decoded = decode_frame(std(0x181, is_remote_frame=True, dlc=8), lambda cob: MIXED)
    assert decoded.fields == {"request": True}


@given(st.lists(st.tuples(st.sampled_from([(8, 0x02), (8, 0x05), (16, 0x03), (16, 0x06),
                                           (32, 0x04), (32, 0x07)]),
                          st.integers()), min_size=1, max_size=8))
def test_pdo_unpack_round_trips_struct_packing(spec: list[tuple[tuple[int, int], int]]) -> None:
    fmt = {(8, 0x02): "b", (8, 0x05): "B", (16, 0x03): "h", (16, 0x06): "H", (32, 0x04): "i",
           (32, 0x07): "I"}
    layout, values, fmt_s, total = [], [], "<", 0
    for k, ((bits, dtype), seed) in enumerate(spec):
        if total + bits > 64:
            break
        total += bits
        signed = dtype in (0x02, 0x03, 0x04)
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        value = lo + seed % (hi - lo + 1)
        layout.append(MappedField(f"f{k}", 0x2000, k + 1, bits, dtype))
        values.append(value)
        fmt_s += fmt[(bits, dtype)]
    decoded, problem = unpack_pdo(struct.pack(fmt_s, *values), layout)
    assert problem is None
    assert list(decoded.values()) == values


# -- formatting ---------------------------------------------------------------------------------


def test_format_frame_line() -> None:
    msg = std(0x70B, "05", timestamp=1.25)
    line = format_frame(msg)
    assert line.split() [:4] == ["1.250000", "70B", "[1]", "05"]
    assert line.endswith("HB node 11: operational")
    custom = DecodedFrame("UNKNOWN", None, "custom summary")
    assert format_frame(msg, custom).endswith("custom summary")
    rtr = format_frame(std(0x181, is_remote_frame=True, dlc=8))
    assert "remote" in rtr and "[8]" in rtr
    ext = format_frame(can.Message(arbitration_id=0x18FF50E5, data=b"\x01"))
    assert "18FF50E5" in ext


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_decoder_never_raises(can_id: int, data: bytes, remote: bool) -> None:
    msg = std(can_id, b"" if remote else data, is_remote_frame=remote, dlc=len(data))
    decoded = decode_frame(msg, lambda cob: MIXED)
    assert decoded.kind in KINDS and isinstance(decoded.summary, str)
    stream = FrameDecoder(lambda cob: MIXED).decode(msg)
    assert stream.kind == decoded.kind
    assert isinstance(format_frame(msg, decoded), str)
