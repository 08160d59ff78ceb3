"""The CANopen master of the controller: boot and configure the host bus, then watch it.

Everything here learns about the devices from CAN frames only (DESIGN.md): identities,
periods and states are read by SDO or taken from heartbeat, EMCY and SYNC frames.
"""

from controller.master.boot import MASTER_NODE_ID, BootError, HeartbeatProducer, Master
from controller.master.watch import BusWatch, RebootEvent

__all__ = [
    "MASTER_NODE_ID",
    "BootError",
    "BusWatch",
    "HeartbeatProducer",
    "Master",
    "RebootEvent",
]
