"""The one CANopen frame decoder for logs, monitors and reports (CiA 301, SPEC §5).

`decode_frame(msg, layouts)` names a frame by its COB-ID in the predefined connection set
and unpacks its contents: NMT commands, SYNC counter, EMCY code / error register / Elmo
error byte, TIME, heartbeat states, SDO commands (expedited, segmented, block; abort
codes by name), and PDOs through a layout provider `(cob_id) -> list[MappedField] | None`
(a node's `pdo_layout`). A PDO on a COB-ID outside the predefined set that the provider
knows is reported with kind "PDO".

SDO block transfers send data segments whose first byte is a sequence number, not a
command specifier; no single frame says which it is. `decode_frame` is stateless and
reads every SDO frame as a command. `FrameDecoder` follows block transfers per node and
decodes their segments as such: use it for a stream (monitor, recorder).

The hot path is table lookups: the route of every 11-bit identifier is precomputed.
"""

from __future__ import annotations

import datetime as _dt
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from hil.canopen.pdo import MappedField
from hil.canopen.sdo_abort import ABORT_NAMES

__all__ = [
    "EMCY_CODE_NAMES",
    "HEARTBEAT_STATES",
    "KINDS",
    "NMT_COMMANDS",
    "SDO_ABORT_NAMES",
    "DecodedFrame",
    "FrameDecoder",
    "LayoutProvider",
    "MappedField",
    "decode_frame",
    "emcy_code_name",
    "format_frame",
    "unpack_pdo",
]

LayoutProvider = Callable[[int], "Sequence[MappedField] | None"]

KINDS: frozenset[str] = frozenset(
    {"NMT", "SYNC", "EMCY", "TIME", "SDO_TX", "SDO_RX", "HEARTBEAT", "UNKNOWN", "PDO"}
    | {f"TPDO{n}" for n in range(1, 5)}
    | {f"RPDO{n}" for n in range(1, 5)}
)


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """What a frame means: kind, node, a one-line summary and the decoded fields."""

    kind: str
    node_id: int | None
    summary: str
    fields: Mapping[str, Any] = field(default_factory=dict, hash=False)


# -- tables (SPEC §5, CiA 301) ----------------------------------------------------------------

NMT_COMMANDS: dict[int, str] = {
    0x01: "start",
    0x02: "stop",
    0x80: "pre-operational",
    0x81: "reset node",
    0x82: "reset communication",
}

HEARTBEAT_STATES: dict[int, str] = {
    0x00: "boot-up",
    0x04: "stopped",
    0x05: "operational",
    0x7F: "pre-operational",
}

EMCY_CODE_NAMES: dict[int, str] = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2340: "short circuit",
    0x3120: "under-voltage",
    0x3310: "over-voltage",
    0x4310: "drive over-temperature",
    0x7121: "motor stuck",
    0x7300: "feedback loss",
    0x7380: "feedback loss",
    0x8110: "CAN overrun, message lost",
    0x8120: "CAN error passive",
    0x8130: "life guard / heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed: length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8311: "over-current",
    0x8611: "following error",
    0x8680: "position limit",
    0xFF02: "Elmo: IP buffer",
}

# Error code classes by high byte, then by high nibble (CiA 301 table "emergency error codes").
_EMCY_CLASS_BYTE: dict[int, str] = {
    0x00: "error reset / no error",
    0x10: "generic error",
    0x20: "current",
    0x21: "current, device input side",
    0x22: "current inside the device",
    0x23: "current, device output side",
    0x30: "voltage",
    0x31: "mains voltage",
    0x32: "voltage inside the device",
    0x33: "output voltage",
    0x40: "temperature",
    0x41: "ambient temperature",
    0x42: "device temperature",
    0x50: "device hardware",
    0x60: "device software",
    0x61: "internal software",
    0x62: "user software",
    0x63: "data set",
    0x70: "additional modules",
    0x80: "monitoring",
    0x81: "communication",
    0x82: "protocol error",
    0x90: "external error",
    0xF0: "additional functions",
    0xFF: "device specific",
}

# Elmo's manufacturer error byte [3], where SPEC §5 gives its meaning.
ELMO_ERROR_NAMES: dict[tuple[int, int], str] = {
    (0xFF02, 0x8A): "IP buffer empty",
    (0xFF02, 0xBA): "IP buffer full",
}

ERROR_REGISTER_BITS: tuple[str, ...] = (
    "generic", "current", "voltage", "temperature", "communication", "profile", "reserved",
    "manufacturer",
)

#: Every abort code of SPEC §5 plus the block-transfer codes (the core's one table).
SDO_ABORT_NAMES: Mapping[int, str] = ABORT_NAMES


def emcy_code_name(code: int) -> str:
    """Name of an EMCY error code: the specific one, else its CiA 301 class."""
    name = EMCY_CODE_NAMES.get(code)
    if name is not None:
        return name
    name = _EMCY_CLASS_BYTE.get(code >> 8) or _EMCY_CLASS_BYTE.get((code >> 8) & 0xF0)
    return f"{name} (class)" if name else "unknown"


def sdo_abort_name(code: int) -> str:
    return SDO_ABORT_NAMES.get(code, "unknown abort code")


# -- helpers ------------------------------------------------------------------------------------


def _hex(data: bytes | bytearray) -> str:
    return data.hex(" ").upper()


def _node_text(node_id: int | None) -> str:
    return f"node {node_id}" if node_id is not None else "all nodes"


# -- per-kind decoders: (msg, data, node_id) -> DecodedFrame ------------------------------------


def _nmt(msg: can.Message, data: bytes, _node: int | None) -> DecodedFrame:
    if len(data) != 2:
        return DecodedFrame("NMT", None, f"NMT malformed ({len(data)} bytes): {_hex(data)}",
                            {"error": "length", "data": _hex(data)})
    cs, target = data[0], data[1]
    command = NMT_COMMANDS.get(cs, f"unknown command 0x{cs:02X}")
    node = target or None
    fields = {"command": command, "cs": cs, "target": target if target else "all"}
    return DecodedFrame("NMT", node, f"NMT {command} → {_node_text(node)}", fields)


def _sync(msg: can.Message, data: bytes, _node: int | None) -> DecodedFrame:
    if not data:
        return DecodedFrame("SYNC", None, "SYNC", {})
    if len(data) == 1:
        return DecodedFrame("SYNC", None, f"SYNC #{data[0]}", {"counter": data[0]})
    return DecodedFrame("SYNC", None, f"SYNC malformed ({len(data)} bytes)",
                        {"error": "length", "data": _hex(data)})


def _emcy(msg: can.Message, data: bytes, node: int | None) -> DecodedFrame:
    if len(data) < 3:
        return DecodedFrame("EMCY", node, f"EMCY node {node} malformed: {_hex(data)}",
                            {"error": "length", "data": _hex(data)})
    code = data[0] | (data[1] << 8)
    register = data[2]
    elmo = data[3] if len(data) > 3 else None
    extra = data[4:]
    name = emcy_code_name(code)
    bits = [ERROR_REGISTER_BITS[b] for b in range(8) if register >> b & 1]
    fields: dict[str, Any] = {
        "code": code,
        "code_name": name,
        "error_register": register,
        "register_bits": bits,
        "elmo_error": elmo,
        "data": _hex(extra),
    }
    summary = f"EMCY node {node}: 0x{code:04X} {name}, reg 0x{register:02X}"
    if bits:
        summary += f" [{', '.join(bits)}]"
    if elmo is not None:
        elmo_name = ELMO_ERROR_NAMES.get((code, elmo))
        fields["elmo_error_name"] = elmo_name
        summary += f", elmo 0x{elmo:02X}" + (f" {elmo_name}" if elmo_name else "")
    if extra and any(extra):
        summary += f", data {_hex(extra)}"
    return DecodedFrame("EMCY", node, summary, fields)


_EPOCH_1984 = _dt.datetime(1984, 1, 1, tzinfo=_dt.UTC)


def _time(msg: can.Message, data: bytes, _node: int | None) -> DecodedFrame:
    if len(data) != 6:
        return DecodedFrame("TIME", None, f"TIME malformed ({len(data)} bytes)",
                            {"error": "length", "data": _hex(data)})
    ms = int.from_bytes(data[0:4], "little") & 0x0FFFFFFF
    days = data[4] | (data[5] << 8)
    when = _EPOCH_1984 + _dt.timedelta(days=days, milliseconds=ms)
    iso = when.isoformat(timespec="milliseconds")
    return DecodedFrame("TIME", None, f"TIME {iso}", {"ms": ms, "days": days, "time": iso})


def _heartbeat(msg: can.Message, data: bytes, node: int | None) -> DecodedFrame:
    if msg.is_remote_frame:
        return DecodedFrame("HEARTBEAT", node, f"node guarding request node {node}",
                            {"request": True})
    if len(data) != 1:
        return DecodedFrame("HEARTBEAT", node, f"HB node {node} malformed: {_hex(data)}",
                            {"error": "length", "data": _hex(data)})
    code = data[0] & 0x7F
    toggle = data[0] >> 7
    state = HEARTBEAT_STATES.get(code, f"unknown state 0x{code:02X}")
    summary = f"HB node {node}: {state}" + (" (toggle)" if toggle else "")
    return DecodedFrame("HEARTBEAT", node, summary,
                        {"state": state, "state_code": code, "toggle": toggle})


# -- SDO --------------------------------------------------------------------------------------


def _mux(data: bytes) -> tuple[int, int]:
    return data[1] | (data[2] << 8), data[3]


def _u32(data: bytes, start: int) -> int:
    return int.from_bytes(data[start:start + 4], "little")


def _sdo_initiate(fields: dict[str, Any], data: bytes, what: str) -> str:
    """Initiate download request / initiate upload response: expedited data or size."""
    b0 = data[0]
    expedited, size_set = bool(b0 & 0x02), bool(b0 & 0x01)
    index, sub = _mux(data)
    fields.update(index=index, sub=sub, expedited=expedited, size_indicated=size_set)
    head = f"{what} 0x{index:04X}:{sub:02X}"
    if expedited:
        n = 4 - ((b0 >> 2) & 0x03) if size_set else 4
        payload = data[4:4 + n]
        fields.update(size=len(payload), data=_hex(payload))
        return f"{head} expedited {len(payload)} B = {_hex(payload)}"
    if size_set:
        size = _u32(data, 4)
        fields["size"] = size
        return f"{head} segmented, {size} B"
    return f"{head} segmented, size not indicated"


def _sdo_segment(fields: dict[str, Any], data: bytes, what: str) -> str:
    b0 = data[0]
    toggle, last = (b0 >> 4) & 1, bool(b0 & 0x01)
    payload = data[1:8 - ((b0 >> 1) & 0x07)]
    fields.update(toggle=toggle, last=last, size=len(payload), data=_hex(payload))
    return f"{what} t={toggle} {len(payload)} B{' last' if last else ''} = {_hex(payload)}"


def _sdo_abort(fields: dict[str, Any], data: bytes) -> str:
    index, sub = _mux(data)
    code = _u32(data, 4)
    name = sdo_abort_name(code)
    fields.update(index=index, sub=sub, abort_code=code, abort_name=name)
    return f"abort 0x{index:04X}:{sub:02X} 0x{code:08X} {name}"


def _block_initiate(
    fields: dict[str, Any], data: bytes, command: str, label: str
) -> tuple[str, dict[str, Any]]:
    """A block initiate (download request or upload response): address, CRC and size flags."""
    b0 = data[0]
    index, sub = _mux(data)
    crc, size_set = bool(b0 & 0x04), bool(b0 & 0x02)
    fields.update(command=command, index=index, sub=sub, crc=crc, size_indicated=size_set)
    text = label.format(mux=f"0x{index:04X}:{sub:02X}")
    if size_set:
        fields["size"] = _u32(data, 4)
        text += f", {fields['size']} B"
    return text + (", CRC" if crc else ""), fields


def _block_end(
    fields: dict[str, Any], data: bytes, command: str, label: str
) -> tuple[str, dict[str, Any]]:
    """A block end request (either direction): unused bytes of the last segment and the CRC."""
    unused = (data[0] >> 2) & 0x07
    crc_value = data[1] | (data[2] << 8)
    fields.update(command=command, unused_bytes=unused, crc_value=crc_value)
    return f"{label}, last segment {7 - unused} B, CRC 0x{crc_value:04X}", fields


def _sdo_request(data: bytes) -> tuple[str, dict[str, Any]]:
    """Client → server (0x600 + node): by client command specifier."""
    b0 = data[0]
    ccs = b0 >> 5
    fields: dict[str, Any] = {"ccs": ccs}
    if ccs == 1:
        fields["command"] = "initiate download request"
        return _sdo_initiate(fields, data, "download"), fields
    if ccs == 2:
        index, sub = _mux(data)
        fields.update(command="initiate upload request", index=index, sub=sub)
        return f"upload 0x{index:04X}:{sub:02X}", fields
    if ccs == 0:
        fields["command"] = "download segment request"
        return _sdo_segment(fields, data, "download segment"), fields
    if ccs == 3:
        toggle = (b0 >> 4) & 1
        fields.update(command="upload segment request", toggle=toggle)
        return f"upload segment request t={toggle}", fields
    if ccs == 4:
        fields["command"] = "abort"
        return _sdo_abort(fields, data), fields
    if ccs == 6:  # block download
        if b0 & 0x01 == 0:
            return _block_initiate(fields, data, "block download initiate request",
                                   "block download {mux}")
        return _block_end(fields, data, "block download end request", "block download end")
    if ccs == 5:  # block upload
        cs = b0 & 0x03
        if cs == 0:
            index, sub = _mux(data)
            crc = bool(b0 & 0x04)
            fields.update(command="block upload initiate request", index=index, sub=sub,
                          crc=crc, blksize=data[4], pst=data[5])
            return (f"block upload 0x{index:04X}:{sub:02X}, blksize {data[4]}"
                    + (", CRC" if crc else "")), fields
        if cs == 3:
            fields["command"] = "block upload start"
            return "block upload start", fields
        if cs == 2:
            fields.update(command="block upload ack", ackseq=data[1], blksize=data[2])
            return f"block upload ack seq {data[1]}, next blksize {data[2]}", fields
        fields["command"] = "block upload end response"
        return "block upload end response", fields
    fields["command"] = f"unknown client command 0x{b0:02X}"
    return fields["command"], fields


def _sdo_response(data: bytes) -> tuple[str, dict[str, Any]]:
    """Server → client (0x580 + node): by server command specifier."""
    b0 = data[0]
    scs = b0 >> 5
    fields: dict[str, Any] = {"scs": scs}
    if scs == 3:
        index, sub = _mux(data)
        fields.update(command="initiate download response", index=index, sub=sub)
        return f"download 0x{index:04X}:{sub:02X} ok", fields
    if scs == 2:
        fields["command"] = "initiate upload response"
        return _sdo_initiate(fields, data, "upload"), fields
    if scs == 1:
        toggle = (b0 >> 4) & 1
        fields.update(command="download segment response", toggle=toggle)
        return f"download segment ok t={toggle}", fields
    if scs == 0:
        fields["command"] = "upload segment response"
        return _sdo_segment(fields, data, "upload segment"), fields
    if scs == 4:
        fields["command"] = "abort"
        return _sdo_abort(fields, data), fields
    if scs == 5:  # block download
        ss = b0 & 0x03
        if ss == 0:
            index, sub = _mux(data)
            crc = bool(b0 & 0x04)
            fields.update(command="block download initiate response", index=index, sub=sub,
                          crc=crc, blksize=data[4])
            return (f"block download 0x{index:04X}:{sub:02X} ok, blksize {data[4]}"
                    + (", CRC" if crc else "")), fields
        if ss == 2:
            fields.update(command="block download ack", ackseq=data[1], blksize=data[2])
            return f"block download ack seq {data[1]}, next blksize {data[2]}", fields
        fields["command"] = "block download end response"
        return "block download end ok", fields
    if scs == 6:  # block upload
        if b0 & 0x01 == 0:
            return _block_initiate(fields, data, "block upload initiate response",
                                   "block upload {mux} ok")
        return _block_end(fields, data, "block upload end request", "block upload end")
    fields["command"] = f"unknown server command 0x{b0:02X}"
    return fields["command"], fields


def _sdo_block_segment(data: bytes) -> tuple[str, dict[str, Any]]:
    seqno, last = data[0] & 0x7F, bool(data[0] & 0x80)
    payload = data[1:8]
    fields = {"command": "block segment", "seqno": seqno, "last": last, "data": _hex(payload)}
    return f"block segment {seqno}{' last' if last else ''} = {_hex(payload)}", fields


def _sdo_frame(kind: str, node: int | None, data: bytes, block_segment: bool) -> DecodedFrame:
    if len(data) != 8:
        return DecodedFrame(kind, node, f"{kind} node {node} malformed ({len(data)} bytes): "
                            f"{_hex(data)}", {"error": "length", "data": _hex(data)})
    if block_segment:
        text, fields = _sdo_block_segment(data)
    elif kind == "SDO_RX":
        text, fields = _sdo_request(data)
    else:
        text, fields = _sdo_response(data)
    return DecodedFrame(kind, node, f"{kind} node {node}: {text}", fields)


def _sdo_rx(msg: can.Message, data: bytes, node: int | None) -> DecodedFrame:
    return _sdo_frame("SDO_RX", node, data, False)


def _sdo_tx(msg: can.Message, data: bytes, node: int | None) -> DecodedFrame:
    return _sdo_frame("SDO_TX", node, data, False)


# -- PDO --------------------------------------------------------------------------------------

_SIGNED = frozenset({0x02, 0x03, 0x04, 0x10, 0x12, 0x13, 0x14, 0x15})
_REAL32, _REAL64 = 0x08, 0x11
_BOOLEAN = 0x01
_VISIBLE_STRING, _OCTET_STRING, _UNICODE_STRING, _DOMAIN = 0x09, 0x0A, 0x0B, 0x0F
_DUMMY_INDICES = range(0x0001, 0x0008)  # dummy mapping entries: index = data type
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")


def _field_value(raw: int, bits: int, data_type: int) -> Any:
    if data_type in _SIGNED:
        return raw - (1 << bits) if raw >> (bits - 1) else raw
    if data_type == _REAL32 and bits == 32:
        return _F32.unpack(raw.to_bytes(4, "little"))[0]
    if data_type == _REAL64 and bits == 64:
        return _F64.unpack(raw.to_bytes(8, "little"))[0]
    if data_type == _BOOLEAN:
        return bool(raw)
    if data_type in (_VISIBLE_STRING, _OCTET_STRING, _UNICODE_STRING, _DOMAIN):
        raw_bytes = raw.to_bytes((bits + 7) // 8, "little")
        if data_type == _VISIBLE_STRING:
            return raw_bytes.decode("latin-1")
        if data_type == _UNICODE_STRING:
            return raw_bytes.decode("utf-16-le", errors="replace")
        return raw_bytes
    return raw  # unsigned integers, TIME_OF_DAY / TIME_DIFFERENCE as raw numbers


def unpack_pdo(data: bytes, layout: Sequence[MappedField]) -> tuple[dict[str, Any], str | None]:
    """Values of a PDO's mapped objects by name (little-endian, bit-packed, CiA 301 types).

    Returns (values, problem): problem says if the frame is shorter than the mapping (the
    EMCY 0x8210 case) or longer; values then holds what the frame does contain.
    """
    total = int.from_bytes(data, "little")
    available = 8 * len(data)
    values: dict[str, Any] = {}
    offset = 0
    problem = None
    for f in layout:
        bits = f.bit_length
        if offset + bits > available:
            problem = f"frame has {len(data)} B, mapping needs {(offset + bits + 7) // 8}+ B"
            break
        if f.index not in _DUMMY_INDICES and bits > 0:
            raw = (total >> offset) & ((1 << bits) - 1)
            name = f.name or f"0x{f.index:04X}:{f.sub:02X}"
            if name in values:
                name = f"{name}@0x{f.index:04X}:{f.sub:02X}"
            values[name] = _field_value(raw, bits, f.data_type)
        offset += bits
    else:
        if (offset + 7) // 8 < len(data):
            problem = f"frame has {len(data)} B, mapping has {(offset + 7) // 8} B"
    return values, problem


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, bytes):
        return value.hex().upper()
    return str(value)


def _pdo_frame(kind: str, node: int | None, msg: can.Message, data: bytes,
               layouts: LayoutProvider | None) -> DecodedFrame:
    label = f"{kind} node {node}" if node is not None else f"{kind} 0x{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        return DecodedFrame(kind, node, f"{label}: remote request", {"request": True})
    layout = layouts(msg.arbitration_id) if layouts is not None else None
    if layout is None:
        return DecodedFrame(kind, node, f"{label}: {_hex(data)}", {"data": _hex(data)})
    values, problem = unpack_pdo(data, layout)
    fields: dict[str, Any] = {"values": values, "data": _hex(data)}
    text = " ".join(f"{k}={_format_value(v)}" for k, v in values.items())
    if problem:
        fields["error"] = problem
        text += f" ({problem})"
    return DecodedFrame(kind, node, f"{label}: {text}", fields)


# -- routing ----------------------------------------------------------------------------------

_Decoder = Callable[[can.Message, bytes, "int | None"], DecodedFrame]
_PDO = "pdo"  # marker: decoded with the layout provider


def _build_routes() -> list[tuple[str, int | None, Any]]:
    routes: list[tuple[str, int | None, Any]] = [("UNKNOWN", None, None)] * 0x800
    routes[0x000] = ("NMT", None, _nmt)
    routes[0x080] = ("SYNC", None, _sync)
    routes[0x100] = ("TIME", None, _time)
    for node in range(1, 128):
        routes[0x080 + node] = ("EMCY", node, _emcy)
        for n in range(4):
            routes[0x180 + 0x100 * n + node] = (f"TPDO{n + 1}", node, _PDO)
            routes[0x200 + 0x100 * n + node] = (f"RPDO{n + 1}", node, _PDO)
        routes[0x580 + node] = ("SDO_TX", node, _sdo_tx)
        routes[0x600 + node] = ("SDO_RX", node, _sdo_rx)
        routes[0x700 + node] = ("HEARTBEAT", node, _heartbeat)
    return routes


_ROUTES = _build_routes()


def decode_frame(msg: can.Message, layouts: LayoutProvider | None = None) -> DecodedFrame:
    """Decode one frame (stateless; see `FrameDecoder` for SDO block transfers)."""
    data = bytes(msg.data)
    if msg.is_extended_id or msg.is_error_frame or msg.is_fd:
        return _unknown(msg, data, layouts)
    kind, node, decoder = _ROUTES[msg.arbitration_id & 0x7FF]
    if decoder is _PDO:
        return _pdo_frame(kind, node, msg, data, layouts)
    if decoder is None:
        return _unknown(msg, data, layouts)
    result: DecodedFrame = decoder(msg, data, node)
    return result


def _unknown(msg: can.Message, data: bytes, layouts: LayoutProvider | None) -> DecodedFrame:
    if msg.is_error_frame:
        return DecodedFrame("UNKNOWN", None, "error frame", {"error_frame": True})
    if layouts is not None and not msg.is_fd:
        layout = layouts(msg.arbitration_id)
        if layout is not None:  # a PDO remapped onto a COB-ID outside the predefined set
            return _pdo_frame("PDO", None, msg, data, lambda _cob: layout)
    width = 8 if msg.is_extended_id else 3
    text = f"0x{msg.arbitration_id:0{width}X}" + (" RTR" if msg.is_remote_frame else "")
    return DecodedFrame("UNKNOWN", None, f"{text}: {_hex(data)}" if data else text,
                        {"data": _hex(data)})


class FrameDecoder:
    """Stream decoder: `decode_frame` plus SDO block-transfer tracking per node.

    Feed it every frame of one bus in order. It learns from the SDO handshake when a
    node's next frames are block segments (client → server after a block download
    initiate response, server → client after a block upload start) and when they stop.
    """

    def __init__(self, layouts: LayoutProvider | None = None) -> None:
        self.layouts = layouts
        # node -> [direction of segments "SDO_RX"/"SDO_TX", seqno of the last segment or 0,
        #          end expected (the last segment was acknowledged)]
        self._blocks: dict[int, list[Any]] = {}

    def decode(self, msg: can.Message) -> DecodedFrame:
        if msg.is_extended_id or msg.is_error_frame or msg.is_fd:
            return decode_frame(msg, self.layouts)
        kind, node, _ = _ROUTES[msg.arbitration_id & 0x7FF]
        if kind not in ("SDO_RX", "SDO_TX") or node is None:
            decoded = decode_frame(msg, self.layouts)
            self._end_blocks_on_reset(decoded)
            return decoded
        data = bytes(msg.data)
        block = self._blocks.get(node)
        is_segment = (
            block is not None and block[0] == kind and not block[2]
            and len(data) == 8 and data[0] != 0x80  # 0x80 in a block is an abort
        )
        decoded = _sdo_frame(kind, node, data, is_segment)
        self._track(node, kind, decoded.fields, is_segment)
        return decoded

    def _track(self, node: int, kind: str, fields: Mapping[str, Any], is_segment: bool) -> None:
        block = self._blocks.get(node)
        if is_segment and block is not None:
            if fields["last"]:
                block[1] = fields["seqno"]
            return
        command = fields.get("command")
        if kind == "SDO_RX" and command and "initiate" in command and command.endswith("request"):
            self._blocks.pop(node, None)  # a new transfer ends whatever was going on
        if command == "block download initiate response":
            self._blocks[node] = ["SDO_RX", 0, False]
        elif command == "block upload start":
            self._blocks[node] = ["SDO_TX", 0, False]
        elif command in ("block download ack", "block upload ack") and block is not None:
            # The last segment acknowledged: the sender's next frame is its end command.
            # An ack below it asks for a retransmission, so segments go on.
            if block[1] and fields["ackseq"] >= block[1]:
                block[2] = True
            else:
                block[1] = 0
        elif command == "abort" or (command or "").endswith(("end request", "end response")):
            self._blocks.pop(node, None)


    def _end_blocks_on_reset(self, decoded: DecodedFrame) -> None:
        """A boot-up, an NMT stop or reset ends the SDO transfers of the nodes it reaches."""
        if decoded.kind == "HEARTBEAT" and decoded.node_id is not None:
            if decoded.fields.get("state") == "boot-up":
                self._blocks.pop(decoded.node_id, None)
        elif decoded.kind == "NMT" and decoded.fields.get("cs") in (0x02, 0x81, 0x82):
            target = decoded.fields.get("target")
            if target == "all":
                self._blocks.clear()
            else:
                self._blocks.pop(int(target), None)


def format_frame(msg: can.Message, decoded: DecodedFrame | None = None) -> str:
    """One log line: time, identifier, DLC, data, meaning."""
    if decoded is None:
        decoded = decode_frame(msg)
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = "remote" if msg.is_remote_frame else _hex(bytes(msg.data))
    return f"{msg.timestamp:12.6f}  {ident:>8}  [{msg.dlc}]  {data:<23}  {decoded.summary}"
