"""CiA 402 power drive system (PDS) state machine, as plain logic without a bus.

Why a separate module: the state machine decides *whether* the power stage is on and
*which* stop the axis must perform; the servo/motion model decides *how* the axis moves.
Keeping the two apart makes every transition unit-testable with a few method calls.

How the drive uses it, once per cycle::

    sm.apply_controlword(cw)                # from 0x6040 (RPDO or SDO)
    if not sm.power_stage_on:    coast      # no torque
    elif sm.required_stop:       decelerate per the StopKind, then sm.stop_complete()
    elif sm.operation_enabled:   run the mode of operation
    else:                        hold standstill (quick stop active, option codes 5-8)
    od[0x6041] = sm.statusword

Decisions where CiA 402 leaves room (all documented again at the places they act):

- Commands are decoded when a controlword is applied, not re-evaluated after automatic
  transitions; the RPDO repeats the controlword every SYNC anyway.
- While controlword bit 7 is 1 no other command is decoded (the command masks of CiA 402
  all require bit 7 = 0). A fault reset is the 0 -> 1 edge of bit 7; it performs
  transition 15 only in FAULT with no fault condition left. An edge seen while a fault
  condition persists is used up: clearing the condition later needs a new edge.
- "Switch on + enable operation" (0x0F) in READY_TO_SWITCH_ON performs 3 then 4, as the
  CiA 402 command table allows; both numbers are reported.
- Statusword bit 5 (quick stop, active low) is 0 only in QUICK_STOP_ACTIVE; bit 4
  (voltage enabled) follows `voltage_present`; bit 9 (remote) is always 1.
- Option codes are taken at the moment a stop starts (a ramp does not change kind half
  way, and 0x605A chosen at the quick stop decides between 12 and 16).
- Stops that only disable the power stage (quick stop / fault reaction / shutdown /
  disable operation option 0, or a fault raised with ``immediate=True``) complete at
  once: 11+12, 13+14, 8 or 5 happen in the same call, and the axis coasts.
- Shutdown (0x605B = 1) and disable operation (0x605C = 1) with a slow-down ramp keep
  the state OPERATION_ENABLED until `stop_complete()`, then perform 8 / 5. A newer
  command replaces the pending one ("enable operation" cancels it).
- Transition 16 is accepted at any time in QUICK_STOP_ACTIVE entered with 0x605A = 5..8,
  also before standstill (CiA 402 sets no standstill condition).
- Only the CiA 402 option-code values are accepted (no manufacturer-specific negative
  values): 0x6007 0..3, 0x605A 0..8, 0x605B 0..1, 0x605C 0..1, 0x605D 1..4, 0x605E 0..4.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

__all__ = [
    "HEARTBEAT_LOST",
    "OPTION_INDEX",
    "STATE_STATUS",
    "Command",
    "OptionCodes",
    "PowerStateMachine",
    "State",
    "StopKind",
    "decode_command",
    "stop_kind",
]

HEARTBEAT_LOST = 0x8130
"""EMCY / 0x603F code of a lost master heartbeat, the default communication fault."""


class State(enum.Enum):
    """The eight PDS states of CiA 402."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# Statusword bits 0-3, 5 and 6 of each state (bit 5 = 1 "no quick stop" outside QSA).
STATE_STATUS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x20,
    State.SWITCH_ON_DISABLED: 0x60,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x2F,
    State.FAULT: 0x28,
}

_SW_VOLTAGE_ENABLED = 1 << 4
_SW_WARNING = 1 << 7
_SW_REMOTE = 1 << 9
_SW_TARGET_REACHED = 1 << 10
_SW_INTERNAL_LIMIT = 1 << 11
_SW_MODE_12 = 1 << 12
_SW_MODE_13 = 1 << 13
_CW_FAULT_RESET = 1 << 7
_CW_HALT = 1 << 8


class Command(enum.Enum):
    """Device control commands of controlword bits 0-3 and 7.

    SWITCH_ON and DISABLE_OPERATION are one bit pattern (0x07 under mask 0x8F): it means
    "switch on" in READY_TO_SWITCH_ON and "disable operation" in OPERATION_ENABLED.
    """

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on / disable operation"
    DISABLE_OPERATION = "switch on / disable operation"  # alias of SWITCH_ON
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


def decode_command(controlword: int) -> Command:
    """The command a controlword carries; every value decodes to exactly one command.

    With bit 7 clear the CiA 402 masks partition all controlwords; with bit 7 set the
    word is a fault reset (level here; the machine acts on its rising edge only).
    """
    if controlword & _CW_FAULT_RESET:
        return Command.FAULT_RESET
    if controlword & 0x82 == 0x00:
        return Command.DISABLE_VOLTAGE
    if controlword & 0x86 == 0x02:
        return Command.QUICK_STOP
    if controlword & 0x87 == 0x06:
        return Command.SHUTDOWN
    if controlword & 0x8F == 0x07:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION  # 0x8F -> 0x0F, the only pattern left


class StopKind(enum.Enum):
    """How the motion layer must bring the axis to standstill (values = option codes 0-4).

    SLOW_DOWN_RAMP uses the profile deceleration 0x6084, QUICK_STOP_RAMP the quick stop
    deceleration 0x6085, CURRENT_LIMIT / VOLTAGE_LIMIT brake at the drive's limits.
    COAST (option code 0) is never *required*: the machine switches the power stage off
    and completes the transition at once.
    """

    COAST = 0
    SLOW_DOWN_RAMP = 1
    QUICK_STOP_RAMP = 2
    CURRENT_LIMIT = 3
    VOLTAGE_LIMIT = 4


def stop_kind(option_code: int) -> StopKind:
    """Stop kind of a 0x605A/0x605D/0x605E option code (5-8 are 1-4 staying in QSA)."""
    if not 0 <= option_code <= 8:
        raise ValueError(f"no stop kind for option code {option_code}")
    return StopKind(option_code - 4 if option_code > 4 else option_code)


@dataclass(frozen=True)
class OptionCodes:
    """Option codes 0x6007 and 0x605A-0x605E; defaults equal drives/data/elmo_gold.eds."""

    abort_connection: int = 1  # 0x6007: 0 none, 1 fault, 2 disable voltage, 3 quick stop
    quick_stop: int = 2  # 0x605A
    shutdown: int = 0  # 0x605B: 0 disable drive, 1 slow-down ramp then disable
    disable_operation: int = 1  # 0x605C: same values as 0x605B
    halt: int = 1  # 0x605D: 1 slow-down ramp, 2 quick-stop ramp, 3 current, 4 voltage
    fault_reaction: int = 2  # 0x605E: 0 coast, 1..4 as 0x605A 1..4

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            low, high = _OPTION_RANGE[field.name]
            value = getattr(self, field.name)
            if not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"{field.name} option code {value!r} not in {low}..{high}")


_OPTION_RANGE: dict[str, tuple[int, int]] = {
    "abort_connection": (0, 3),
    "quick_stop": (0, 8),
    "shutdown": (0, 1),
    "disable_operation": (0, 1),
    "halt": (1, 4),
    "fault_reaction": (0, 4),
}

OPTION_INDEX: dict[int, str] = {
    0x6007: "abort_connection",
    0x605A: "quick_stop",
    0x605B: "shutdown",
    0x605C: "disable_operation",
    0x605D: "halt",
    0x605E: "fault_reaction",
}
"""Object index -> `OptionCodes` field, for forwarding SDO writes with `set_option`."""

_POWERED = frozenset(
    {State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE}
)


class PowerStateMachine:
    """The PDS state machine of one axis; starts in NOT_READY_TO_SWITCH_ON (transition 0).

    Every event method returns the CiA 402 transition numbers it performed, in order
    (empty when nothing changed); `last_transition` keeps the most recent one.
    """

    def __init__(self, options: OptionCodes | None = None) -> None:
        self._options = options or OptionCodes()
        self._state = State.NOT_READY_TO_SWITCH_ON
        self._last_transition = 0
        self._controlword = 0
        self._stop: StopKind | None = None  # the stop under way in QSA / FRA / pending
        self._pending: tuple[State, int] | None = None  # ramped shutdown / disable op
        self._stay_in_quick_stop = False
        self._faults: set[int] = set()
        self._error_code = 0
        self.voltage_present = True
        """DC link present: statusword bit 4 (set by the servo model on under-voltage)."""
        self.warning = False
        """Statusword bit 7, set by the drive (e.g. temperature near its limit)."""
        self.target_reached = False
        """Statusword bit 10, owned by the mode logic."""
        self.internal_limit = False
        """Statusword bit 11, owned by the mode logic."""
        self.mode_bit_12 = False
        """Statusword bit 12 (PP set-point acknowledge, IP active, CSP following target)."""
        self.mode_bit_13 = False
        """Statusword bit 13 (following error in PP/CSP, mode specific otherwise)."""

    # ------------------------------------------------------------------ observation

    @property
    def state(self) -> State:
        return self._state

    @property
    def last_transition(self) -> int:
        """Number of the most recent transition (0 right after construction)."""
        return self._last_transition

    @property
    def controlword(self) -> int:
        return self._controlword

    @property
    def halt(self) -> bool:
        """Controlword bit 8 as last applied."""
        return bool(self._controlword & _CW_HALT)

    @property
    def options(self) -> OptionCodes:
        return self._options

    @options.setter
    def options(self, options: OptionCodes) -> None:
        self._options = options

    def set_option(self, index: int, value: int) -> None:
        """Set one option code by its object index (0x6007, 0x605A-0x605E)."""
        if index not in OPTION_INDEX:
            raise KeyError(f"0x{index:04X} is not an option code object")
        self._options = dataclasses.replace(self._options, **{OPTION_INDEX[index]: value})

    @property
    def power_stage_on(self) -> bool:
        """The motor is under torque control (otherwise it coasts)."""
        return self._state in _POWERED

    @property
    def operation_enabled(self) -> bool:
        """The mode of operation may run: OPERATION_ENABLED with no disabling ramp."""
        return self._state is State.OPERATION_ENABLED and self._pending is None

    @property
    def required_stop(self) -> StopKind | None:
        """The stop the motion layer must perform instead of the mode, or None.

        Quick stop, fault reaction and a ramped shutdown / disable operation end with
        `stop_complete()`; a halt (bit 8 in OPERATION_ENABLED, 0x605D) lasts while bit 8
        is set and does not change the state.
        """
        if self._state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            return self._stop
        if self._state is State.OPERATION_ENABLED:
            if self._pending is not None:
                return self._stop
            if self.halt:
                return stop_kind(self._options.halt)
        return None

    @property
    def error_code(self) -> int:
        """0x603F: code of the last fault; 0 after a successful fault reset."""
        return self._error_code

    @property
    def active_faults(self) -> frozenset[int]:
        """Fault conditions still present (they block the fault reset)."""
        return frozenset(self._faults)

    @property
    def statusword(self) -> int:
        """0x6041 from the state (bits 0-6, 9) and the flags set by the drive and mode."""
        word = STATE_STATUS[self._state] | _SW_REMOTE
        if self.voltage_present:
            word |= _SW_VOLTAGE_ENABLED
        if self.warning:
            word |= _SW_WARNING
        if self.target_reached:
            word |= _SW_TARGET_REACHED
        if self.internal_limit:
            word |= _SW_INTERNAL_LIMIT
        if self.mode_bit_12:
            word |= _SW_MODE_12
        if self.mode_bit_13:
            word |= _SW_MODE_13
        return word

    # ------------------------------------------------------------------ events

    def self_test_complete(self) -> tuple[int, ...]:
        """Initialisation done: transition 1 to SWITCH_ON_DISABLED."""
        if self._state is not State.NOT_READY_TO_SWITCH_ON:
            return ()
        return self._go((1, State.SWITCH_ON_DISABLED))

    def apply_controlword(self, controlword: int) -> tuple[int, ...]:
        """Apply a new value of 0x6040 (bits 0-3 and 7 drive the machine, 8 is halt)."""
        if not 0 <= controlword <= 0xFFFF:
            raise ValueError(f"controlword {controlword!r} is not an UNSIGNED16")
        rising_reset = bool(controlword & ~self._controlword & _CW_FAULT_RESET)
        self._controlword = controlword
        command = decode_command(controlword)
        if command is Command.FAULT_RESET:
            if rising_reset and self._state is State.FAULT and not self._faults:
                self._error_code = 0
                return self._go((15, State.SWITCH_ON_DISABLED))
            return ()
        return self._command(command)

    def stop_complete(self) -> tuple[int, ...]:
        """The axis reached standstill under `required_stop`."""
        if self._state is State.FAULT_REACTION_ACTIVE:
            return self.fault_reaction_complete()
        if self._state is State.QUICK_STOP_ACTIVE and self._stop is not None:
            self._stop = None
            if self._stay_in_quick_stop:
                return ()  # option codes 5-8: hold standstill in QSA
            return self._go((12, State.SWITCH_ON_DISABLED))
        if self._state is State.OPERATION_ENABLED and self._pending is not None:
            pending, self._pending, self._stop = self._pending, None, None
            return self._go((pending[1], pending[0]))
        return ()

    def fault(
        self, code: int, *, persistent: bool = False, immediate: bool = False
    ) -> tuple[int, ...]:
        """A fault occurred: transition 13 (and 14 when no reaction is needed).

        `persistent` faults stay active until `clear_fault`, blocking the reset; others
        are events (following error, motor stuck). `immediate` means the power stage
        cannot be used for a reaction (short circuit, over-current): 0x605E is ignored.
        """
        self._error_code = code
        if persistent:
            self._faults.add(code)
        if self._state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
            return ()
        kind = stop_kind(self._options.fault_reaction)
        powered = self.power_stage_on
        self._pending = None
        self._stop = None
        if immediate or not powered or kind is StopKind.COAST:
            return self._go((13, State.FAULT_REACTION_ACTIVE), (14, State.FAULT))
        self._stop = kind
        return self._go((13, State.FAULT_REACTION_ACTIVE))

    def clear_fault(self, code: int | None = None) -> None:
        """A fault condition went away (`None`: all of them); the reset still needs an edge."""
        if code is None:
            self._faults.clear()
        else:
            self._faults.discard(code)

    def fault_reaction_complete(self) -> tuple[int, ...]:
        """The fault reaction finished: transition 14 to FAULT."""
        if self._state is not State.FAULT_REACTION_ACTIVE:
            return ()
        self._stop = None
        return self._go((14, State.FAULT))

    def communication_fault(self, code: int = HEARTBEAT_LOST) -> tuple[int, ...]:
        """Lost master (heartbeat, RPDO timeout): react per 0x6007 abort connection option.

        0 nothing, 1 fault with `code`, 2 as a "disable voltage" command, 3 as a "quick
        stop" command (both from the current state, as if the master had sent them).
        """
        option = self._options.abort_connection
        if option == 1:
            return self.fault(code)
        if option == 2:
            return self._command(Command.DISABLE_VOLTAGE)
        if option == 3:
            return self._command(Command.QUICK_STOP)
        return ()

    # ------------------------------------------------------------------ internals

    def _command(self, command: Command) -> tuple[int, ...]:
        state = self._state
        if state is State.SWITCH_ON_DISABLED:
            if command is Command.SHUTDOWN:
                return self._go((2, State.READY_TO_SWITCH_ON))
        elif state is State.READY_TO_SWITCH_ON:
            if command is Command.SWITCH_ON:
                return self._go((3, State.SWITCHED_ON))
            if command is Command.ENABLE_OPERATION:
                return self._go((3, State.SWITCHED_ON), (4, State.OPERATION_ENABLED))
            if command in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
                return self._go((7, State.SWITCH_ON_DISABLED))
        elif state is State.SWITCHED_ON:
            if command is Command.ENABLE_OPERATION:
                return self._go((4, State.OPERATION_ENABLED))
            if command is Command.SHUTDOWN:
                return self._go((6, State.READY_TO_SWITCH_ON))
            if command in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
                return self._go((10, State.SWITCH_ON_DISABLED))
        elif state is State.OPERATION_ENABLED:
            return self._command_in_operation(command)
        elif state is State.QUICK_STOP_ACTIVE:
            if command is Command.DISABLE_VOLTAGE:
                self._stop = None
                return self._go((12, State.SWITCH_ON_DISABLED))
            if command is Command.ENABLE_OPERATION and self._stay_in_quick_stop:
                self._stop = None
                return self._go((16, State.OPERATION_ENABLED))
        return ()

    def _command_in_operation(self, command: Command) -> tuple[int, ...]:
        if command is Command.ENABLE_OPERATION:
            self._pending = self._stop = None  # cancels a ramped shutdown / disable op
            return ()
        if command is Command.DISABLE_VOLTAGE:
            self._pending = self._stop = None
            return self._go((9, State.SWITCH_ON_DISABLED))
        if command is Command.QUICK_STOP:
            self._pending = None
            option = self._options.quick_stop
            kind = stop_kind(option)
            if kind is StopKind.COAST:
                self._stop = None
                return self._go((11, State.QUICK_STOP_ACTIVE), (12, State.SWITCH_ON_DISABLED))
            self._stop = kind
            self._stay_in_quick_stop = option >= 5
            return self._go((11, State.QUICK_STOP_ACTIVE))
        if command is Command.SHUTDOWN:
            target, number, ramp = State.READY_TO_SWITCH_ON, 8, self._options.shutdown
        else:  # Command.DISABLE_OPERATION
            target, number, ramp = State.SWITCHED_ON, 5, self._options.disable_operation
        if ramp == 0:
            self._pending = self._stop = None
            return self._go((number, target))
        self._pending, self._stop = (target, number), StopKind.SLOW_DOWN_RAMP
        return ()

    def _go(self, *steps: tuple[int, State]) -> tuple[int, ...]:
        for number, state in steps:
            self._state = state
            self._last_transition = number
        return tuple(number for number, _ in steps)
