"""SDO abort codes (CiA 301 §7.2.4.3.17) and the `SdoAbort` exception.

This is the one table of abort codes in the emulation core: the object dictionary, the SDO
server and the node raise `SdoAbort(code)`, and logs/decoders name a code with
`abort_name(code)`. It holds every code of SPEC §5 plus the block-transfer codes.
"""

from __future__ import annotations

from typing import Final

TOGGLE_NOT_ALTERNATED: Final = 0x05030000
TIMEOUT: Final = 0x05040000
BAD_COMMAND: Final = 0x05040001
INVALID_BLOCK_SIZE: Final = 0x05040002
INVALID_SEQUENCE: Final = 0x05040003
CRC_ERROR: Final = 0x05040004
OUT_OF_MEMORY: Final = 0x05040005
UNSUPPORTED_ACCESS: Final = 0x06010000
WRITE_ONLY: Final = 0x06010001
READ_ONLY: Final = 0x06010002
NO_OBJECT: Final = 0x06020000
NOT_MAPPABLE: Final = 0x06040041
PDO_TOO_LONG: Final = 0x06040042
PARAMETER_INCOMPATIBLE: Final = 0x06040043
INTERNAL_INCOMPATIBILITY: Final = 0x06040047
HARDWARE_ERROR: Final = 0x06060000
LENGTH_MISMATCH: Final = 0x06070010
LENGTH_TOO_HIGH: Final = 0x06070012
LENGTH_TOO_LOW: Final = 0x06070013
NO_SUBINDEX: Final = 0x06090011
VALUE_RANGE: Final = 0x06090030
VALUE_TOO_HIGH: Final = 0x06090031
VALUE_TOO_LOW: Final = 0x06090032
MAX_LESS_THAN_MIN: Final = 0x06090036
GENERAL_ERROR: Final = 0x08000000
CANNOT_STORE: Final = 0x08000020
LOCAL_CONTROL: Final = 0x08000021
DEVICE_STATE: Final = 0x08000022
NO_DATA: Final = 0x08000024

#: Code → CiA 301 meaning (short form).
ABORT_NAMES: Final[dict[int, str]] = {
    TOGGLE_NOT_ALTERNATED: "toggle bit not alternated",
    TIMEOUT: "SDO protocol timed out",
    BAD_COMMAND: "client/server command specifier not valid or unknown",
    INVALID_BLOCK_SIZE: "invalid block size (block mode only)",
    INVALID_SEQUENCE: "invalid sequence number (block mode only)",
    CRC_ERROR: "CRC error (block mode only)",
    OUT_OF_MEMORY: "out of memory",
    UNSUPPORTED_ACCESS: "unsupported access to an object",
    WRITE_ONLY: "attempt to read a write-only object",
    READ_ONLY: "attempt to write a read-only object",
    NO_OBJECT: "object does not exist in the object dictionary",
    NOT_MAPPABLE: "object cannot be mapped to the PDO",
    PDO_TOO_LONG: "number and length of mapped objects would exceed PDO length",
    PARAMETER_INCOMPATIBLE: "general parameter incompatibility",
    INTERNAL_INCOMPATIBILITY: "general internal incompatibility in the device",
    HARDWARE_ERROR: "access failed due to a hardware error",
    LENGTH_MISMATCH: "data type does not match, length of service parameter does not match",
    LENGTH_TOO_HIGH: "data type does not match, length of service parameter too high",
    LENGTH_TOO_LOW: "data type does not match, length of service parameter too low",
    NO_SUBINDEX: "sub-index does not exist",
    VALUE_RANGE: "invalid value for parameter (download only)",
    VALUE_TOO_HIGH: "value of parameter written too high (download only)",
    VALUE_TOO_LOW: "value of parameter written too low (download only)",
    MAX_LESS_THAN_MIN: "maximum value is less than minimum value",
    GENERAL_ERROR: "general error",
    CANNOT_STORE: "data cannot be transferred or stored to the application",
    LOCAL_CONTROL: "data cannot be transferred or stored because of local control",
    DEVICE_STATE: "data cannot be transferred or stored because of the present device state",
    NO_DATA: "no data available",
}


def abort_name(code: int) -> str:
    """Meaning of an abort code, or a hex placeholder for codes not in the table."""
    return ABORT_NAMES.get(code, f"unknown abort code 0x{code:08X}")


class SdoAbort(Exception):  # noqa: N818 - the contract names it SdoAbort
    """An SDO access refused with a CiA 301 abort code; the SDO server sends it to the client."""

    def __init__(self, code: int, detail: str = "") -> None:
        self.code = code
        self.detail = detail
        text = f"SDO abort 0x{code:08X} ({abort_name(code)})"
        super().__init__(f"{text}: {detail}" if detail else text)

    def __reduce__(self) -> tuple[type[SdoAbort], tuple[int, str]]:
        return (SdoAbort, (self.code, self.detail))
