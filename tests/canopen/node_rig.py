"""Test rigs for EmulatedNode: a canopen master on a virtual bus, or a manual-time hub.

``MasterRig``: the node runs in the emulation loop's real-time thread on one python-can
virtual bus instance; canopen's own ``Network``/``RemoteNode`` is the master on another
instance of the same (unique) channel. The hub's bus keeps bench timestamps, so frames the
master sees carry bench time. ``ManualRig``: no thread and no master; the test injects
frames with ``hub.receive`` and moves bench time with ``loop.advance_to``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import canopen
from manual_rig import ManualNodeRig, unique_channel, wait_for

from hil.canopen.loop import EmulationLoop
from hil.canopen.node import EmulatedNode

EDS = Path(__file__).resolve().parents[2] / "hil" / "canopen" / "data" / "generic_301.eds"
NODE_ID = 5
MARKER_ID = 0x7FF  # a frame nobody subscribes to: when the hub has seen it, all before is done



class _Recorder(can.Listener):
    """Frames the master side receives (with the hub's bench timestamps)."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)

    def snapshot(self) -> list[can.Message]:
        with self._lock:
            return list(self.frames)


class MasterRig:
    """Emulated node + canopen master, real-time loop (see the module docstring)."""

    def __init__(
        self,
        node_cls: type[EmulatedNode] = EmulatedNode,
        *,
        node_id: int = NODE_ID,
        store: Any = None,
        tag: str = "m",
    ) -> None:
        channel = unique_channel(tag)
        self.loop = EmulationLoop()
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.hub = self.loop.add_hub("bus", bus, own_bus=True)
        self.node = node_cls(EDS, node_id, self.hub, self.loop.clock, store)
        self.sent: list[can.Message] = []  # what the node sent (hub tap, loop thread)
        self.seen_marker = 0
        self.hub.add_tap(self._tap)
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05  # a quick teardown (the default waits up to 1 s)
        self.net.connect(interface="virtual", channel=channel)
        self.recorder = _Recorder()
        self.net.notifier.add_listener(self.recorder)
        self.remote = canopen.RemoteNode(node_id, str(EDS))
        self.net.add_node(self.remote)
        self.loop.start_realtime()

    def _tap(self, msg: can.Message, direction: str) -> None:
        if direction == "tx":
            self.sent.append(msg)
        elif msg.arbitration_id == MARKER_ID:
            self.seen_marker += 1

    # -- helpers --------------------------------------------------------------------------

    def boot(self) -> None:
        """Power the node on (a little later, so the master is already waiting)."""
        self.call(lambda: self.loop.clock.call_later(20_000, self.node.power_on))
        self.remote.nmt.wait_for_bootup(2)

    def call(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` in the loop thread."""
        return self.loop.call(fn)

    def barrier(self) -> None:
        """Return once the loop has handled every frame the master sent before."""
        want = self.seen_marker + 1
        self.net.send_message(MARKER_ID, b"")
        wait_for(lambda: self.seen_marker >= want, 2.0)

    def sent_on(self, cob_id: int, since: int = 0) -> list[can.Message]:
        """Frames the node sent on ``cob_id`` (from index ``since`` of ``sent``)."""
        return [m for m in self.sent[since:] if m.arbitration_id == cob_id]

    def now_us(self) -> int:
        """Bench time now."""
        return self.call(lambda: self.loop.clock.now_us)

    def close(self) -> None:
        """Stop everything; raise if node code raised in the loop thread."""
        try:
            self.net.disconnect()
        finally:
            self.loop.close()
        assert not self.loop.errors, [str(e) for e in self.loop.errors]


class ManualRig(ManualNodeRig):
    """Emulated node on a hub without reader thread; the test drives time and frames."""

    def __init__(
        self,
        node_cls: type[EmulatedNode] = EmulatedNode,
        *,
        node_id: int = NODE_ID,
        store: Any = None,
        tag: str = "x",
    ) -> None:
        super().__init__(lambda hub, clock: node_cls(EDS, node_id, hub, clock, store), tag=tag)


def wait_emcy(remote: canopen.RemoteNode, code: int, timeout: float = 2.0) -> Any:
    """The first EMCY with ``code`` in canopen's EMCY consumer log (waits for it).

    Polls the log rather than ``emcy.wait()``, which only sees EMCYs arriving after the
    call and so misses one the node sent while the test was still on its way there.
    """
    found: list[Any] = []

    def seen() -> bool:
        found[:] = [e for e in remote.emcy.log if e.code == code]
        return bool(found)

    wait_for(seen, timeout)
    return found[0]
