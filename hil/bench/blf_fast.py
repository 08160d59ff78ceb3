"""A classic CAN frame into python-can's BLFWriter in one struct pack (the bus-log writer's
hot path).

`BLFWriter.on_message_received` takes a `can.Message` and packs three structs per frame;
with the `Message` built from the frame tuple first, that was ~3.8 of the writer's 4.3 µs
per frame, and in lockstep the writer process's CPU competes with the bench and the
controller on a 2-core machine. `FastBlf.add` appends the same bytes (object header,
header v1, CAN_MESSAGE body, 48 bytes, no padding) to the writer's container buffer and
keeps its counters, so `stop()` writes the same file. It uses python-can's format
constants and the writer's internal buffer: `FastBlf.of` returns None (use the ordinary
path) unless the logger is exactly `can.BLFWriter` with those internals, and
tests/bench/test_blf_fast.py asserts byte-for-byte equality with the ordinary path.

Frames with a channel, error frames and CAN FD frames take the ordinary path.
"""

from __future__ import annotations

import struct
from typing import Any

__all__ = ["FastBlf"]

_INTERNALS = ("_buffer", "_buffer_size", "object_count", "start_timestamp", "stop_timestamp",
              "max_container_size", "_flush", "channel")


class FastBlf:
    """`add` = `writer.on_message_received(Message(...))` for a classic frame without a
    channel."""

    def __init__(self, writer: Any) -> None:
        from can.io import blf

        self.writer = writer
        header = struct.Struct(blf.OBJ_HEADER_BASE_STRUCT.format
                               + blf.OBJ_HEADER_V1_STRUCT.format.lstrip("<")
                               + blf.CAN_MSG_STRUCT.format.lstrip("<"))
        self._pack = header.pack
        self._header_size = blf.OBJ_HEADER_BASE_STRUCT.size + blf.OBJ_HEADER_V1_STRUCT.size
        self._size = header.size  # CAN_MSG_STRUCT is 16 bytes: no padding to 4
        self._kind = blf.CAN_MESSAGE
        self._time_kind = blf.TIME_ONE_NANS
        self._ext, self._remote, self._tx = blf.CAN_MSG_EXT, blf.REMOTE_FLAG, blf.DIR

    @classmethod
    def of(cls, logger: object) -> FastBlf | None:
        """A fast path for `logger`, or None where only the ordinary one is safe."""
        try:
            from can.io import blf
        except ImportError:
            return None
        if type(logger) is not blf.BLFWriter or not all(hasattr(logger, a) for a in _INTERNALS):
            return None
        if blf.CAN_MSG_STRUCT.size % 4:
            return None  # would need padding: not the layout this was written for
        return cls(logger)

    def add(self, timestamp: float, arbitration_id: int, is_extended_id: bool,
            is_remote_frame: bool, is_rx: bool, dlc: int, data: bytes) -> None:
        w = self.writer
        if w.start_timestamp is None:
            w.start_timestamp = int(timestamp * 1000) / 1000  # as BLFWriter: ms precision
        w.stop_timestamp = timestamp
        stamp = int((timestamp - w.start_timestamp) * 1e9)
        size = self._size
        w._buffer.append(self._pack(
            b"LOBJ", self._header_size, 1, size, self._kind,
            self._time_kind, 0, 0, max(stamp, 0),
            w.channel, (self._remote if is_remote_frame else 0) | (0 if is_rx else self._tx),
            dlc, arbitration_id | self._ext if is_extended_id else arbitration_id,
            b"" if is_remote_frame else data))
        w._buffer_size += size
        w.object_count += 1
        if w._buffer_size >= w.max_container_size:
            w._flush()
