"""Fault injection: frame-level faults as outbound filters of a hub, and a record of all faults.

Frame-level faults (``FaultRule``: drop, delay, corrupt) act on the frames that in-process
nodes send through :meth:`FrameHub.send`, per sender or for every sender; frames read from
the bus are never filtered (a fault on the controller's frames is a fault of the
controller's bus, out of the emulation's reach). Node-level faults (silence heartbeat,
freeze TPDOs, force EMCY, power cycle, bus-off) are methods of ``EmulatedNode``; invoking
them through :meth:`FaultInjector.node_fault` runs them in the loop thread and records them
next to the frame faults, so a report has one time line of everything that was injected.

Determinism: every rule draws from its own ``random.Random`` per COB-ID, seeded from the
rule's ``seed`` (or else the injector's seed, in the order rules are added) and the COB-ID;
a rule draws only for frames it matches. Same seed, same rules, same frames: same faults —
whatever the order in which different nodes' frames of one step reach the hub (a lockstep
bench may send a heartbeat while it runs ahead or once the controller's answer is in,
depending on the machine's speed), because each COB-ID's frames come from one node in its
own order.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, Literal

import can

if TYPE_CHECKING:
    from .hub import FrameHub

__all__ = [
    "EMCY",
    "HB",
    "KINDS",
    "NMT",
    "OTHER",
    "RPDO",
    "SDO",
    "SYNC",
    "TIME",
    "TPDO",
    "FaultAction",
    "FaultHandle",
    "FaultInjector",
    "FaultRecord",
    "FaultRule",
    "frame_kind",
]

NMT, SYNC, TIME, EMCY, TPDO, RPDO, SDO, HB, OTHER = (
    "NMT",
    "SYNC",
    "TIME",
    "EMCY",
    "TPDO",
    "RPDO",
    "SDO",
    "HB",
    "OTHER",
)
KINDS = frozenset({NMT, SYNC, TIME, EMCY, TPDO, RPDO, SDO, HB, OTHER})

FaultAction = Literal["drop", "delay", "corrupt"]
ACTIONS = frozenset({"drop", "delay", "corrupt"})


def _build_kind_table() -> tuple[str, ...]:
    """Kind of every 11-bit COB-ID in the CiA 301 pre-defined connection set (SPEC §5)."""
    table = [OTHER] * 0x800
    table[0x000] = NMT
    table[0x080] = SYNC
    table[0x100] = TIME
    for node in range(1, 0x80):
        table[0x080 + node] = EMCY
        for base in (0x180, 0x280, 0x380, 0x480):
            table[base + node] = TPDO
        for base in (0x200, 0x300, 0x400, 0x500):
            table[base + node] = RPDO
        table[0x580 + node] = SDO
        table[0x600 + node] = SDO
        table[0x700 + node] = HB
    return tuple(table)


_KIND = _build_kind_table()


def frame_kind(cob_id: int, extended: bool = False) -> str:
    """Classify a COB-ID by the pre-defined connection set; 29-bit ids are ``OTHER``.

    A device that moved an object to a non-default COB-ID (e.g. 0x1005) is matched by
    COB-ID in a rule, not by kind.
    """
    if extended or not 0 <= cob_id < 0x800:
        return OTHER
    return _KIND[cob_id]


@dataclass(frozen=True)
class FaultRecord:
    """One injected fault: SYNC cycle (the hub's ``sync_count``), bench time, who, what."""

    cycle: int
    time_us: int
    node: str | None
    kind: str
    detail: str


@dataclass(frozen=True)
class FaultRule:
    """A frame-level fault.

    ``match``: COB-IDs (ints) and/or kinds (``"TPDO"``, ``"HB"`` …, see :data:`KINDS`); a
    frame matches when its COB-ID or its kind is listed; empty matches every frame.
    ``count``: fire on that many matching frames, then retire (``None``: no limit).
    ``probability``: fire on a matching frame with this probability (``None``: always).
    ``delay_us``: for ``"delay"``, bench time the frame is held back (others may overtake).
    ``bits`` / ``xor``: for ``"corrupt"``, flip that many random data bits, or XOR the data
    with ``xor``; frames without data bytes are left alone (and not counted).
    ``seed``: the rule's own random seed (default: drawn from the injector's seed).
    """

    action: FaultAction
    match: Iterable[int | str] = ()
    count: int | None = None
    probability: float | None = None
    delay_us: int = 0
    seed: int | None = None
    bits: int = 1
    xor: bytes | None = None
    cob_ids: frozenset[int] = field(init=False)
    kinds: frozenset[str] = field(init=False)

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"action must be one of {sorted(ACTIONS)}, not {self.action!r}")
        items = list(self.match)
        object.__setattr__(self, "match", tuple(items))
        bad = [i for i in items if isinstance(i, bool) or not isinstance(i, int | str)]
        if bad:
            raise ValueError(f"match holds COB-IDs (int) and kinds (str) only, not {bad!r}")
        ids = frozenset(i for i in items if isinstance(i, int))
        kinds = frozenset(i.upper() for i in items if isinstance(i, str))
        unknown = kinds - KINDS
        if unknown:
            raise ValueError(f"unknown frame kinds {sorted(unknown)}; known: {sorted(KINDS)}")
        object.__setattr__(self, "cob_ids", ids)
        object.__setattr__(self, "kinds", kinds)
        if self.count is not None and self.count < 1:
            raise ValueError("count must be ≥ 1 (or None for no limit)")
        if self.probability is not None and not 0.0 <= self.probability <= 1.0:
            raise ValueError("probability must be within [0, 1]")
        if self.action == "delay" and self.delay_us <= 0:
            raise ValueError("a delay rule needs delay_us > 0")
        if self.action == "corrupt" and self.xor is None and self.bits < 1:
            raise ValueError("a corrupt rule flips at least one bit")

    def matches(self, cob_id: int, kind: str) -> bool:
        """Whether a frame with this COB-ID and kind is one the rule is about."""
        if not self.cob_ids and not self.kinds:
            return True
        return cob_id in self.cob_ids or kind in self.kinds


class FaultHandle:
    """An added rule: what :meth:`FaultInjector.add` returns and ``remove`` takes."""

    __slots__ = ("_streams", "fired", "remaining", "rule", "seed", "sender")

    def __init__(self, rule: FaultRule, sender: str | None, seed: int) -> None:
        self.rule = rule
        self.sender = sender
        self.seed = seed
        self._streams: dict[int, random.Random] = {}
        self.remaining = rule.count
        self.fired = 0

    def rng(self, cob_id: int) -> random.Random:
        """The rule's random stream for one COB-ID (module docstring: determinism)."""
        stream = self._streams.get(cob_id)
        if stream is None:
            stream = self._streams[cob_id] = random.Random(f"{self.seed}:{cob_id}")
        return stream

    @property
    def exhausted(self) -> bool:
        """True once a counted rule has fired ``count`` times."""
        return self.remaining == 0

    def __repr__(self) -> str:
        return f"<FaultHandle {self.rule.action} sender={self.sender!r} fired={self.fired}>"


class FaultInjector:
    """Frame-level faults on one hub plus the fault record of that hub.

    ``add``/``remove``/``node_fault`` may be called from any thread: they run in the loop
    thread through ``loop.call``. ``records`` is the time line of every fault that fired.
    """

    def __init__(self, hub: FrameHub, rng_seed: int = 0) -> None:
        self.hub = hub
        self._clock = hub.loop.clock
        self._rng = random.Random(rng_seed)
        self._rules: tuple[FaultHandle, ...] = ()
        self._installed = False
        self.records: list[FaultRecord] = []

    # -- rules ---------------------------------------------------------------------------

    def add(self, rule: FaultRule, sender: str | None = None) -> FaultHandle:
        """Apply ``rule`` to frames sent by ``sender`` (``None``: by any in-process node)."""

        def do() -> FaultHandle:
            seed = rule.seed if rule.seed is not None else self._rng.getrandbits(64)
            handle = FaultHandle(rule, sender, seed)
            self._rules = (*self._rules, handle)
            if not self._installed:  # no filter at all while no rule: the send path stays lean
                self.hub.add_outbound_filter(self._filter)
                self._installed = True
            return handle

        return self.hub.loop.call(do)

    def remove(self, handle: FaultHandle) -> None:
        """Withdraw a rule (idempotent; exhausted rules are withdrawn automatically)."""
        self.hub.loop.call(lambda: self._drop_handle(handle))

    def clear(self) -> None:
        """Withdraw every rule (records stay)."""

        def do() -> None:
            self._rules = ()
            self._uninstall()

        self.hub.loop.call(do)

    @property
    def rules(self) -> tuple[FaultHandle, ...]:
        """The rules in force, in the order they apply."""
        return self._rules

    def _drop_handle(self, handle: FaultHandle) -> None:
        self._rules = tuple(h for h in self._rules if h is not handle)
        if not self._rules:
            self._uninstall()

    def _uninstall(self) -> None:
        if self._installed:
            self.hub.remove_outbound_filter(self._filter)
            self._installed = False

    # -- the outbound filter (loop thread) --------------------------------------------------

    def _filter(self, msg: can.Message, sender: str | None) -> can.Message | None:
        cob = msg.arbitration_id
        kind = frame_kind(cob, msg.is_extended_id)
        delay = 0
        for handle in self._rules:
            if handle.sender is not None and handle.sender != sender:
                continue
            rule = handle.rule
            if not rule.matches(cob, kind):
                continue
            if rule.action == "corrupt" and not msg.data:
                continue
            if rule.probability is not None and handle.rng(cob).random() >= rule.probability:
                continue
            handle.fired += 1
            if handle.remaining is not None:
                handle.remaining -= 1
                if handle.remaining == 0:
                    self._drop_handle(handle)
            described = _describe(kind, msg)
            if rule.action == "drop":
                self.record(sender, "drop", described)
                return None
            if rule.action == "delay":
                delay += rule.delay_us
                self.record(sender, "delay", f"{described} +{rule.delay_us} µs")
            else:
                msg = _corrupted(msg, rule, handle.rng(cob))
                self.record(sender, "corrupt", f"{described} -> [{msg.data.hex(' ')}]")
        if delay:
            held = _copy(msg, msg.data)
            self._clock.call_later(delay, partial(self.hub.send_unfiltered, held, sender))
            return None
        return msg

    # -- records and node-level faults ------------------------------------------------------

    def record(self, node: str | None, kind: str, detail: str = "") -> FaultRecord:
        """Append a fault to the time line (loop thread: reads bench time and SYNC count)."""
        rec = FaultRecord(self.hub.sync_count, self._clock.now_us, node, kind, detail)
        self.records.append(rec)
        return rec

    def node_fault(self, node: Any, name: str, **kwargs: Any) -> Any:
        """Invoke ``node.<name>(**kwargs)`` in the loop thread and record it.

        E.g. ``node_fault(drive, "silence_heartbeat", on=True)``; returns what the method
        returns. A failing invocation is recorded with the error, then re-raised.
        """
        method = getattr(node, name)  # fail here, in the caller, on a misspelt fault
        who = _node_name(node)
        detail = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())

        def do() -> Any:
            index = len(self.records)
            rec = self.record(who, name, detail)
            try:
                return method(**kwargs)
            except Exception as exc:
                failed = f"{detail} (failed: {exc!r})" if detail else f"(failed: {exc!r})"
                self.records[index] = FaultRecord(rec.cycle, rec.time_us, who, name, failed)
                raise

        return self.hub.loop.call(do)

    def close(self) -> None:
        """Detach from the hub (rules stop applying; records stay)."""
        self.clear()


def _node_name(node: Any) -> str:
    name = getattr(node, "name", None)
    if isinstance(name, str) and name:
        return name
    node_id = getattr(node, "node_id", None)
    return f"node {node_id}" if node_id is not None else repr(node)


def _describe(kind: str, msg: can.Message) -> str:
    width = 8 if msg.is_extended_id else 3
    return f"{kind} 0x{msg.arbitration_id:0{width}X} [{msg.data.hex(' ')}]"


def _copy(msg: can.Message, data: bytes | bytearray) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        channel=msg.channel,
        dlc=msg.dlc,
        data=bytearray(data),
        is_rx=msg.is_rx,
        check=False,
    )


def _corrupted(msg: can.Message, rule: FaultRule, rng: random.Random) -> can.Message:
    """A copy of ``msg`` with bits of its data flipped (the caller's frame is untouched)."""
    data = bytearray(msg.data)
    if rule.xor is not None:
        for i, b in enumerate(rule.xor[: len(data)]):
            data[i] ^= b
    else:
        nbits = len(data) * 8
        for bit in rng.sample(range(nbits), min(rule.bits, nbits)):
            data[bit >> 3] ^= 1 << (bit & 7)
    return _copy(msg, data)
