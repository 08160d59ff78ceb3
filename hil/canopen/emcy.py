"""EMCY producer of CiA 301 (§7.2.7): active errors, 0x1001, 0x1003 history, 0x1014, 0x1015.

The device states *which errors are active* (``raise_error`` / ``clear_error``); this module
derives everything the bus sees from that set: the error register, the history, the EMCY
frames (held back by the inhibit time, never dropped by it) and the error-reset frame when
the last active error goes away. One place owns 0x1001 and 0x1003 so they never disagree.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .sdo_abort import VALUE_RANGE, SdoAbort

if TYPE_CHECKING:
    from .clock import BenchClock, Timer
    from .od import ObjectStore

__all__ = [
    "EMCY_COB_INDEX",
    "ERROR_REGISTER_INDEX",
    "ERROR_RESET",
    "HISTORY_INDEX",
    "INHIBIT_INDEX",
    "ActiveError",
    "EmcyProducer",
    "ErrorRegister",
    "emcy_frame",
]

ERROR_REGISTER_INDEX = 0x1001
HISTORY_INDEX = 0x1003
EMCY_COB_INDEX = 0x1014
INHIBIT_INDEX = 0x1015
ERROR_RESET = 0x0000

_COB_INVALID = 1 << 31
_COB_EXTENDED = 1 << 29


class ErrorRegister:
    """Bits of 0x1001 (CiA 301 Table 48)."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    PROFILE = 0x20
    MANUFACTURER = 0x80


@dataclass(frozen=True, slots=True)
class ActiveError:
    """One active error: its EMCY code, the register bits it sets, its manufacturer bytes."""

    code: int
    register_bits: int
    manufacturer: bytes


def emcy_frame(code: int, register: int, manufacturer: bytes = b"") -> bytes:
    """The 8 data bytes of an EMCY frame: code (LE), error register, 5 manufacturer bytes."""
    if len(manufacturer) > 5:
        raise ValueError("an EMCY frame has room for 5 manufacturer-specific bytes")
    return bytes((code & 0xFF, (code >> 8) & 0xFF, register & 0xFF)) + manufacturer.ljust(5, b"\0")


class EmcyProducer:
    """Active-error set → EMCY frames, error register and error history of one node.

    ``send(cob_id, data)`` is the node's gated transmit (it drops frames while the node is
    STOPPED, powered off or bus-off); this class never looks at NMT state itself.
    """

    def __init__(
        self,
        od: ObjectStore,
        clock: BenchClock,
        send: Callable[[int, bytes], None],
    ) -> None:
        self._od = od
        self._clock = clock
        self._send = send
        self._active: dict[int, ActiveError] = {}
        self._queue: deque[bytes] = deque()
        self._next_allowed_us = 0
        self._timer: Timer | None = None
        self._has_register = _has(od, ERROR_REGISTER_INDEX, 0)
        self._history_len = _history_length(od)
        self._cob_id: int | None = None
        self._inhibit_us = 0
        self.reload()

    # -- configuration (0x1014, 0x1015) ---------------------------------------------------

    def reload(self) -> None:
        """Re-read 0x1014 and 0x1015 from the object dictionary (after a write or a reset)."""
        cob = self._od.get(EMCY_COB_INDEX, 0) if _has(self._od, EMCY_COB_INDEX, 0) else None
        self._cob_id = None if cob is None or cob & _COB_INVALID else cob & 0x7FF
        inhibit = self._od.get(INHIBIT_INDEX, 0) if _has(self._od, INHIBIT_INDEX, 0) else 0
        self._inhibit_us = int(inhibit) * 100

    def check_write(self, index: int, sub: int, value: int) -> None:
        """CiA 301 rules on 0x1003:0 and 0x1014 writes; raises :class:`SdoAbort` to refuse."""
        if index == HISTORY_INDEX and sub == 0 and value != 0:
            raise SdoAbort(VALUE_RANGE, "only 0 may be written to 0x1003:0 (clear history)")
        if index == EMCY_COB_INDEX:
            if value & _COB_EXTENDED or value & 0x1FFFF800:
                raise SdoAbort(VALUE_RANGE, "EMCY COB-ID: 11-bit identifiers only")
            current = self._od.get(EMCY_COB_INDEX, 0)
            both_valid = not (current & _COB_INVALID) and not (value & _COB_INVALID)
            if both_valid and (current & 0x7FF) != (value & 0x7FF):
                raise SdoAbort(VALUE_RANGE, "EMCY COB-ID may change only while bit 31 is set")

    @property
    def cob_id(self) -> int | None:
        """The EMCY COB-ID in use, None while 0x1014 bit 31 disables EMCY."""
        return self._cob_id

    # -- active errors --------------------------------------------------------------------

    @property
    def active(self) -> dict[int, ActiveError]:
        """Active errors by code (a copy)."""
        return dict(self._active)

    def is_active(self, code: int) -> bool:
        """True while ``code`` is in the active-error set."""
        return code in self._active

    @property
    def error_register(self) -> int:
        """0x1001 as derived from the active errors (bit 0 set while any error is active)."""
        register = 0
        for err in self._active.values():
            register |= err.register_bits
        return (register | ErrorRegister.GENERIC) if self._active else register

    def raise_error(
        self, code: int, register_bits: int, manufacturer: bytes = b"", *, force: bool = False
    ) -> bool:
        """Make ``code`` active; send an EMCY and log it in 0x1003. Returns True if sent.

        Raising an error that is already active with the same manufacturer bytes is a no-op
        (call it on the edge, or repeatedly, both work); ``force`` sends it again anyway.
        """
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY error code must be 0x0001..0xFFFF, not 0x{code:X}")
        manufacturer = bytes(manufacturer)
        frame_bytes = emcy_frame(code, 0, manufacturer)  # validates the manufacturer length
        previous = self._active.get(code)
        new = ActiveError(code, register_bits & 0xFF, manufacturer)
        if previous == new and not force:
            return False
        self._active[code] = new
        register = self._write_register()
        self._push_history(code, manufacturer)
        self._emit(frame_bytes[:2] + bytes((register,)) + frame_bytes[3:])
        return True

    def clear_error(self, code: int) -> bool:
        """Make ``code`` inactive; when no error is left, send the error-reset EMCY (0x0000)."""
        if self._active.pop(code, None) is None:
            return False
        register = self._write_register()
        if not self._active:
            self._emit(emcy_frame(ERROR_RESET, register))
        return True

    def clear_all(self) -> None:
        """Clear every active error (one error-reset frame if any was active)."""
        if self._active:
            self._active.clear()
            self._emit(emcy_frame(ERROR_RESET, self._write_register()))

    # -- history (0x1003) -----------------------------------------------------------------

    @property
    def history(self) -> list[int]:
        """0x1003 entries, newest first (code in bits 0–15, manufacturer info in 16–31)."""
        if not self._history_len:
            return []
        count = self._od.get(HISTORY_INDEX, 0)
        return [self._od.get(HISTORY_INDEX, k) for k in range(1, count + 1)]

    def clear_history(self) -> None:
        """What writing 0 to 0x1003:0 does: count 0 and every entry zeroed."""
        if not self._history_len:
            return
        for k in range(1, self._history_len + 1):
            self._od.set(HISTORY_INDEX, k, 0)
        self._od.set(HISTORY_INDEX, 0, 0)

    # -- lifecycle ------------------------------------------------------------------------

    def reset(self, *, clear_errors: bool) -> None:
        """Drop queued frames and timers; ``clear_errors`` (power-on, reset node) also
        forgets the active errors and empties the history: 0x1003:0 = 0 and every entry 0,
        whatever DefaultValue the EDS gives them (a fresh device has logged no error, and a
        count above 0 would present zeroed entries as errors)."""
        self._queue.clear()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._next_allowed_us = 0
        if clear_errors:
            self._active.clear()
            self.clear_history()
        self._write_register()
        self.reload()

    # -- internals ------------------------------------------------------------------------

    def _write_register(self) -> int:
        register = self.error_register
        if self._has_register:
            self._od.set(ERROR_REGISTER_INDEX, 0, register)
        return register

    def _push_history(self, code: int, manufacturer: bytes) -> None:
        depth = self._history_len
        if not depth:
            return
        count = self._od.get(HISTORY_INDEX, 0)
        new_count = min(count + 1, depth)
        for k in range(new_count, 1, -1):
            self._od.set(HISTORY_INDEX, k, self._od.get(HISTORY_INDEX, k - 1))
        info = int.from_bytes(manufacturer[:2].ljust(2, b"\0"), "little")
        self._od.set(HISTORY_INDEX, 1, (info << 16) | code)
        self._od.set(HISTORY_INDEX, 0, new_count)

    def _emit(self, data: bytes) -> None:
        if self._cob_id is None:
            return
        now = self._clock.now_us
        if not self._queue and now >= self._next_allowed_us:
            self._transmit(data)
            return
        self._queue.append(data)
        if self._timer is None or not self._timer.active:
            self._timer = self._clock.call_at(
                max(now, self._next_allowed_us), self._drain, name="emcy-inhibit"
            )

    def _drain(self) -> None:
        if not self._queue:
            return
        self._transmit(self._queue.popleft())
        if self._queue:
            self._timer = self._clock.call_at(
                self._next_allowed_us, self._drain, name="emcy-inhibit"
            )

    def _transmit(self, data: bytes) -> None:
        self._next_allowed_us = self._clock.now_us + self._inhibit_us
        if self._cob_id is not None:
            self._send(self._cob_id, data)


def _has(od: ObjectStore, index: int, sub: int) -> bool:
    try:
        od.entry(index, sub)
    except (KeyError, SdoAbort):
        return False
    return True


def _history_length(od: ObjectStore) -> int:
    """Depth of 0x1003: its highest sub-index defined in the EDS (0 if there is none)."""
    try:
        obj = od.od[HISTORY_INDEX]
    except KeyError:
        return 0
    subs = getattr(obj, "subindices", None)
    return max(subs) if subs else 0
