"""CiA 402 power state machine: every state and transition, option codes, and a model check.

The examples in part (a) are written from the CiA 402 transition table and SPEC §5; the
stateful test in part (b) drives the machine with arbitrary events and compares it after
every step with an independent table model defined in this file.
"""

from __future__ import annotations

import pytest
from hypothesis import event, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from drives.cia402 import (
    OPTION_INDEX,
    Command,
    OptionCodes,
    PowerStateMachine,
    State,
    StopKind,
    decode_command,
    stop_kind,
)

S = State
# SPEC §5: statusword mask -> value of each state.
SPEC_STATUS: dict[State, tuple[int, int]] = {
    S.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    S.SWITCH_ON_DISABLED: (0x4F, 0x40),
    S.READY_TO_SWITCH_ON: (0x6F, 0x21),
    S.SWITCHED_ON: (0x6F, 0x23),
    S.OPERATION_ENABLED: (0x6F, 0x27),
    S.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    S.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    S.FAULT: (0x4F, 0x08),
}
# Controlwords (SPEC §5 masks).
SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP, RESET = 0x06, 0x07, 0x0F, 0x00, 0x02, 0x80
DISABLE_OPERATION = SWITCH_ON
HALT = 0x100


def in_spec_state(sm: PowerStateMachine, state: State) -> bool:
    mask, value = SPEC_STATUS[state]
    return sm.statusword & mask == value


def machine_in(state: State, **options: int) -> PowerStateMachine:
    """A machine brought into `state` the way a master would do it."""
    sm = PowerStateMachine(OptionCodes(**options))
    if state is S.NOT_READY_TO_SWITCH_ON:
        return sm
    assert sm.self_test_complete() == (1,)
    words = {
        S.SWITCH_ON_DISABLED: [],
        S.READY_TO_SWITCH_ON: [SHUTDOWN],
        S.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
        S.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE],
        S.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP],
        S.FAULT_REACTION_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE],
        S.FAULT: [],
    }[state]
    for word in words:
        sm.apply_controlword(word)
    if state in (S.FAULT_REACTION_ACTIVE, S.FAULT):
        sm.fault(0x8611)
    assert sm.state is state, (state, sm.state)
    return sm


# =========================================================================== (a) examples


def test_power_on_is_transition_0_into_not_ready() -> None:
    sm = PowerStateMachine()
    assert sm.state is S.NOT_READY_TO_SWITCH_ON and sm.last_transition == 0
    assert in_spec_state(sm, S.NOT_READY_TO_SWITCH_ON)
    assert sm.statusword == 0x0230  # voltage enabled, no quick stop, remote
    for word in (SHUTDOWN, ENABLE, RESET, 0xFFFF):
        assert sm.apply_controlword(word) == ()
    assert sm.state is S.NOT_READY_TO_SWITCH_ON
    assert sm.self_test_complete() == (1,) and sm.last_transition == 1
    assert sm.state is S.SWITCH_ON_DISABLED and sm.statusword == 0x0270
    assert sm.self_test_complete() == ()


@pytest.mark.parametrize("state", list(State))
def test_statusword_of_every_state_matches_spec(state: State) -> None:
    sm = machine_in(state, quick_stop=2, fault_reaction=2)
    assert in_spec_state(sm, state)
    assert [s for s in State if in_spec_state(sm, s)] == [state]
    assert sm.statusword & 0x0200, "remote bit 9 is always 1"
    assert sm.statusword & 0x0010, "voltage enabled with the DC link present"
    assert bool(sm.statusword & 0x20) == (state is not S.QUICK_STOP_ACTIVE)


FULL_STATUSWORD = {
    S.NOT_READY_TO_SWITCH_ON: 0x0230,
    S.SWITCH_ON_DISABLED: 0x0270,
    S.READY_TO_SWITCH_ON: 0x0231,
    S.SWITCHED_ON: 0x0233,
    S.OPERATION_ENABLED: 0x0237,
    S.QUICK_STOP_ACTIVE: 0x0217,
    S.FAULT_REACTION_ACTIVE: 0x023F,
    S.FAULT: 0x0238,
}


@pytest.mark.parametrize("state", list(State))
def test_full_statusword_values(state: State) -> None:
    assert machine_in(state).statusword == FULL_STATUSWORD[state]


# (start, controlword, transitions, end) for transitions 2-12 and 16 by command.
COMMAND_TRANSITIONS = [
    (S.SWITCH_ON_DISABLED, SHUTDOWN, (2,), S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, SWITCH_ON, (3,), S.SWITCHED_ON),
    (S.SWITCHED_ON, ENABLE, (4,), S.OPERATION_ENABLED),
    (S.OPERATION_ENABLED, DISABLE_OPERATION, (5,), S.SWITCHED_ON),
    (S.SWITCHED_ON, SHUTDOWN, (6,), S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, (7,), S.SWITCH_ON_DISABLED),
    (S.READY_TO_SWITCH_ON, QUICK_STOP, (7,), S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, SHUTDOWN, (8,), S.READY_TO_SWITCH_ON),
    (S.OPERATION_ENABLED, DISABLE_VOLTAGE, (9,), S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, DISABLE_VOLTAGE, (10,), S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, QUICK_STOP, (10,), S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, QUICK_STOP, (11,), S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, (12,), S.SWITCH_ON_DISABLED),
    # "switch on + enable operation" in READY_TO_SWITCH_ON: 3 then 4.
    (S.READY_TO_SWITCH_ON, ENABLE, (3, 4), S.OPERATION_ENABLED),
]


@pytest.mark.parametrize(("start", "word", "numbers", "end"), COMMAND_TRANSITIONS)
def test_command_transitions(start: State, word: int, numbers: tuple[int, ...], end: State) -> None:
    # shutdown / disable operation without a ramp, quick stop with a ramp (0x605A = 2)
    sm = machine_in(start, shutdown=0, disable_operation=0, quick_stop=2)
    assert sm.apply_controlword(word) == numbers
    assert sm.state is end and in_spec_state(sm, end)
    assert sm.last_transition == numbers[-1]


@pytest.mark.parametrize(
    ("word", "bits"),
    [(0x0E, "shutdown, bit 3 free"), (0x7E, "bits 4-6 free"), (0xFF06, "bits 8-15 free")],
)
def test_dont_care_bits_do_not_change_the_command(word: int, bits: str) -> None:
    sm = machine_in(S.SWITCH_ON_DISABLED)
    assert sm.apply_controlword(word) == (2,), bits


# Commands that are not a transition from a state leave it where it is.
NO_TRANSITION = [
    (S.SWITCH_ON_DISABLED, [SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP, 0x0B, 0x0D]),
    (S.READY_TO_SWITCH_ON, [SHUTDOWN, 0x0E]),
    (S.SWITCHED_ON, [SWITCH_ON]),
    (S.OPERATION_ENABLED, [ENABLE, ENABLE | 0x70]),
    (S.QUICK_STOP_ACTIVE, [SHUTDOWN, SWITCH_ON, QUICK_STOP, ENABLE]),  # 0x605A = 2
    (S.FAULT_REACTION_ACTIVE, [SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP]),
    (S.FAULT, [SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP]),
]


@pytest.mark.parametrize(("state", "words"), NO_TRANSITION)
def test_commands_without_a_transition_are_ignored(state: State, words: list[int]) -> None:
    sm = machine_in(state, quick_stop=2, fault_reaction=2)
    for word in words:
        assert sm.apply_controlword(word) == (), hex(word)
        assert sm.state is state


def test_decode_command_partitions_every_controlword_by_the_spec_masks() -> None:
    masks = {
        Command.SHUTDOWN: (0x87, 0x06),
        Command.SWITCH_ON: (0x8F, 0x07),
        Command.ENABLE_OPERATION: (0x8F, 0x0F),
        Command.DISABLE_VOLTAGE: (0x82, 0x00),
        Command.QUICK_STOP: (0x86, 0x02),
    }
    for word in range(0x10000):
        matching = [c for c, (mask, value) in masks.items() if word & mask == value]
        if word & 0x80:
            assert matching == [] and decode_command(word) is Command.FAULT_RESET
        else:
            assert matching == [decode_command(word)], hex(word)
    assert Command.DISABLE_OPERATION is Command.SWITCH_ON


# ---------------------------------------------------------------- faults (13, 14, 15)


@pytest.mark.parametrize("state", [s for s in State if s not in (S.FAULT_REACTION_ACTIVE, S.FAULT)])
def test_fault_from_any_state_is_transition_13(state: State) -> None:
    sm = machine_in(state, fault_reaction=2, quick_stop=2)
    powered = sm.power_stage_on
    numbers = sm.fault(0x7121)
    assert numbers[0] == 13 and sm.error_code == 0x7121
    if powered:  # the drive brakes on the quick-stop ramp (0x605E = 2) first
        assert numbers == (13,) and sm.state is S.FAULT_REACTION_ACTIVE
        assert in_spec_state(sm, S.FAULT_REACTION_ACTIVE)
        assert sm.required_stop is StopKind.QUICK_STOP_RAMP and sm.power_stage_on
        assert not sm.operation_enabled
        assert sm.fault_reaction_complete() == (14,)
    else:  # nothing to brake: the reaction is over at once
        assert numbers == (13, 14)
    assert sm.state is S.FAULT and in_spec_state(sm, S.FAULT)
    assert sm.last_transition == 14 and not sm.power_stage_on and sm.required_stop is None


@pytest.mark.parametrize("option", range(5))
def test_fault_reaction_option_codes(option: int) -> None:
    sm = machine_in(S.OPERATION_ENABLED, fault_reaction=option)
    if option == 0:  # disable drive, motor coasts
        assert sm.fault(0x8611) == (13, 14) and sm.state is S.FAULT
        return
    assert sm.fault(0x8611) == (13,)
    assert sm.required_stop is stop_kind(option) and sm.required_stop.value == option
    assert sm.stop_complete() == (14,) and sm.state is S.FAULT


def test_fault_reaction_from_quick_stop_and_during_a_ramp() -> None:
    sm = machine_in(S.QUICK_STOP_ACTIVE, quick_stop=6, fault_reaction=3)
    assert sm.required_stop is StopKind.QUICK_STOP_RAMP
    assert sm.fault(0x8611) == (13,) and sm.required_stop is StopKind.CURRENT_LIMIT
    sm = machine_in(S.OPERATION_ENABLED, shutdown=1, fault_reaction=1)
    sm.apply_controlword(SHUTDOWN)
    assert sm.fault(0x8611) == (13,) and sm.required_stop is StopKind.SLOW_DOWN_RAMP
    assert sm.stop_complete() == (14,) and sm.state is S.FAULT


def test_immediate_fault_ignores_the_fault_reaction_option() -> None:
    sm = machine_in(S.OPERATION_ENABLED, fault_reaction=2)
    assert sm.fault(0x2340, immediate=True) == (13, 14)
    assert sm.state is S.FAULT and not sm.power_stage_on


def test_faults_in_fault_reaction_and_fault_only_update_the_error_code() -> None:
    sm = machine_in(S.FAULT_REACTION_ACTIVE, fault_reaction=2)
    assert sm.fault(0x8311) == () and sm.state is S.FAULT_REACTION_ACTIVE
    assert sm.error_code == 0x8311
    sm.fault_reaction_complete()
    assert sm.fault(0x4310) == () and sm.error_code == 0x4310 and sm.state is S.FAULT
    assert sm.fault_reaction_complete() == () and sm.stop_complete() == ()


def test_fault_reset_on_the_rising_edge_only() -> None:
    sm = machine_in(S.FAULT)
    assert sm.apply_controlword(RESET) == (15,)
    assert sm.state is S.SWITCH_ON_DISABLED and in_spec_state(sm, S.SWITCH_ON_DISABLED)
    assert sm.error_code == 0 and sm.last_transition == 15
    sm.fault(0x8611)
    assert sm.apply_controlword(RESET | 0x0F) == (), "bit 7 still high: no edge"
    assert sm.apply_controlword(0x00) == ()
    assert sm.apply_controlword(RESET | 0x0F) == (15,)


def test_fault_reset_only_when_no_fault_remains() -> None:
    sm = machine_in(S.SWITCH_ON_DISABLED)
    sm.fault(0x4310, persistent=True)
    sm.fault(0x3120, persistent=True)
    assert sm.active_faults == {0x4310, 0x3120}
    assert sm.apply_controlword(RESET) == () and sm.state is S.FAULT
    sm.clear_fault(0x4310)
    sm.apply_controlword(0)
    assert sm.apply_controlword(RESET) == () and sm.state is S.FAULT
    sm.clear_fault(0x3120)
    assert sm.active_faults == frozenset()
    assert sm.apply_controlword(RESET) == (), "clearing needs a new edge"
    sm.apply_controlword(0)
    assert sm.apply_controlword(RESET) == (15,)
    sm.fault(0x4310, persistent=True)
    sm.clear_fault()
    sm.apply_controlword(0)
    assert sm.apply_controlword(RESET) == (15,)


@pytest.mark.parametrize("state", [s for s in State if s is not S.FAULT])
def test_fault_reset_edge_outside_fault_does_nothing(state: State) -> None:
    sm = machine_in(state, fault_reaction=2)
    before = sm.state
    assert sm.apply_controlword(sm.controlword | RESET) == ()
    assert sm.state is before


def test_bit_7_high_blocks_every_other_command() -> None:
    sm = machine_in(S.OPERATION_ENABLED)
    for word in (0x80, 0x82, 0x86, 0x87, 0x8F):
        assert sm.apply_controlword(word) == ()
    assert sm.state is S.OPERATION_ENABLED


# ---------------------------------------------------------------- quick stop (11, 12, 16)


@pytest.mark.parametrize("option", range(9))
def test_quick_stop_option_codes(option: int) -> None:
    sm = machine_in(S.OPERATION_ENABLED, quick_stop=option)
    if option == 0:  # disable drive function: the quick stop is over at once
        assert sm.apply_controlword(QUICK_STOP) == (11, 12)
        assert sm.state is S.SWITCH_ON_DISABLED and not sm.power_stage_on
        return
    assert sm.apply_controlword(QUICK_STOP) == (11,)
    assert sm.statusword & 0x20 == 0, "quick stop bit is active low"
    assert sm.required_stop is stop_kind(option) and sm.power_stage_on
    assert not sm.operation_enabled
    assert sm.required_stop.value == (option - 4 if option > 4 else option)
    if option <= 4:
        assert sm.apply_controlword(ENABLE) == (), "16 only with option codes 5-8"
        assert sm.stop_complete() == (12,) and sm.state is S.SWITCH_ON_DISABLED
    else:
        assert sm.stop_complete() == () and sm.state is S.QUICK_STOP_ACTIVE
        assert sm.required_stop is None and sm.power_stage_on  # holding standstill
        assert sm.apply_controlword(QUICK_STOP) == ()
        assert sm.apply_controlword(ENABLE) == (16,) and sm.state is S.OPERATION_ENABLED
        assert sm.operation_enabled and sm.last_transition == 16


def test_transition_16_before_standstill_and_12_by_command() -> None:
    sm = machine_in(S.QUICK_STOP_ACTIVE, quick_stop=7)
    assert sm.apply_controlword(ENABLE) == (16,) and sm.required_stop is None
    sm = machine_in(S.QUICK_STOP_ACTIVE, quick_stop=8)
    assert sm.apply_controlword(DISABLE_VOLTAGE) == (12,) and sm.required_stop is None


def test_quick_stop_option_is_taken_when_the_stop_starts() -> None:
    sm = machine_in(S.QUICK_STOP_ACTIVE, quick_stop=5)
    sm.set_option(0x605A, 2)
    assert sm.required_stop is StopKind.SLOW_DOWN_RAMP
    assert sm.stop_complete() == ()
    assert sm.apply_controlword(ENABLE) == (16,)


# ---------------------------------------------------------------- shutdown / disable op / halt


@pytest.mark.parametrize(
    ("word", "field", "number", "end"),
    [
        (SHUTDOWN, "shutdown", 8, S.READY_TO_SWITCH_ON),
        (DISABLE_OPERATION, "disable_operation", 5, S.SWITCHED_ON),
    ],
)
def test_shutdown_and_disable_operation_option_1_ramp_first(
    word: int, field: str, number: int, end: State
) -> None:
    sm = machine_in(S.OPERATION_ENABLED, **{field: 1})
    assert sm.apply_controlword(word) == ()
    assert sm.state is S.OPERATION_ENABLED and in_spec_state(sm, S.OPERATION_ENABLED)
    assert sm.required_stop is StopKind.SLOW_DOWN_RAMP
    assert sm.power_stage_on and not sm.operation_enabled
    assert sm.apply_controlword(word) == (), "the repeated RPDO keeps the ramp"
    assert sm.stop_complete() == (number,) and sm.state is end
    assert not sm.power_stage_on and sm.required_stop is None
    # enable operation cancels a pending ramp; disable voltage and quick stop override it
    sm = machine_in(S.OPERATION_ENABLED, **{field: 1})
    sm.apply_controlword(word)
    assert sm.apply_controlword(ENABLE) == () and sm.operation_enabled
    assert sm.required_stop is None and sm.stop_complete() == ()
    sm.apply_controlword(word)
    assert sm.apply_controlword(DISABLE_VOLTAGE) == (9,)
    sm = machine_in(S.OPERATION_ENABLED, quick_stop=1, **{field: 1})
    sm.apply_controlword(word)
    assert sm.apply_controlword(QUICK_STOP) == (11,) and sm.stop_complete() == (12,)


def test_a_newer_ramped_command_replaces_the_pending_one() -> None:
    sm = machine_in(S.OPERATION_ENABLED, shutdown=1, disable_operation=1)
    sm.apply_controlword(SHUTDOWN)
    sm.apply_controlword(DISABLE_OPERATION)
    assert sm.stop_complete() == (5,) and sm.state is S.SWITCHED_ON
    sm = machine_in(S.OPERATION_ENABLED, shutdown=0, disable_operation=1)
    sm.apply_controlword(DISABLE_OPERATION)
    assert sm.apply_controlword(SHUTDOWN) == (8,)


@pytest.mark.parametrize("option", range(1, 5))
def test_halt_option_codes(option: int) -> None:
    sm = machine_in(S.OPERATION_ENABLED, halt=option)
    assert sm.apply_controlword(ENABLE | HALT) == ()
    assert sm.halt and sm.state is S.OPERATION_ENABLED and sm.operation_enabled
    assert sm.required_stop is stop_kind(option)
    assert sm.stop_complete() == () and sm.required_stop is stop_kind(option)
    assert sm.apply_controlword(ENABLE) == () and sm.required_stop is None
    sm.apply_controlword(SHUTDOWN | HALT)
    assert sm.halt and sm.required_stop is None, "halt acts in operation enabled only"


# ---------------------------------------------------------------- 0x6007 communication faults


@pytest.mark.parametrize(
    ("option", "state", "numbers", "end"),
    [
        (0, S.OPERATION_ENABLED, (), S.OPERATION_ENABLED),
        (1, S.OPERATION_ENABLED, (13,), S.FAULT_REACTION_ACTIVE),
        (1, S.SWITCH_ON_DISABLED, (13, 14), S.FAULT),
        (2, S.OPERATION_ENABLED, (9,), S.SWITCH_ON_DISABLED),
        (2, S.SWITCHED_ON, (10,), S.SWITCH_ON_DISABLED),
        (2, S.READY_TO_SWITCH_ON, (7,), S.SWITCH_ON_DISABLED),
        (2, S.QUICK_STOP_ACTIVE, (12,), S.SWITCH_ON_DISABLED),
        (2, S.SWITCH_ON_DISABLED, (), S.SWITCH_ON_DISABLED),
        (3, S.OPERATION_ENABLED, (11,), S.QUICK_STOP_ACTIVE),
        (3, S.SWITCHED_ON, (10,), S.SWITCH_ON_DISABLED),
        (3, S.READY_TO_SWITCH_ON, (7,), S.SWITCH_ON_DISABLED),
        (3, S.QUICK_STOP_ACTIVE, (), S.QUICK_STOP_ACTIVE),
        (3, S.FAULT, (), S.FAULT),
    ],
)
def test_communication_fault_applies_abort_connection_option(
    option: int, state: State, numbers: tuple[int, ...], end: State
) -> None:
    sm = machine_in(state, abort_connection=option, quick_stop=2, fault_reaction=2)
    assert sm.communication_fault() == numbers
    assert sm.state is end
    if option == 1:
        assert sm.error_code == 0x8130
        sm.fault_reaction_complete()
        assert sm.apply_controlword(RESET) == (15,), "a lost heartbeat is an event, not a condition"


def test_communication_fault_code_is_passed_on() -> None:
    sm = machine_in(S.SWITCHED_ON, abort_connection=1)
    sm.communication_fault(0x8110)
    assert sm.error_code == 0x8110


# ---------------------------------------------------------------- statusword flags, API checks


def test_statusword_flags_set_by_the_drive_and_mode() -> None:
    sm = machine_in(S.OPERATION_ENABLED)
    base = sm.statusword
    for attr, bit in (
        ("warning", 7),
        ("target_reached", 10),
        ("internal_limit", 11),
        ("mode_bit_12", 12),
        ("mode_bit_13", 13),
    ):
        setattr(sm, attr, True)
        assert sm.statusword == base | (1 << bit), attr
        setattr(sm, attr, False)
    sm.voltage_present = False
    assert sm.statusword == base & ~0x10
    assert in_spec_state(sm, S.OPERATION_ENABLED)


@pytest.mark.parametrize(
    ("state", "powered", "enabled"),
    [
        (S.NOT_READY_TO_SWITCH_ON, False, False),
        (S.SWITCH_ON_DISABLED, False, False),
        (S.READY_TO_SWITCH_ON, False, False),
        (S.SWITCHED_ON, False, False),
        (S.OPERATION_ENABLED, True, True),
        (S.QUICK_STOP_ACTIVE, True, False),
        (S.FAULT_REACTION_ACTIVE, True, False),
        (S.FAULT, False, False),
    ],
)
def test_power_stage_and_operation_enabled(state: State, powered: bool, enabled: bool) -> None:
    sm = machine_in(state, quick_stop=2, fault_reaction=2)
    assert sm.power_stage_on is powered and sm.operation_enabled is enabled


def test_option_codes_are_validated() -> None:
    assert OptionCodes() == OptionCodes(1, 2, 0, 1, 1, 2)
    for field, bad in (
        ("abort_connection", 4),
        ("abort_connection", -1),
        ("quick_stop", 9),
        ("shutdown", 2),
        ("disable_operation", -1),
        ("halt", 0),
        ("fault_reaction", 5),
    ):
        with pytest.raises(ValueError, match=field):
            OptionCodes(**{field: bad})
    sm = PowerStateMachine()
    for index, field in OPTION_INDEX.items():
        sm.set_option(index, 1)
        assert getattr(sm.options, field) == 1
    with pytest.raises(ValueError):
        sm.set_option(0x605A, 9)
    with pytest.raises(KeyError):
        sm.set_option(0x6060, 1)
    sm.options = OptionCodes(quick_stop=6)
    assert sm.options.quick_stop == 6
    with pytest.raises(ValueError):
        sm.apply_controlword(0x10000)
    with pytest.raises(ValueError):
        stop_kind(9)


# =========================================================================== (b) model check

# The model: CiA 402 as a table from (state, command) to (next state, transitions), with
# the option-code cases that change the outcome spelled out after it. Independent of
# drives.cia402: it shares only the names of the states and stop kinds.
NR, SOD, RTSO, SO, OE, QSA, FRA, F = "NR", "SOD", "RTSO", "SO", "OE", "QSA", "FRA", "F"
MODEL_STATUS = {NR: 0x20, SOD: 0x60, RTSO: 0x21, SO: 0x23, OE: 0x27, QSA: 0x07, FRA: 0x2F, F: 0x28}
NAMES = {
    NR: "NOT_READY_TO_SWITCH_ON",
    SOD: "SWITCH_ON_DISABLED",
    RTSO: "READY_TO_SWITCH_ON",
    SO: "SWITCHED_ON",
    OE: "OPERATION_ENABLED",
    QSA: "QUICK_STOP_ACTIVE",
    FRA: "FAULT_REACTION_ACTIVE",
    F: "FAULT",
}
MASKS = {
    "shutdown": (0x87, 0x06),
    "switch_on": (0x8F, 0x07),  # = disable operation
    "enable": (0x8F, 0x0F),
    "disable_voltage": (0x82, 0x00),
    "quick_stop": (0x86, 0x02),
}
TABLE: dict[tuple[str, str], tuple[str, tuple[int, ...]]] = {
    (SOD, "shutdown"): (RTSO, (2,)),
    (RTSO, "switch_on"): (SO, (3,)),
    (RTSO, "enable"): (OE, (3, 4)),
    (RTSO, "disable_voltage"): (SOD, (7,)),
    (RTSO, "quick_stop"): (SOD, (7,)),
    (SO, "enable"): (OE, (4,)),
    (SO, "shutdown"): (RTSO, (6,)),
    (SO, "disable_voltage"): (SOD, (10,)),
    (SO, "quick_stop"): (SOD, (10,)),
    (OE, "switch_on"): (SO, (5,)),
    (OE, "shutdown"): (RTSO, (8,)),
    (OE, "disable_voltage"): (SOD, (9,)),
    (OE, "quick_stop"): (QSA, (11,)),
    (QSA, "disable_voltage"): (SOD, (12,)),
    (QSA, "enable"): (OE, (16,)),
}
KIND = {
    0: "COAST",
    1: "SLOW_DOWN_RAMP",
    2: "QUICK_STOP_RAMP",
    3: "CURRENT_LIMIT",
    4: "VOLTAGE_LIMIT",
}
OPTION_VALUES = {
    0x6007: range(4),
    0x605A: range(9),
    0x605B: range(2),
    0x605C: range(2),
    0x605D: range(1, 5),
    0x605E: range(5),
}
FIELDS = {
    0x6007: "abort_connection",
    0x605A: "quick_stop",
    0x605B: "shutdown",
    0x605C: "disable_operation",
    0x605D: "halt",
    0x605E: "fault_reaction",
}
FAULT_CODES = st.sampled_from([0x8611, 0x8311, 0x2340, 0x3120, 0x4310, 0x7121, 0x7300])
# What masters send (halt 0x10F, fault reset with bits 0-3 set 0x8F, bit-4 IP enable 0x1F),
# so that long command sequences reach every state; None stands for "axis at standstill".
MASTER_WORDS = st.sampled_from([0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x0B, 0x10F, 0x8F, 0x1F, None])


class Model:
    """What CiA 402 says the drive's state is, kept by the table above."""

    def __init__(self, options: dict[int, int]) -> None:
        self.options = dict(options)
        self.state = NR
        self.last: int | None = 0
        self.pending: tuple[str, int] | None = None  # ramped shutdown / disable operation
        self.stop: str | None = None
        self.stay = False
        self.faults: set[int] = set()
        self.controlword = 0

    def go(self, state: str, numbers: tuple[int, ...]) -> tuple[int, ...]:
        self.state, self.last = state, numbers[-1]
        for number in numbers:
            event(f"transition {number}")  # --hypothesis-show-statistics shows the coverage
        return numbers

    @property
    def powered(self) -> bool:
        return self.state in (OE, QSA, FRA)

    def command(self, command: str) -> tuple[int, ...]:
        if self.state == OE and command == "enable":
            self.pending = self.stop = None
            return ()
        if (self.state, command) not in TABLE:
            return ()
        target, numbers = TABLE[(self.state, command)]
        if self.state == QSA:
            if command == "enable" and not self.stay:
                return ()
            self.stop = None
        elif self.state == OE:
            self.pending = self.stop = None
            ramp = {"shutdown": 0x605B, "switch_on": 0x605C}.get(command)
            if ramp is not None and self.options[ramp] == 1:
                self.pending, self.stop = (target, numbers[0]), "SLOW_DOWN_RAMP"
                return ()
            if command == "quick_stop":
                option = self.options[0x605A]
                if option == 0:
                    return self.go(SOD, (11, 12))
                self.stop, self.stay = KIND[option - 4 if option > 4 else option], option >= 5
        return self.go(target, numbers)

    def controlword_written(self, word: int) -> tuple[int, ...]:
        edge = bool(word & 0x80) and not self.controlword & 0x80
        self.controlword = word
        if word & 0x80:
            if edge and self.state == F and not self.faults:
                return self.go(SOD, (15,))
            return ()
        (command,) = [c for c, (mask, value) in MASKS.items() if word & mask == value]
        return self.command(command)

    def fault(self, code: int, persistent: bool, immediate: bool) -> tuple[int, ...]:
        if persistent:
            self.faults.add(code)
        if self.state in (FRA, F):
            return ()
        reaction = self.options[0x605E]
        powered = self.powered
        self.pending = self.stop = None
        if immediate or not powered or reaction == 0:
            return self.go(F, (13, 14))
        self.stop = KIND[reaction]
        return self.go(FRA, (13,))

    def stop_complete(self) -> tuple[int, ...]:
        if self.state == FRA:
            self.stop = None
            return self.go(F, (14,))
        if self.state == QSA and self.stop is not None:
            self.stop = None
            return () if self.stay else self.go(SOD, (12,))
        if self.state == OE and self.pending is not None:
            (target, number), self.pending, self.stop = self.pending, None, None
            return self.go(target, (number,))
        return ()

    def communication_fault(self, code: int) -> tuple[int, ...]:
        option = self.options[0x6007]
        if option == 1:
            return self.fault(code, False, False)
        if option in (2, 3):
            return self.command("disable_voltage" if option == 2 else "quick_stop")
        return ()

    @property
    def required_stop(self) -> str | None:
        if self.state in (QSA, FRA) or (self.state == OE and self.pending):
            return self.stop
        if self.state == OE and self.controlword & 0x100:
            return KIND[self.options[0x605D]]
        return None


class PowerStateMachineVsModel(RuleBasedStateMachine):
    """Arbitrary events; after each, the drive must agree with the table model."""

    def __init__(self) -> None:
        super().__init__()
        self.sm = PowerStateMachine()
        self.model = Model({index: 0 for index in FIELDS})

    @initialize(
        options=st.fixed_dictionaries({i: st.sampled_from(v) for i, v in OPTION_VALUES.items()}),
        booted=st.booleans(),
    )
    def start(self, options: dict[int, int], booted: bool) -> None:
        self.sm = PowerStateMachine(OptionCodes(**{FIELDS[i]: v for i, v in options.items()}))
        self.model = Model(options)
        if booted:
            self.self_test_complete()

    @rule()
    def self_test_complete(self) -> None:
        expected = self.model.go(SOD, (1,)) if self.model.state == NR else ()
        assert self.sm.self_test_complete() == expected

    @rule(word=st.integers(0, 0xFFFF))
    def any_controlword(self, word: int) -> None:
        assert self.sm.apply_controlword(word) == self.model.controlword_written(word)

    @rule(words=st.lists(MASTER_WORDS, min_size=1, max_size=5))
    def master_controlwords(self, words: list[int | None]) -> None:
        self._send(words)

    @rule()
    def master_enables_the_drive(self) -> None:
        """The boot sequence of a master: fault reset, shutdown, switch on, enable."""
        self._send([0x00, 0x80, 0x06, 0x07, 0x0F])

    def _send(self, words: list[int | None]) -> None:
        for word in words:
            if word is None:
                assert self.sm.stop_complete() == self.model.stop_complete()
            else:
                assert self.sm.apply_controlword(word) == self.model.controlword_written(word)
            self.agrees_with_the_model()

    @rule(code=FAULT_CODES, persistent=st.booleans(), immediate=st.booleans())
    def fault(self, code: int, persistent: bool, immediate: bool) -> None:
        expected = self.model.fault(code, persistent, immediate)
        assert self.sm.fault(code, persistent=persistent, immediate=immediate) == expected
        assert self.sm.error_code == code

    @rule(code=FAULT_CODES)
    def clear_one_fault(self, code: int) -> None:
        self.model.faults.discard(code)
        self.sm.clear_fault(code)

    @rule()
    def clear_all_faults(self) -> None:
        self.model.faults.clear()
        self.sm.clear_fault()

    @rule()
    def stop_complete(self) -> None:
        assert self.sm.stop_complete() == self.model.stop_complete()

    @rule()
    def fault_reaction_complete(self) -> None:
        expected = self.model.stop_complete() if self.model.state == FRA else ()
        assert self.sm.fault_reaction_complete() == expected

    @rule(code=st.sampled_from([0x8130, 0x8110]))
    def communication_fault(self, code: int) -> None:
        assert self.sm.communication_fault(code) == self.model.communication_fault(code)

    @rule(data=st.data())
    def set_option(self, data: st.DataObject) -> None:
        index = data.draw(st.sampled_from(sorted(OPTION_VALUES)))
        value = data.draw(st.sampled_from(OPTION_VALUES[index]))
        self.model.options[index] = value
        self.sm.set_option(index, value)

    @invariant()
    def agrees_with_the_model(self) -> None:
        sm, model = self.sm, self.model
        assert sm.statusword & 0x6F == MODEL_STATUS[model.state]
        mask, value = SPEC_STATUS[sm.state]
        assert sm.statusword & mask == value
        assert sm.statusword & 0x0200
        assert sm.state.name == NAMES[model.state]
        assert sm.last_transition == model.last
        assert sm.power_stage_on == model.powered
        assert sm.operation_enabled == (model.state == OE and model.pending is None)
        assert (sm.required_stop.name if sm.required_stop else None) == model.required_stop
        assert sm.active_faults == model.faults
        if model.state not in (FRA, F) and model.last == 15:
            assert sm.error_code == 0


TestPowerStateMachineVsModel = PowerStateMachineVsModel.TestCase
# 30 rules a run (each up to 5 controlwords) reach every transition; the profile's example
# count stays (tests/conftest.py), the run stays near 20 s.
TestPowerStateMachineVsModel.settings = settings(stateful_step_count=30)
