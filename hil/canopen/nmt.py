"""NMT slave state machine of CiA 301 (§7.3.2): states, commands and what each state allows.

Kept apart from the node so that the rules ("PDOs only when OPERATIONAL", "no SDO in
STOPPED") live in one table that the node, the PDO engines and the tests all read.
"""

from __future__ import annotations

from enum import Enum, IntEnum

__all__ = [
    "NMT_COB_ID",
    "NmtCommand",
    "NmtState",
    "ResetKind",
    "parse_nmt_command",
    "target_state",
]

NMT_COB_ID = 0x000


class NmtState(IntEnum):
    """NMT states; the value is the byte a heartbeat frame carries for that state."""

    INITIALISING = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F

    @property
    def allows_sdo(self) -> bool:
        """SDO is served in PRE-OPERATIONAL and OPERATIONAL only (in STOPPED: no answer)."""
        return self is NmtState.PRE_OPERATIONAL or self is NmtState.OPERATIONAL

    @property
    def allows_pdo(self) -> bool:
        """PDOs are sent and received in OPERATIONAL only."""
        return self is NmtState.OPERATIONAL

    @property
    def allows_emcy_and_sync(self) -> bool:
        """EMCY and SYNC belong to PRE-OPERATIONAL and OPERATIONAL (STOPPED: NMT + heartbeat)."""
        return self is NmtState.PRE_OPERATIONAL or self is NmtState.OPERATIONAL


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of a frame on COB-ID 0x000)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class ResetKind(Enum):
    """What a reset brings back: given to the device hook ``on_reset(kind)``."""

    #: NMT reset node: application and communication parameters (defaults or stored).
    NODE = "node"
    #: NMT reset communication: only 0x1000–0x1FFF (defaults or stored).
    COMMUNICATION = "communication"
    #: Power cycle (a fault or the bench): all volatile state lost, like reset node.
    POWER = "power"


_STATE_AFTER: dict[NmtCommand, NmtState] = {
    NmtCommand.START: NmtState.OPERATIONAL,
    NmtCommand.STOP: NmtState.STOPPED,
    NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL,
}

_COMMANDS: dict[int, NmtCommand] = {int(c): c for c in NmtCommand}


def parse_nmt_command(data: bytes, node_id: int) -> NmtCommand | None:
    """The command a frame on 0x000 gives this node, or None (wrong length, other id, unknown).

    A CiA 301 NMT frame has exactly two bytes ``[cs, id]``; id 0 addresses every node.
    """
    if len(data) != 2:
        return None
    target = data[1]
    if target != 0 and target != node_id:
        return None
    return _COMMANDS.get(data[0])


def target_state(command: NmtCommand) -> NmtState | None:
    """The state a start/stop/pre-operational command leads to; None for the two resets."""
    return _STATE_AFTER.get(command)
