"""The bench prompt's fault-command language: parse, round-trip, apply to a fake target."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.faults import FaultRule
from hil.live.commands import (
    DRIVE_FAULTS,
    VERBS,
    CobSpec,
    Command,
    CommandError,
    NodeRef,
    apply_command,
    help_text,
    parse_command,
)
from hil.topology import load_topology

TOPOLOGY = load_topology()


# -- parsing -----------------------------------------------------------------------------------


def test_examples_without_topology() -> None:
    assert parse_command("drop 0x181 count 3 prob 0.25") == Command(
        "drop", cob=CobSpec("0x181", cob_ids=frozenset({0x181})), count=3, probability=0.25)
    delay = parse_command("DELAY heartbeat 2.5")
    assert (delay.verb, delay.cob and delay.cob.kinds, delay.delay_ms) == (
        "delay", frozenset({"HB"}), 2.5)
    corrupt = parse_command("corrupt TPDO1")
    assert corrupt.cob is not None and corrupt.cob.cob_ids == frozenset(range(0x181, 0x200))
    assert parse_command("drop SDO@5").cob == CobSpec(
        "SDO@5", cob_ids=frozenset({0x585, 0x605}))
    assert parse_command("silence 20") == Command("silence", node=NodeRef(None, 20))
    assert parse_command("freeze ft_tool") == Command("freeze", node=NodeRef("ft_tool", None))
    assert parse_command("emcy 11 0x8611 0x20") == Command(
        "emcy", node=NodeRef(None, 11), code=0x8611, register=0x20)
    assert parse_command("reboot 1 250").duration_ms == 250
    assert parse_command("busoff") == Command("busoff")
    assert parse_command("busoff all 200") == Command("busoff", duration_ms=200)
    assert parse_command("drive-fault 3 short-circuit") == Command(
        "drive-fault", joint=3, fault="short_circuit")
    assert parse_command("drive-fault 3 0x7300").fault == "feedback_loss"
    assert parse_command("ft-dropout 21 5") == Command(
        "ft-dropout", node=NodeRef(None, 21), cycles=5)
    assert parse_command("help drop") == Command("help", topic="drop")
    assert parse_command("exit").is_quit
    assert parse_command("  clear  ") == Command("clear")


def test_examples_with_topology() -> None:
    assert parse_command("drop TPDO1@maestro_a", TOPOLOGY).cob == CobSpec(
        "TPDO1@maestro_a", cob_ids=frozenset({0x181}))
    assert parse_command("silence 20", TOPOLOGY).node == NodeRef("ft_tool", 20)
    assert parse_command("drive-fault joint6", TOPOLOGY).joint == 6
    assert parse_command("ft-dropout tool 3", TOPOLOGY).node == NodeRef("ft_tool", 20)
    assert parse_command("reboot MAESTRO_B", TOPOLOGY).node == NodeRef("maestro_b", 2)


@pytest.mark.parametrize(("line", "message"), [
    ("", "empty command"),
    ("dorp 0x181", "did you mean 'drop'"),
    ("drop", "expected COB"),
    ("drop 181", "write COB-IDs in hex"),
    ("drop 0x800", "COB: expected 0..2047"),
    ("drop TPDO9", "expected a hex COB-ID"),
    ("drop SYNC@1", "belong to no node"),
    ("drop TPDO1@maestro_a", "write TPDO1@ID"),
    ("drop 0x181 count 0", "count: expected 1.."),
    ("drop 0x181 count", "'count' needs a value"),
    ("drop 0x181 prob 1.5", "prob: expected 0..1"),
    ("drop 0x181 prob nan", "prob"),
    ("drop 0x181 count 1 count 2", "given twice"),
    ("drop 0x181 twice", "expected 'count N' or 'prob P'"),
    ("delay SYNC", "expected COB and MS"),
    ("delay SYNC 0", "MS: expected > 0"),
    ("delay SYNC inf", "MS"),
    ("silence", "expected 1 argument"),
    ("silence 128", "NODE: expected 1..127"),
    ("silence a b", "unexpected 'b'"),
    ("emcy 11 0x10000", "CODE"),
    ("drive-fault joint3", "needs a topology"),
    ("drive-fault 3 melted", "expected one of over_current"),
    ("drive-fault 3 0x1234", "no injectable drive fault"),
    ("ft-dropout tool 0", "CYCLES: expected 1.."),
    ("clear now", "takes no arguments"),
    ("help frobnicate", "no command 'frobnicate'"),
])
def test_errors_say_what_was_expected(line: str, message: str) -> None:
    with pytest.raises(CommandError, match=None) as info:
        parse_command(line)
    assert message in str(info.value)


@pytest.mark.parametrize(("line", "message"), [
    ("silence nobody", "no node 'nobody'"),
    ("silence maestro_c", "did you mean 'maestro_"),
    ("silence 99", "no node 99"),
    ("drive-fault 8", "has joints 1..7"),
    ("drive-fault ft_tool", "moves no joint"),
    ("ft-dropout joint1 3", "expected an F/T sensor"),
])
def test_topology_errors(line: str, message: str) -> None:
    with pytest.raises(CommandError) as info:
        parse_command(line, TOPOLOGY)
    assert message in str(info.value)


def test_drive_faults_are_those_of_the_elmo_model() -> None:
    from drives.elmo import FAULTS

    assert {name: fault.code for name, fault in FAULTS.items()} == DRIVE_FAULTS


# -- properties --------------------------------------------------------------------------------

_WORDS = [*VERBS, "exit", "count", "prob", "all", "0x181", "0x7FF", "0x", "TPDO1", "tpdo4@20",
          "HB@maestro_a", "SYNC", "heartbeat", "maestro_a", "ft_tool", "tool", "joint3", "20",
          "0", "128", "-1", "1.5", "0.5", "nan", "inf", "1e9", "over_current", "0x8311", "@",
          "١", "²", "0x1_0", "1_0"]


@given(st.text(max_size=60))
def test_random_text_gives_a_command_or_a_command_error(text: str) -> None:
    for topology in (None, TOPOLOGY):
        try:
            command = parse_command(text, topology)
        except CommandError:
            continue
        assert parse_command(command.text(), topology) == command


@given(st.lists(st.one_of(st.sampled_from(_WORDS), st.text(max_size=6)), max_size=6))
def test_random_words_give_a_command_or_a_command_error(words: list[str]) -> None:
    text = " ".join(words)
    for topology in (None, TOPOLOGY):
        try:
            command = parse_command(text, topology)
        except CommandError:
            continue
        assert parse_command(command.text(), topology) == command
        apply_command(command, FakeTarget())  # every parsed command can be carried out


_cob = st.one_of(
    st.integers(0, 0x7FF).map(hex),
    st.sampled_from(["NMT", "sync", "time", "EMCY", "tpdo", "RPDO", "SDO", "hb", "HEARTBEAT",
                     "other", "TPDO1", "tpdo2", "TPDO3", "TPDO4", "RPDO1", "RPDO4"]),
    st.builds(lambda kind, node: f"{kind}@{node}",
              st.sampled_from(["TPDO1", "RPDO3", "TPDO", "EMCY", "HB", "SDO"]),
              st.integers(1, 127)),
)
_node = st.one_of(st.integers(1, 127).map(str),
                  st.sampled_from(["maestro_a", "ft_tool", "joint7", "x", "node-3", "a.b"]))
_number = st.floats(min_value=0.001, max_value=60_000, allow_nan=False).map(repr)
_options = st.tuples(
    st.one_of(st.none(), st.integers(1, 10**6)),
    st.one_of(st.none(), st.floats(0, 1).map(repr)),
).map(lambda o: (["count", str(o[0])] if o[0] is not None else [])
      + (["prob", o[1]] if o[1] is not None else []))
_valid = st.one_of(
    st.builds(lambda v, c, o: " ".join([v, c, *o]), st.sampled_from(["drop", "corrupt"]), _cob,
              _options),
    st.builds(lambda c, ms, o: " ".join(["delay", c, ms, *o]), _cob, _number, _options),
    st.builds(lambda v, n: f"{v} {n}", st.sampled_from(["silence", "freeze"]), _node),
    st.builds(lambda n, c: f"emcy {n} {c:#x}", _node, st.integers(0, 0xFFFF)),
    st.builds(lambda n, ms: f"reboot {n} {ms}", _node, st.integers(0, 10_000)),
    st.builds(lambda ms: f"busoff all {ms}", st.integers(1, 10_000)),
    st.builds(lambda j, f: f"drive-fault {j} {f}", st.integers(1, 64),
              st.sampled_from(list(DRIVE_FAULTS))),
    st.builds(lambda n, c: f"ft-dropout {n} {c}", _node, st.integers(1, 1000)),
    st.sampled_from(["clear", "quit", "help", "help emcy", "busoff"]),
)


@given(_valid)
def test_valid_commands_round_trip_through_their_canonical_text(line: str) -> None:
    command = parse_command(line)
    text = command.text()
    assert parse_command(text) == command
    assert parse_command(text).text() == text


# -- applying ----------------------------------------------------------------------------------


class FakeTarget:
    """Records what a bench would be asked to do."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []

    def frame_fault(self, rule: FaultRule) -> None:
        self.calls.append(("frame_fault", rule))

    def node_fault(self, node: NodeRef | None, name: str, **kwargs: Any) -> None:
        self.calls.append(("node_fault", node, name, kwargs))

    def drive_fault(self, joint: int, fault: str) -> None:
        self.calls.append(("drive_fault", joint, fault))

    def ft_dropout(self, sensor: NodeRef, cycles: int) -> None:
        self.calls.append(("ft_dropout", sensor, cycles))

    def clear(self) -> None:
        self.calls.append(("clear",))


def _apply(line: str) -> tuple[str, list[tuple[Any, ...]]]:
    target = FakeTarget()
    message = apply_command(parse_command(line, TOPOLOGY), target)
    return message, target.calls


def test_frame_faults_become_fault_rules() -> None:
    message, calls = _apply("drop TPDO1@maestro_a count 3 prob 0.5")
    (_, rule), = calls
    assert (rule.action, rule.cob_ids, rule.kinds, rule.count, rule.probability) == (
        "drop", frozenset({0x181}), frozenset(), 3, 0.5)
    assert "TPDO1@maestro_a" in message and "3 times" in message
    (_, rule), = _apply("delay HB 2.5")[1]
    assert (rule.action, rule.kinds, rule.delay_us) == ("delay", frozenset({"HB"}), 2500)
    (_, rule), = _apply("corrupt 0x080")[1]
    assert (rule.action, rule.cob_ids, rule.count) == ("corrupt", frozenset({0x080}), None)


@pytest.mark.parametrize(("line", "call"), [
    ("silence ft_tool", ("node_fault", NodeRef("ft_tool", 20), "silence_heartbeat",
                         {"on": True})),
    ("freeze 1", ("node_fault", NodeRef("maestro_a", 1), "freeze_tpdos", {"on": True})),
    ("emcy joint1 0x8611", ("node_fault", NodeRef("joint1", 11), "force_emcy",
                            {"code": 0x8611, "register_bits": 0x01})),
    ("emcy 2 0x5000 0x80", ("node_fault", NodeRef("maestro_b", 2), "force_emcy",
                            {"code": 0x5000, "register_bits": 0x80})),
    ("reboot ft_base", ("node_fault", NodeRef("ft_base", 21), "power_cycle", {"off_us": 0})),
    ("reboot ft_base 20", ("node_fault", NodeRef("ft_base", 21), "power_cycle",
                           {"off_us": 20_000})),
    ("busoff", ("node_fault", None, "bus_off", {"duration_us": 1_000_000})),
    ("busoff joint2 5", ("node_fault", NodeRef("joint2", 12), "bus_off", {"duration_us": 5000})),
    ("drive-fault joint4", ("drive_fault", 4, "over_current")),
    ("drive-fault 7 under_voltage", ("drive_fault", 7, "under_voltage")),
    ("ft-dropout tool 10", ("ft_dropout", NodeRef("ft_tool", 20), 10)),
    ("clear", ("clear",)),
])
def test_node_faults_reach_the_target(line: str, call: tuple[Any, ...]) -> None:
    message, calls = _apply(line)
    assert calls == [call]
    assert message


def test_help_and_quit_touch_nothing() -> None:
    message, calls = _apply("help")
    assert calls == [] and all(verb in message for verb in VERBS)
    assert _apply("help ft-dropout")[0].startswith("ft-dropout SENSOR CYCLES")
    assert _apply("quit") == ("", [])
    with pytest.raises(CommandError):
        help_text("nope")


def test_a_target_refusal_becomes_a_command_error() -> None:
    class Refusing(FakeTarget):
        def node_fault(self, node: NodeRef | None, name: str, **kwargs: Any) -> None:
            raise ValueError("node is powered off")

    with pytest.raises(CommandError, match="silence: node is powered off"):
        apply_command(parse_command("silence 20"), Refusing())
