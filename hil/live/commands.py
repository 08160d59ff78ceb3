"""The fault-command language of a bench prompt: `parse_command(text) -> Command`.

Why a small language: while a controller runs against a bench, a person types faults at a
prompt (`drop TPDO1@maestro_a count 3`, `silence ft_tool`, `drive-fault 3`) and wants a
clear message when a command is wrong, never a traceback. `parse_command` turns one line
into a typed `Command` or raises `CommandError`; `apply_command` hands it to a
`FaultTarget`, the small interface a bench implements on top of its FaultInjector
(hil/canopen/faults.py), its nodes and their fault hooks.

The commands (verbs and keywords are case-insensitive):

    drop COB [count N] [prob P]       drop matching frames
    delay COB MS [count N] [prob P]   hold matching frames back MS ms
    corrupt COB [count N] [prob P]    flip a data bit of matching frames
    silence NODE                      stop the node's heartbeat
    freeze NODE                       freeze the node's TPDO data
    emcy NODE CODE [REG]              send EMCY CODE (error register REG, default 0x01)
    reboot NODE [MS]                  power-cycle the node (off for MS ms, default 0)
    busoff [NODE|all [MS]]            CAN bus-off for MS ms (default 1000); all nodes
    drive-fault JOINT [FAULT]         Elmo fault on a joint's drive (default over_current)
    ft-dropout SENSOR CYCLES          F/T sensor stops publishing for CYCLES SYNCs
    clear                             withdraw every fault
    help [VERB]                       this text
    quit                              leave the prompt

COB: a COB-ID in hex (0x181), or a frame kind of hil/canopen/faults.py (NMT, SYNC, TIME,
EMCY, TPDO, RPDO, SDO, HB or HEARTBEAT, OTHER), or a numbered PDO (TPDO1…TPDO4,
RPDO1…RPDO4: that PDO of every node); `KIND@NODE` narrows a node kind to one node
(TPDO1@maestro_a, HB@20, EMCY@11, SDO@1). NODE: a topology node name or a node id
(1..127). JOINT: a joint number or the name of a joint's node. SENSOR: an F/T node name,
its mount (tool) or id. FAULT: a name of drives.elmo.FAULTS or its EMCY code (0x8311).

Frame faults act on frames the emulated nodes send, never on the controller's.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Protocol, cast

from hil.canopen.faults import KINDS as FRAME_KINDS
from hil.canopen.faults import FaultAction, FaultRule
from hil.topology import NodeSpec, Topology

__all__ = [
    "DEFAULT_BUSOFF_MS",
    "DEFAULT_DRIVE_FAULT",
    "DEFAULT_EMCY_REGISTER",
    "DRIVE_FAULTS",
    "VERBS",
    "CobSpec",
    "Command",
    "CommandError",
    "FaultTarget",
    "NodeRef",
    "apply_command",
    "help_text",
    "parse_command",
]

DEFAULT_BUSOFF_MS = 1000
DEFAULT_EMCY_REGISTER = 0x01  # generic error
DEFAULT_DRIVE_FAULT = "over_current"
ALL_NODES = "all"  # busoff all MS

#: Faults `ElmoDrive.inject_fault` knows, with their EMCY codes (drives/elmo.py FAULTS,
#: SPEC §5). Kept as data here so the prompt does not load the drive model to parse a line;
#: tests/live checks it against drives.elmo.FAULTS.
DRIVE_FAULTS: dict[str, int] = {
    "over_current": 0x8311,
    "short_circuit": 0x2340,
    "under_voltage": 0x3120,
    "over_voltage": 0x3310,
    "feedback_loss": 0x7300,
}

_HELP: dict[str, tuple[str, str]] = {
    "drop": ("drop COB [count N] [prob P]", "drop matching frames (N times, probability P)"),
    "delay": ("delay COB MS [count N] [prob P]", "hold matching frames back MS ms"),
    "corrupt": ("corrupt COB [count N] [prob P]", "flip one data bit of matching frames"),
    "silence": ("silence NODE", "stop the node's heartbeat (everything else goes on)"),
    "freeze": ("freeze NODE", "freeze the node's TPDO data (a hung application)"),
    "emcy": ("emcy NODE CODE [REG]", "send EMCY CODE, error register REG (default 0x01)"),
    "reboot": ("reboot NODE [MS]", "power-cycle the node, off for MS ms (default 0)"),
    "busoff": ("busoff [NODE|all [MS]]",
               f"CAN bus-off for MS ms (default {DEFAULT_BUSOFF_MS}); no NODE or 'all': "
               "every node"),
    "drive-fault": ("drive-fault JOINT [FAULT]",
                    f"fault on the joint's drive: {', '.join(DRIVE_FAULTS)} or its EMCY code "
                    f"(default {DEFAULT_DRIVE_FAULT})"),
    "ft-dropout": ("ft-dropout SENSOR CYCLES", "the F/T sensor stops publishing for CYCLES "
                   "SYNCs (stale samples, same counter)"),
    "clear": ("clear", "withdraw every fault: frame rules, silence, freeze, dropouts"),
    "help": ("help [VERB]", "this text, or one command's"),
    "quit": ("quit", "leave the prompt"),
}
VERBS: tuple[str, ...] = tuple(_HELP)
_ALIASES = {"exit": "quit", "q": "quit", "?": "help", "bus-off": "busoff",
            "drivefault": "drive-fault", "ftdropout": "ft-dropout"}

# COB kinds: text → (frame kind of faults.py, or PDO base COB-IDs for a numbered kind)
_KIND_ALIASES = {"HEARTBEAT": "HB"}
_PDO_BASES: dict[str, tuple[int, ...]] = {
    **{f"TPDO{n}": (0x180 + 0x100 * (n - 1),) for n in range(1, 5)},
    **{f"RPDO{n}": (0x200 + 0x100 * (n - 1),) for n in range(1, 5)},
}
#: Kinds that `@NODE` narrows, with the COB-ID bases of that node's frames of the kind.
_NODE_BASES: dict[str, tuple[int, ...]] = {
    **_PDO_BASES,
    "TPDO": (0x180, 0x280, 0x380, 0x480),
    "RPDO": (0x200, 0x300, 0x400, 0x500),
    "EMCY": (0x080,),
    "HB": (0x700,),
    "SDO": (0x580, 0x600),
}


class CommandError(ValueError):
    """A line that is not a command; the message says what was expected."""


class FaultTarget(Protocol):
    """What a bench provides for `apply_command` (it owns the injector and the nodes).

    `node_fault` invokes the named EmulatedNode fault hook (silence_heartbeat,
    freeze_tpdos, force_emcy, power_cycle, bus_off) with the keyword arguments; `node` None
    means every emulated node of the bus. `clear` withdraws frame rules and undoes the
    node faults that can be undone.
    """

    def frame_fault(self, rule: FaultRule) -> object: ...

    def node_fault(self, node: NodeRef | None, name: str, **kwargs: Any) -> object: ...

    def drive_fault(self, joint: int, fault: str) -> object: ...

    def ft_dropout(self, sensor: NodeRef, cycles: int) -> object: ...

    def clear(self) -> object: ...


@dataclass(frozen=True)
class NodeRef:
    """A node as the user named it: a name, an id, or both (resolved with a topology)."""

    name: str | None = None
    node_id: int | None = None

    def text(self) -> str:
        return self.name if self.name is not None else str(self.node_id)


@dataclass(frozen=True)
class CobSpec:
    """Which frames a frame fault matches: COB-IDs and/or frame kinds (FaultRule.match)."""

    text: str
    cob_ids: frozenset[int] = frozenset()
    kinds: frozenset[str] = frozenset()

    @property
    def match(self) -> tuple[int | str, ...]:
        return (*sorted(self.cob_ids), *sorted(self.kinds))


@dataclass(frozen=True)
class Command:
    """One parsed command: the verb and its typed arguments (None: not given)."""

    verb: str
    cob: CobSpec | None = None
    node: NodeRef | None = None
    count: int | None = None
    probability: float | None = None
    delay_ms: float | None = None
    code: int | None = None
    register: int | None = None
    duration_ms: int | None = None
    joint: int | None = None
    fault: str | None = None
    cycles: int | None = None
    topic: str | None = None

    @property
    def is_quit(self) -> bool:
        return self.verb == "quit"

    def text(self) -> str:
        """The canonical spelling; `parse_command(c.text())` gives `c` back."""
        parts = [self.verb]
        if self.cob is not None:
            parts.append(self.cob.text)
        if self.verb == "delay" and self.delay_ms is not None:
            parts.append(_number_text(self.delay_ms))
        if self.verb == "drive-fault":
            parts.append(str(self.joint))
            if self.fault is not None:
                parts.append(self.fault)
        if self.node is not None:
            parts.append(self.node.text())
        elif self.verb == "busoff" and self.duration_ms is not None:
            parts.append(ALL_NODES)
        if self.code is not None:
            parts.append(f"0x{self.code:04X}")
        if self.register is not None:
            parts.append(f"0x{self.register:02X}")
        if self.duration_ms is not None:
            parts.append(str(self.duration_ms))
        if self.cycles is not None:
            parts.append(str(self.cycles))
        if self.count is not None:
            parts += ["count", str(self.count)]
        if self.probability is not None:
            parts += ["prob", _number_text(self.probability)]
        if self.topic is not None:
            parts.append(self.topic)
        return " ".join(parts)


def _number_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


# ============================================================================ parsing


def parse_command(text: str, topology: Topology | None = None) -> Command:
    """One prompt line → `Command`; `CommandError` says what is wrong.

    With `topology`, node names and ids are checked and resolved (NodeRef with both),
    joints and sensors found by name or mount; without it names are kept as typed.
    """
    if not isinstance(text, str):
        raise CommandError(f"expected a line of text, got {type(text).__name__}")
    tokens = text.split()
    if not tokens:
        raise CommandError("empty command; type 'help' for the list")
    word = tokens[0].lower()
    verb = _ALIASES.get(word, word)
    if verb not in _HELP:
        close = difflib.get_close_matches(verb, VERBS, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise CommandError(f"unknown command {tokens[0]!r}{hint}; commands: {', '.join(VERBS)}")
    return _Parser(verb, tokens[1:], topology).parse()


class _Parser:
    """Arguments of one verb; `usage` goes into every message."""

    def __init__(self, verb: str, args: list[str], topology: Topology | None) -> None:
        self.verb = verb
        self.args = args
        self.topology = topology
        self.usage = _HELP[verb][0]

    def fail(self, message: str) -> CommandError:
        return CommandError(f"{self.verb}: {message} (usage: {self.usage})")

    def parse(self) -> Command:
        verb = self.verb
        if verb in ("drop", "delay", "corrupt"):
            return self.frame_fault()
        if verb in ("silence", "freeze"):
            node, = self.positional(1, 1)
            return Command(verb, node=self.node(node))
        if verb == "emcy":
            node, code, *reg = self.positional(2, 3)
            register = self.integer(reg[0], "REG", 0, 0xFF) if reg else None
            return Command(verb, node=self.node(node), code=self.integer(code, "CODE", 0, 0xFFFF),
                           register=register)
        if verb == "reboot":
            node, *ms = self.positional(1, 2)
            duration = self.integer(ms[0], "MS", 0, 3_600_000) if ms else None
            return Command(verb, node=self.node(node), duration_ms=duration)
        if verb == "busoff":
            return self.busoff()
        if verb == "drive-fault":
            joint, *fault = self.positional(1, 2)
            return Command(verb, joint=self.joint(joint),
                           fault=self.drive_fault(fault[0]) if fault else None)
        if verb == "ft-dropout":
            sensor, cycles = self.positional(2, 2)
            return Command(verb, node=self.sensor(sensor),
                           cycles=self.integer(cycles, "CYCLES", 1, 1_000_000))
        if verb == "help":
            topic, = self.positional(0, 1) or [None]
            if topic is None:
                return Command(verb)
            key = _ALIASES.get(topic.lower(), topic.lower())
            if key not in _HELP:
                raise self.fail(f"no command {topic!r}; commands: {', '.join(VERBS)}")
            return Command(verb, topic=key)
        self.positional(0, 0)  # clear, quit
        return Command(verb)

    # -- shapes ---------------------------------------------------------------------------

    def positional(self, low: int, high: int) -> list[str]:
        n = len(self.args)
        if n < low:
            raise self.fail(f"expected {low} argument{'s' if low != 1 else ''}, got {n}")
        if n > high:
            extra = " ".join(self.args[high:])
            raise self.fail(f"unexpected {extra!r}" if high else "takes no arguments")
        return list(self.args)

    def frame_fault(self) -> Command:
        args = self.args
        need = 2 if self.verb == "delay" else 1
        if len(args) < need:
            raise self.fail("expected COB" + (" and MS" if need == 2 else ""))
        cob = self.cob(args[0])
        delay = self.number(args[1], "MS", 0.0, 60_000.0, open_low=True) if need == 2 else None
        count: int | None = None
        probability: float | None = None
        rest = args[need:]
        i = 0
        while i < len(rest):
            key = rest[i].lower()
            if key not in ("count", "prob"):
                raise self.fail(f"unexpected {rest[i]!r}; expected 'count N' or 'prob P'")
            if i + 1 >= len(rest):
                raise self.fail(f"'{key}' needs a value")
            value = rest[i + 1]
            if key == "count":
                if count is not None:
                    raise self.fail("'count' given twice")
                count = self.integer(value, "count", 1, 1_000_000_000, hex_ok=False)
            else:
                if probability is not None:
                    raise self.fail("'prob' given twice")
                probability = self.number(value, "prob", 0.0, 1.0)
            i += 2
        return Command(self.verb, cob=cob, count=count, probability=probability, delay_ms=delay)

    def busoff(self) -> Command:
        args = self.positional(0, 2)
        node: NodeRef | None = None
        duration: int | None = None
        if args and args[0].lower() != ALL_NODES:
            node = self.node(args[0])
        if len(args) == 2:
            duration = self.integer(args[1], "MS", 1, 3_600_000, hex_ok=False)
        return Command("busoff", node=node, duration_ms=duration)

    # -- values ---------------------------------------------------------------------------

    def integer(self, token: str, what: str, low: int, high: int, *, hex_ok: bool = True) -> int:
        try:
            if token[:2].lower() == "0x" and hex_ok:
                value = int(token[2:], 16)
            elif token.isascii() and token.isdigit():
                value = int(token)
            else:
                raise ValueError(token)
        except ValueError:
            kind = "an integer (decimal or 0x hex)" if hex_ok else "a decimal integer"
            raise self.fail(f"{what}: expected {kind}, got {token!r}") from None
        if not low <= value <= high:
            raise self.fail(f"{what}: expected {low}..{high}, got {value}")
        return value

    def number(self, token: str, what: str, low: float, high: float, *,
               open_low: bool = False) -> float:
        try:
            if not token.isascii():
                raise ValueError(token)
            value = float(token)
        except ValueError:
            raise self.fail(f"{what}: expected a number, got {token!r}") from None
        if not math.isfinite(value) or value > high or value < low or (open_low and value <= low):
            bound = f"> {low:g} and ≤ {high:g}" if open_low else f"{low:g}..{high:g}"
            raise self.fail(f"{what}: expected {bound}, got {token!r}")
        return value

    def cob(self, token: str) -> CobSpec:
        if token[:2].lower() == "0x":
            value = self.integer(token, "COB", 0, 0x7FF)
            return CobSpec(f"0x{value:03X}", cob_ids=frozenset({value}))
        kind_text, at, node_text = token.partition("@")
        kind = kind_text.upper()
        kind = _KIND_ALIASES.get(kind, kind)
        if kind not in FRAME_KINDS and kind not in _PDO_BASES:
            if _is_decimal(token):
                raise self.fail(f"COB {token!r}: write COB-IDs in hex, e.g. 0x{token}")
            kinds = ", ".join([*sorted(FRAME_KINDS), "HEARTBEAT", *_PDO_BASES])
            raise self.fail(f"COB {token!r}: expected a hex COB-ID (0x181) or a kind: {kinds}")
        if not at:
            if kind in _PDO_BASES:
                base = _PDO_BASES[kind][0]
                return CobSpec(kind, cob_ids=frozenset(range(base + 1, base + 0x80)))
            return CobSpec(kind, kinds=frozenset({kind}))
        if kind not in _NODE_BASES:
            raise self.fail(f"COB {token!r}: {kind} frames belong to no node; "
                            f"'@NODE' works with {', '.join(_NODE_BASES)}")
        node = self.node(node_text)
        if node.node_id is None:
            raise self.fail(f"COB {token!r}: node {node_text!r} has no known id without a "
                            f"topology; write {kind}@ID")
        ids = frozenset(base + node.node_id for base in _NODE_BASES[kind])
        return CobSpec(f"{kind}@{node.text()}", cob_ids=ids)

    def node(self, token: str) -> NodeRef:
        if not token:
            raise self.fail("expected a NODE (a name or an id 1..127)")
        if _is_decimal(token) or token[:2].lower() == "0x":
            node_id = self.integer(token, "NODE", 1, 127)
            if self.topology is None:
                return NodeRef(None, node_id)
            found = [n for n in self.topology.nodes if n.node_id == node_id]
            if not found:
                raise self.fail(f"no node {node_id} in topology {self.topology.name!r}")
            if len(found) > 1:
                names = ", ".join(f"{n.name} on {n.bus}" for n in found)
                raise self.fail(f"node id {node_id} is on several buses ({names}); use its name")
            return NodeRef(found[0].name, node_id)
        if not _is_name(token):
            raise self.fail(f"NODE {token!r}: expected a node name or an id 1..127")
        if self.topology is None:
            return NodeRef(token, None)
        spec = self.find_node(token)
        return NodeRef(spec.name, spec.node_id)

    def find_node(self, token: str) -> NodeSpec:
        assert self.topology is not None
        for spec in self.topology.nodes:
            if spec.name == token:
                return spec
        folded = [s for s in self.topology.nodes if s.name.lower() == token.lower()]
        if len(folded) == 1:
            return folded[0]
        names = [n.name for n in self.topology.nodes]
        close = difflib.get_close_matches(token, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise self.fail(f"no node {token!r} in topology {self.topology.name!r}{hint}; "
                        f"nodes: {', '.join(names)}")

    def joint(self, token: str) -> int:
        if _is_decimal(token):
            value = self.integer(token, "JOINT", 1, 64, hex_ok=False)
            if self.topology is not None:
                joints = [n.joint for n in self.topology.joints]
                if value not in joints:
                    raise self.fail(f"JOINT {value}: topology {self.topology.name!r} has joints "
                                    f"1..{max(joints) if joints else 0}")
            return value
        if self.topology is None or not _is_name(token):
            raise self.fail(f"JOINT {token!r}: expected a joint number (a joint's node name "
                            "needs a topology)")
        spec = self.find_node(token)
        if spec.joint is None:
            raise self.fail(f"JOINT {token!r}: node {spec.name!r} moves no joint")
        return spec.joint

    def drive_fault(self, token: str) -> str:
        name = token.lower().replace("-", "_")
        if name in DRIVE_FAULTS:
            return name
        if name[:2] == "0x":
            code = self.integer(token, "FAULT", 0, 0xFFFF)
            for fault, fault_code in DRIVE_FAULTS.items():
                if fault_code == code:
                    return fault
            raise self.fail(f"FAULT 0x{code:04X}: no injectable drive fault has that EMCY code")
        raise self.fail(f"FAULT {token!r}: expected one of {', '.join(DRIVE_FAULTS)} or its "
                        "EMCY code")

    def sensor(self, token: str) -> NodeRef:
        if self.topology is None:
            return self.node(token)
        mounts = self.topology.mounts
        spec = mounts.get(token)
        if spec is None:
            ref = self.node(token)
            spec = self.topology.node(ref.name) if ref.name is not None else None
        if spec is None or spec.kind != "ft-sensor":
            sensors = [n.name for n in self.topology.nodes if n.kind == "ft-sensor"]
            raise self.fail(f"SENSOR {token!r}: expected an F/T sensor: "
                            f"{', '.join(sensors) or 'none in this topology'} "
                            f"(or its mount: {', '.join(mounts) or 'none'})")
        return NodeRef(spec.name, spec.node_id)


def _is_decimal(token: str) -> bool:
    return token.isascii() and token.isdigit()


def _is_name(token: str) -> bool:
    """A node name: letters, digits, '_', '-', '.'; not starting with a digit."""
    return (token.isascii() and token[:1].isalpha()
            and all(c.isalnum() or c in "_-." for c in token))


# ============================================================================ applying


def apply_command(command: Command, target: FaultTarget) -> str:
    """Carry out `command` on `target`; returns a one-line account for the prompt.

    `help` returns the help text and `quit` does nothing (the prompt checks `is_quit`).
    A fault the target refuses (a ValueError) becomes a CommandError.
    """
    verb = command.verb
    try:
        if verb in ("drop", "delay", "corrupt"):
            assert command.cob is not None
            delay_us = round((command.delay_ms or 0.0) * 1000) if verb == "delay" else 0
            rule = FaultRule(cast(FaultAction, verb), match=command.cob.match,
                             count=command.count, probability=command.probability,
                             delay_us=delay_us)
            target.frame_fault(rule)
            extra = []
            if verb == "delay":
                extra.append(f"by {_number_text(command.delay_ms or 0.0)} ms")
            if command.count is not None:
                extra.append(f"{command.count} times")
            if command.probability is not None:
                extra.append(f"with probability {command.probability:g}")
            return " ".join([f"{verb} {command.cob.text} frames", *extra])
        if verb in ("silence", "freeze", "emcy", "reboot"):
            node = command.node
            assert node is not None
            if verb == "silence":
                target.node_fault(node, "silence_heartbeat", on=True)
                return f"{node.text()}: heartbeat silenced"
            if verb == "freeze":
                target.node_fault(node, "freeze_tpdos", on=True)
                return f"{node.text()}: TPDOs frozen"
            if verb == "emcy":
                register = (DEFAULT_EMCY_REGISTER if command.register is None
                            else command.register)
                target.node_fault(node, "force_emcy", code=command.code,
                                  register_bits=register)
                return f"{node.text()}: EMCY 0x{command.code or 0:04X} sent"
            off_ms = command.duration_ms or 0
            target.node_fault(node, "power_cycle", off_us=off_ms * 1000)
            return f"{node.text()}: power-cycled (off {off_ms} ms)"
        if verb == "busoff":
            ms = DEFAULT_BUSOFF_MS if command.duration_ms is None else command.duration_ms
            target.node_fault(command.node, "bus_off", duration_us=ms * 1000)
            who = "every node" if command.node is None else command.node.text()
            return f"{who}: bus-off for {ms} ms"
        if verb == "drive-fault":
            fault = command.fault or DEFAULT_DRIVE_FAULT
            assert command.joint is not None
            target.drive_fault(command.joint, fault)
            return f"joint {command.joint}: drive fault {fault} (EMCY 0x{DRIVE_FAULTS[fault]:04X})"
        if verb == "ft-dropout":
            assert command.node is not None and command.cycles is not None
            target.ft_dropout(command.node, command.cycles)
            return f"{command.node.text()}: dropout for {command.cycles} SYNC cycles"
        if verb == "clear":
            target.clear()
            return "every fault withdrawn"
        if verb == "help":
            return help_text(command.topic)
        return ""  # quit
    except ValueError as exc:
        if isinstance(exc, CommandError):
            raise
        raise CommandError(f"{verb}: {exc}") from exc


def help_text(topic: str | None = None) -> str:
    """The command list, or one command's usage and meaning."""
    if topic is not None:
        key = _ALIASES.get(topic.lower(), topic.lower())
        if key not in _HELP:
            raise CommandError(f"help: no command {topic!r}; commands: {', '.join(VERBS)}")
        usage, meaning = _HELP[key]
        return f"{usage}\n    {meaning}"
    width = max(len(usage) for usage, _ in _HELP.values())
    lines = [f"  {usage:<{width}}  {meaning}" for usage, meaning in _HELP.values()]
    return "\n".join([
        "commands:", *lines, "",
        "COB: hex COB-ID (0x181), a kind (NMT SYNC TIME EMCY TPDO RPDO SDO HB OTHER), "
        "TPDO1..4 / RPDO1..4,",
        "     or KIND@NODE for one node's frames (TPDO1@maestro_a, HB@20).",
        "NODE: a node name or id.  Frame faults act on the emulated nodes' frames only.",
    ])
