"""Synthetic CANopen frames for the live-view tests: what a master and its nodes would send."""

from __future__ import annotations

import struct

import can

from hil.live.state import LiveBusState


def frame(cob: int, data: bytes | list[int] = b"", **kw: object) -> can.Message:
    options: dict[str, object] = {"is_extended_id": False, **kw}
    return can.Message(arbitration_id=cob, data=bytes(data), **options)  # type: ignore[arg-type]


def heartbeat(node: int, state: int) -> can.Message:
    return frame(0x700 + node, [state])


def emcy(node: int, code: int, register: int = 0x01, elmo: int = 0) -> can.Message:
    return frame(0x080 + node, struct.pack("<HBB4x", code, register, elmo))


def sdo_download(state: LiveBusState, node: int, index: int, sub: int, value: int, size: int,
                 t: float, *, confirm: bool = True) -> None:
    """An expedited download request, and (confirm) the node's initiate download response."""
    cmd = 0x23 | ((4 - size) << 2)
    payload = value.to_bytes(size, "little", signed=value < 0).ljust(4, b"\0")
    state.feed(frame(0x600 + node, struct.pack("<BHB", cmd, index, sub) + payload), t)
    if confirm:
        state.feed(frame(0x580 + node, struct.pack("<BHB4x", 0x60, index, sub)), t)


def sdo_upload(state: LiveBusState, node: int, index: int, sub: int, value: int, size: int,
               t: float) -> None:
    """An upload request and the node's expedited response carrying `value`."""
    state.feed(frame(0x600 + node, struct.pack("<BHB4x", 0x40, index, sub)), t)
    cmd = 0x43 | ((4 - size) << 2)
    payload = value.to_bytes(size, "little", signed=value < 0).ljust(4, b"\0")
    state.feed(frame(0x580 + node, struct.pack("<BHB", cmd, index, sub) + payload), t)


def remap(state: LiveBusState, node: int, tpdo: bool, number: int, entries: list[int],
          cob_id: int, t: float) -> None:
    """The CiA 301 remap sequence a master (canopen's PdoMap.save) sends, all confirmed."""
    comm = (0x1800 if tpdo else 0x1400) + number - 1
    mapping = (0x1A00 if tpdo else 0x1600) + number - 1
    sdo_download(state, node, comm, 1, cob_id | 0x80000000, 4, t)
    sdo_download(state, node, comm, 2, 1, 1, t)
    sdo_download(state, node, mapping, 0, 0, 1, t)
    for k, entry in enumerate(entries, start=1):
        sdo_download(state, node, mapping, k, entry, 4, t)
    sdo_download(state, node, mapping, 0, len(entries), 1, t)
    sdo_download(state, node, comm, 1, cob_id, 4, t)
