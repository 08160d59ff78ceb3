"""Peer process for the bridge tests: `python bridge_peer.py URL N`.

Opens the bridge as python-can's `remote` interface, says "ready", sends N frames of its
own (0x182, sequence number in the data) and echoes the first N frames it receives on
0x201 back as 0x181 with the same data. Exits 0 when done, 1 on a time-out.
"""

from __future__ import annotations

import sys
import time

import can


def main() -> int:
    url, count = sys.argv[1], int(sys.argv[2])
    bus = can.Bus(interface="remote", channel=url, ignore_config=True)
    try:
        print("ready", flush=True)
        for seq in range(count):
            bus.send(can.Message(arbitration_id=0x182, data=seq.to_bytes(4, "little"),
                                 is_extended_id=False))
        echoed = 0
        deadline = time.monotonic() + 60
        while echoed < count:
            if time.monotonic() > deadline:
                print(f"timeout after {echoed} echoes", flush=True)
                return 1
            msg = bus.recv(1.0)
            if msg is None or msg.arbitration_id != 0x201:
                continue
            bus.send(can.Message(arbitration_id=0x181, data=bytes(msg.data),
                                 is_extended_id=False))
            echoed += 1
        print(f"echoed {echoed}", flush=True)
        return 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
