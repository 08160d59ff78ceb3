"""The emulated Elmo Gold servo drive as a CANopen device: ``ElmoDrive``.

It joins the bus-free drive logic to the CiA 301 slave (:class:`hil.canopen.node.EmulatedNode`)
over the object dictionary ``drives/data/elmo_gold.eds``: the CiA 402 power state machine
(drives/cia402.py) and the motion layer with its servo model (drives/motion.py, servo.py).
This module only wires them; what the drive *does* is decided there.

Time. Physics advances on the bench clock only, on the servo's sub-step grid
(``ServoParameters.dt_us``, default 5 ms, multiples of it from bench time 0):

* at each SYNC (after the synchronous RPDOs, before the TPDOs are sampled), up to the SYNC;
* before any write or read that acts at "now" (controlword, mode, targets, SDO upload of an
  actual value, the plant's ``set_load_torque``, a fault injection);
* on a periodic *servo tick*, every ``tick_us`` (default 10 ms, rounded up to whole
  sub-steps; 0 = no tick). The tick is what makes the drive move, detect a following error
  and send its EMCY between SYNCs, or with no SYNC at all (``hil device elmo`` on vcan0
  commanded by SDO in profile position). It costs one timer and, when a SYNC already brought
  the axis there, a comparison; otherwise the sub-steps that would have been run at the
  next SYNC anyway. Consequence: between SYNCs, an event (EMCY, statusword change seen by
  an event-driven TPDO) is late by at most one tick; at a SYNC everything is exact to the
  sub-step grid.

Per SYNC the drive copies only the actual values that an active TPDO maps (and only when
they changed) into the dictionary; an SDO upload of an actual value refreshes that one
value; a servo tick refreshes the ones event-driven TPDOs map. That keeps a SYNC cheap.

Writes (SDO download or RPDO field, both through ``on_od_write``):

* 0x6040 controlword: ``sm.apply_controlword`` → ``motion.set_drive_state(...)`` →
  ``motion.write(0x6040)``, as drives/motion.py prescribes. In an RPDO the controlword and
  the IP record 0x60C1:1 act *after* the other fields of the same PDO (``on_rpdo``), so
  [controlword, target] or [60C1:1, 60C1:2] work in any mapping order; by SDO each write
  acts at once (write 0x60C1:2 before 0x60C1:1 there, or call :meth:`push_ip`).
* 0x6007, 0x605A–0x605E option codes → the state machine (0x605D also the motion layer).
* Motion objects (targets, profile, windows, limits, homing, IP, thermal, motor-stuck) →
  ``motion.write``; values it refuses (unsupported mode, IP buffer size) → SDO abort
  0x06090030 (an RPDO field refused that way is skipped). 0x6086 accepts 0 only (the
  profiles are trapezoids).
* Motor data 0x6075, 0x6076, 0x608F, 0x6091 are read when the axis is built (power-on,
  reset node): a write is stored and acts from the next reset node. 0x6092 (feed) must keep
  the factor group at 1 (the user unit is the encoder increment): other values → 0x06090030.
* Stored only (kept, read back, no effect): see ``STORED_ONLY``.

EMCY (Elmo layout): [0–1] code, [2] error register 0x1001, [3] Elmo error code (0 when the
error has none), [4–7] data as INTEGER32 (the motion event's value: following error in
counts, position, temperature in 0.1 °C, current in ‰; 0 otherwise). Faults:

=================  ======  ====  ==================================  ======================
event / injection  code    reg.  state machine                       condition ends
=================  ======  ====  ==================================  ======================
following error    0x8611  0x20  fault (reaction 0x605E)             event
position limit     0x8680  0x20  fault (reaction 0x605E)             event
motor stuck        0x7121  0x80  fault (reaction 0x605E)             event
over-temperature   0x4310  0x08  fault, blocks the reset             below 0x2F01 − 5 K
over_current       0x8311  0x02  fault, power stage off at once      event
short_circuit      0x2340  0x02  fault, power stage off at once      ``clear_fault``
under_voltage      0x3120  0x04  fault (reaction), bit 4 off         ``clear_fault``
over_voltage       0x3310  0x04  fault (reaction)                    ``clear_fault``
feedback_loss      0x7300  0x80  fault (reaction)                    ``clear_fault``
master heartbeat   0x8130  0x10  0x6007 reaction (1 = fault)         master heard again
IP buffer empty    0xFF02  0x80  none (Elmo code 0x8A), demand held  a record arrives
IP buffer full     0xFF02  0x80  none (Elmo code 0xBA), record lost  room in the buffer
=================  ======  ====  ==================================  ======================

(the error register bit 0 is added by the EMCY producer). A fault's EMCY stays active
until the fault reset (controlword bit 7 edge, transition 15) succeeds, which needs every
persistent condition gone; then its error is cleared, and the error-reset EMCY 0x0000 goes
out when no error is left. 0x603F holds the code of the last fault, 0 after the reset. The
IP warnings are cleared when their condition ends (checked at SYNC). 0x8130 belongs to the
CiA 301 layer: it raises it (Elmo byte 0, data = the lost peer's node id) and clears it when
every watched peer is heard again; this drive adds the CiA 402 reaction 0x6007 (every
0x1016 entry is taken to be a master). 0x1029 acts as well (its default 0: to PRE-OP).

NMT and resets (decisions):

* Leaving OPERATIONAL (NMT stop, pre-operational) does not by itself disable the drive:
  CiA 402 ties the power state only to the controlword and to faults; the master's
  heartbeat (0x1016 → 0x6007) is what protects a drive whose master went away. With the
  RPDOs off, an enabled axis holds or completes its current motion.
* Reset communication leaves the drive alone (only 0x1000–0x1FFF are restored).
* Reset node and power-on rebuild the axis from the dictionary (defaults or the saved
  set): new state machine (NOT READY TO SWITCH ON, then SWITCH ON DISABLED when the node
  reaches PRE-OPERATIONAL), motion controller and servo with the power stage off. The
  encoder is absolute: the joint angle, the homed zero, hence 0x6064, survive; so do the
  drive temperature, the load torque and a blocked joint. The motor speed does not (the
  axis restarts at rest). Persistent fault conditions are still there: they fault again.
* Powered off (``power_off``), the power stage is off at once and the joint brake
  engages after its delay (0x2F10); the joint moves only as far as its brake lets it.
* Holding brake (drives/brake.py, docs/devices.md): engaged whenever the power stage is
  off. Switching the power stage off (transitions 2/5/6/8/9/10/12 with the stop done, fault
  reaction done, quick stop option 0) commands it closed; the loop holds the position under
  power for 0x2F10 ms until it holds, then the power stage goes off. A fault that cuts the
  power stage (over-current, short circuit) or power loss: off at once, the joint coasts
  until the brake holds. Power stage on: the brake opens after 0x2F11 ms; the position is
  held until then and the mode of operation starts afterwards. The statusword shows the
  CiA 402 state at once (the brake is invisible in it, as on the real drive); 0x2F12 is
  the holding torque, beyond which a held joint slips.
* ``device_type`` (0x1000; default 0x00020192, Elmo's EDS ships 0x192) and
  ``serial_number`` (0x1018:4) are written at every reset.

Threads: every method runs in the emulation loop's thread (``loop.call`` from elsewhere).

For a master (the Maestro): the EDS defaults are RPDO1 = controlword (type 255) and
TPDO1 = statusword (type 1, every SYNC); RPDO2–4 and TPDO2–4 are invalid until remapped
(CiA 301 procedure). Any mapping of mappable objects works, synchronous or event-driven.
For streaming, synchronous RPDOs (type 1: applied at the SYNC, before it is sampled) are
the natural choice: IP [6040, 60C1:1] (one record per SYNC; for PVT, 0x60C0 = −1, map
[60C1:1, 60C1:2] and the controlword in another RPDO), CSP [6040, 607A]. 0x60C2 must
equal the SYNC period (EDS default 10 ms; 0x60C2:1 = 0 makes the drive use the measured
SYNC interval). A synchronous RPDO keeps only the last frame before a SYNC, so a burst of
IP records needs an event-driven RPDO (type 255) or SDO. An IP buffer that runs dry while
bit 4 is set reports EMCY 0xFF02/0x8A (then 0x0000 when records come again): clear bit 4
when a trajectory ends.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Final

from hil.canopen.eds import load_od
from hil.canopen.emcy import ErrorRegister
from hil.canopen.nmt import NmtState, ResetKind
from hil.canopen.node import EmulatedNode
from hil.canopen.od import start_value
from hil.canopen.sdo_abort import VALUE_RANGE, SdoAbort

from .cia402 import OPTION_INDEX, OptionCodes, PowerStateMachine, State
from .motion import MotionController
from .motion_config import (
    EMCY,
    FOLLOWING_ERROR,
    IP_OVERFLOW,
    IP_UNDERFLOW,
    MOTOR_STUCK,
    OVER_TEMPERATURE,
    OVER_TEMPERATURE_CLEARED,
    POSITION_LIMIT,
    STOP_COMPLETE,
    MotionConfig,
    MotionEvent,
)
from .servo import ServoAxis, ServoParameters

if TYPE_CHECKING:
    from canopen.objectdictionary import ObjectDictionary

    from hil.canopen.clock import BenchClock, Timer
    from hil.canopen.hub import FrameHub
    from hil.canopen.store import ParameterStore

__all__ = [
    "DEVICE_TYPE",
    "DRIVE_OBJECTS",
    "EDS_PATH",
    "FAULTS",
    "STORED_ONLY",
    "DriveObject",
    "ElmoDrive",
    "InjectableFault",
    "default_joint_inertia",
    "elmo_emcy_data",
    "servo_parameters",
]

log = logging.getLogger(__name__)

#: The packaged object dictionary of the drive.
EDS_PATH: Final = Path(__file__).resolve().parent / "data" / "elmo_gold.eds"
#: 0x1000 of a CiA 402 servo drive (SPEC §5); Elmo's own EDS ships 0x192.
DEVICE_TYPE: Final = 0x00020192
DC_LINK_NOMINAL_MV: Final = 48_000
DC_LINK_UNDER_MV: Final = 18_000
DC_LINK_OVER_MV: Final = 62_000

IP_EMCY_CODE: Final = EMCY[IP_UNDERFLOW][0]  # 0xFF02
ELMO_IP_UNDERFLOW: Final = EMCY[IP_UNDERFLOW][1]  # 0x8A
ELMO_IP_OVERFLOW: Final = EMCY[IP_OVERFLOW][1]  # 0xBA

Key = tuple[int, int]
I8, I16, I32, U8, U16, U32 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7


# ====================================================================== object tables


@dataclass(frozen=True, slots=True)
class DriveObject:
    """An object of the device area as the behaviour uses it and the EDS must declare it.

    ``role``: "live" the drive writes it (actual values); "command" a write makes the drive
    act; "setting" a write changes a setting (state machine or motion layer); "reset" read
    when the axis is built (reset node); "stored" kept, no effect (``STORED_ONLY``).
    """

    name: str
    data_type: int
    access: str
    role: str


def _objects() -> dict[Key, DriveObject]:
    t: dict[Key, DriveObject] = {}

    def add(key: Key, name: str, data_type: int, access: str, role: str) -> None:
        t[key] = DriveObject(name, data_type, access, role)

    for key, name, dt in (
        ((0x603F, 0), "error code", U16), ((0x6041, 0), "statusword", U16),
        ((0x6061, 0), "modes of operation display", I8),
        ((0x6062, 0), "position demand value", I32),
        ((0x6063, 0), "position actual internal value", I32),
        ((0x6064, 0), "position actual value", I32),
        ((0x606B, 0), "velocity demand value", I32),
        ((0x606C, 0), "velocity actual value", I32), ((0x6074, 0), "torque demand", I16),
        ((0x6077, 0), "torque actual value", I16), ((0x6078, 0), "current actual value", I16),
        ((0x6079, 0), "DC link circuit voltage", U32),
        ((0x60F4, 0), "following error actual value", I32),
        ((0x60FC, 0), "position demand internal value", I32),
        ((0x60FD, 0), "digital inputs", U32), ((0x2F00, 0), "drive temperature", I16),
    ):
        add(key, name, dt, "ro", "live")
    add((0x6040, 0), "controlword", U16, "rw", "command")
    add((0x60C1, 1), "IP position set-point", I32, "rw", "command")
    add((0x60C1, 2), "IP velocity set-point", I32, "rw", "command")
    for index in OPTION_INDEX:
        add((index, 0), f"option code {index:04X}", I16, "rw", "setting")
    add((0x6060, 0), "modes of operation", I8, "rw", "setting")
    setting_types = {
        (0x607A, 0): I32, (0x60FF, 0): I32, (0x6071, 0): I16, (0x6072, 0): U16,
        (0x6087, 0): U32, (0x6081, 0): U32, (0x607F, 0): U32, (0x6083, 0): U32,
        (0x6084, 0): U32, (0x6085, 0): U32, (0x6067, 0): U32, (0x6068, 0): U16,
        (0x606D, 0): U16, (0x606E, 0): U16, (0x606F, 0): U16, (0x6070, 0): U16,
        (0x6065, 0): U32, (0x6066, 0): U16, (0x607D, 1): I32, (0x607D, 2): I32,
        (0x607C, 0): I32, (0x6098, 0): I8, (0x6099, 1): U32, (0x6099, 2): U32,
        (0x609A, 0): U32, (0x60C0, 0): I16, (0x60C2, 1): U8, (0x60C2, 2): I8,
        (0x605D, 0): I16, (0x2F02, 0): I16, (0x2F06, 0): U16, (0x2F07, 0): U32,
        (0x2F08, 0): U16,
        # motion objects outside MotionConfig: servo limits, IP buffer, thermal model
        (0x6073, 0): U16, (0x6080, 0): U32, (0x60C4, 2): U32, (0x2F01, 0): I16,
        (0x2F03, 0): I16, (0x2F04, 0): U16, (0x2F05, 0): U16,
        # the joint's holding brake: engage / release delay (ms), holding torque (N·m)
        (0x2F10, 0): U16, (0x2F11, 0): U16, (0x2F12, 0): U32,
    }
    for key, dt in setting_types.items():
        if key not in t:
            name = MotionConfig.OD.get(key, f"motion object {key[0]:04X}:{key[1]}")
            add(key, name, dt, "rw", "setting")
    add((0x60C4, 6), "IP buffer clearing", U8, "wo", "setting")
    add((0x6086, 0), "motion profile type (0 only)", I16, "rw", "setting")
    for key, name, dt in (
        ((0x6075, 0), "motor rated current", U32), ((0x6076, 0), "motor rated torque", U32),
        ((0x608F, 1), "encoder increments", U32), ((0x608F, 2), "encoder motor revs", U32),
        ((0x6091, 1), "gear motor revs", U32), ((0x6091, 2), "gear shaft revs", U32),
        ((0x6092, 1), "feed", U32), ((0x6092, 2), "feed shaft revs", U32),
    ):
        add(key, name, dt, "rw", "reset")
    for key, name, dt, access in STORED_ONLY:
        add(key, name, dt, access, "stored")
    return t


STORED_ONLY: Final[tuple[tuple[Key, str, int, str], ...]] = (
    ((0x60B0, 0), "position offset (no offset feed-forward in the model)", I32, "rw"),
    ((0x60B1, 0), "velocity offset (no offset feed-forward in the model)", I32, "rw"),
    ((0x60B2, 0), "torque offset (no offset feed-forward in the model)", I16, "rw"),
    ((0x60C4, 1), "IP maximum buffer size (16, the model's)", U32, "ro"),
    ((0x60C4, 3), "IP buffer organisation (0 = FIFO only, EDS range 0..0)", U8, "rw"),
    ((0x60C4, 4), "IP buffer position (FIFO: unused)", U16, "rw"),
    ((0x60C4, 5), "IP size of data record (8: position + velocity)", U8, "rw"),
    ((0x60F2, 0), "positioning option code (PP acts as 0: relative to the last target)",
     U16, "rw"),
    ((0x6502, 0), "supported drive modes (0x3ED = motion.SUPPORTED_MODES)", U32, "ro"),
)
"""Device objects kept in the dictionary without effect: (key, why, data type, access)."""

#: Every device-area entry (0x2000–0x7FFF, sub 0 of records aside) and its role.
DRIVE_OBJECTS: Final[Mapping[Key, DriveObject]] = _objects()

_LIVE_KEYS: Final = frozenset(k for k, o in DRIVE_OBJECTS.items() if o.role == "live")
#: Objects ServoParameters.from_objects reads (the servo owns them; not via load_objects).
_SERVO_KEYS: Final = frozenset({
    (0x608F, 1), (0x608F, 2), (0x6091, 1), (0x6091, 2), (0x6075, 0), (0x6076, 0),
    (0x6073, 0), (0x6080, 0), (0x2F01, 0), (0x2F03, 0), (0x2F04, 0), (0x2F05, 0),
})
_INT_RANGE: Final = {I8: (-0x80, 0x7F), I16: (-0x8000, 0x7FFF), I32: (-(1 << 31), (1 << 31) - 1),
                     U16: (0, 0xFFFF), U32: (0, 0xFFFFFFFF)}


def servo_parameters(values: Mapping[Key, int]) -> ServoParameters:
    """The servo of an axis whose motor objects hold `values` (kt = 0x6076 / 0x6075)."""
    kt = values.get((0x6076, 0), 0) / max(1, values.get((0x6075, 0), 1))
    physics = {"torque_constant": kt} if kt > 0 else {}
    return ServoParameters.from_objects(values, **physics)


@functools.cache
def default_joint_inertia(eds: Path = EDS_PATH) -> float:
    """The joint-side inertia (kg·m²) of an axis built from `eds`'s defaults with no
    ``servo_params``, as every bench drive is: what the scenario loader's coupling check
    needs before a bench exists (a live drive reports it in ``joint_dynamics``)."""
    od = load_od(eds)
    values = {}
    for index, sub in _SERVO_KEYS:
        if index in od:
            obj = od[index]
            var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
            values[(index, sub)] = int(start_value(var))
    return servo_parameters(values).joint_inertia


@dataclass(frozen=True, slots=True)
class InjectableFault:
    """A drive fault the harness can inject: EMCY code, register bits, how the drive reacts."""

    code: int
    register: int
    immediate: bool  # power stage off at once (no fault reaction ramp)
    persistent: bool  # the condition stays until `clear_fault` (it blocks the fault reset)


FAULTS: Final[Mapping[str, InjectableFault]] = {
    "over_current": InjectableFault(0x8311, ErrorRegister.CURRENT, True, False),
    "short_circuit": InjectableFault(0x2340, ErrorRegister.CURRENT, True, True),
    "under_voltage": InjectableFault(0x3120, ErrorRegister.VOLTAGE, False, True),
    "over_voltage": InjectableFault(0x3310, ErrorRegister.VOLTAGE, False, True),
    "feedback_loss": InjectableFault(0x7300, ErrorRegister.MANUFACTURER, False, True),
}
"""``inject_fault`` names (SPEC §5 codes)."""

#: Motion events that fault the drive: event → (register bits, persistent).
_FAULT_EVENTS: Final[Mapping[str, tuple[int, bool]]] = {
    FOLLOWING_ERROR: (ErrorRegister.PROFILE, False),
    POSITION_LIMIT: (ErrorRegister.PROFILE, False),
    MOTOR_STUCK: (ErrorRegister.MANUFACTURER, False),
    OVER_TEMPERATURE: (ErrorRegister.TEMPERATURE, True),
}


def elmo_emcy_data(elmo_code: int = 0, data: int = 0) -> bytes:
    """The 5 manufacturer bytes of an Elmo EMCY: [3] Elmo error code, [4–7] INTEGER32 data."""
    data = max(-(1 << 31), min((1 << 31) - 1, int(data)))
    return bytes((elmo_code & 0xFF,)) + data.to_bytes(4, "little", signed=True)


Getter = Callable[[], int]
_PubItem = tuple[Key, int, int, Getter]


# ====================================================================== the drive


class ElmoDrive(EmulatedNode):
    """Elmo Gold CAN servo drive, CiA 402 over CiA 301 (see the module docstring).

    Same positional arguments as :class:`EmulatedNode`; ``eds=None`` is the packaged
    ``elmo_gold.eds``. Keywords: ``servo_params`` (default: built from the dictionary by
    ``ServoParameters.from_objects`` at every reset; given, they win over the dictionary's
    motor objects, which are set to match at every reset), ``device_type`` (0x1000),
    ``serial_number`` (0x1018:4), ``tick_us`` (servo tick, module docstring),
    ``joint_angle`` (initial joint angle, rad), ``home_switch`` (raw encoder counts of the
    home switch for homing methods 19–22, None = none fitted).
    """

    device_type: ClassVar[int | None] = DEVICE_TYPE
    identity: ClassVar[Mapping[int, int]] = {1: 0x0000009A, 2: 0x00030923}

    def __init__(
        self,
        eds: str | Path | ObjectDictionary | None,
        node_id: int,
        hub: FrameHub,
        clock: BenchClock,
        store: ParameterStore | None = None,
        name: str | None = None,
        *,
        servo_params: ServoParameters | None = None,
        device_type: int | None = None,
        serial_number: int | None = None,
        tick_us: int = 10_000,
        joint_angle: float = 0.0,
        home_switch: float | None = None,
    ) -> None:
        super().__init__(EDS_PATH if eds is None else eds, node_id, hub, clock, store, name)
        if tick_us < 0:
            raise ValueError("tick_us must be ≥ 0 (0 = no servo tick)")
        self._fixed_params = servo_params
        self._device_type = DEVICE_TYPE if device_type is None else device_type
        self._serial = serial_number
        self._tick_request = tick_us
        self._tick: Timer | None = None
        self._home_switch = home_switch
        self._initial_angle = joint_angle
        self._load_Nm = 0.0
        self._blocked = False
        self._conditions: set[str] = set()  # persistent injected faults present
        self._fault_emcys: set[int] = set()  # EMCY codes of faults, cleared by fault reset
        self._ip_warning: int | None = None  # Elmo code of the active 0xFF02, if any
        self._dc_link_mv = DC_LINK_NOMINAL_MV
        self._in_sdo = False
        self._rpdo_cw: int | None = None
        self._rpdo_ip: int | None = None
        self._last_cw: int | None = None  # controlword fast path (see _controlword)
        self._last_cw_state: State | None = None
        self._pub_dirty = True
        self._sync_pub: tuple[_PubItem, ...] = ()
        self._event_pub: tuple[_PubItem, ...] = ()
        self._published: dict[Key, int] = {}
        self._getters = self._bind_getters()
        self.sm: PowerStateMachine
        self.motion: MotionController
        self._build()

    # ================================================================== harness / plant API

    @property
    def servo(self) -> ServoAxis:
        """The servo model of the axis (rebuilt at reset node)."""
        return self.motion.servo

    @property
    def cia402_state(self) -> State:
        """The CiA 402 power state (``state`` is the NMT state)."""
        return self.sm.state

    @property
    def joint_angle(self) -> float:
        """Gear output angle, rad, at the last servo sub-step (what the plant reads)."""
        return self.motion.servo.joint_angle

    @property
    def joint_velocity(self) -> float:
        """Gear output speed, rad/s, at the last servo sub-step."""
        return self.motion.servo.joint_velocity

    @property
    def joint_torque(self) -> float:
        """Motor torque through the gear, N·m at the joint (the reaction the plant feels)."""
        return self.motion.servo.joint_torque

    def advance(self) -> None:
        """Bring the physics to bench time now (whole sub-steps) and act on its events.

        Powered off (no supply) the joint still moves under its load, held by its brake
        (`power_off` engaged it); the unpowered electronics report no events.
        """
        motion = self.motion
        now = self.clock.now_us
        if now - motion.t_us >= motion.dt_us:
            motion.step(now)
            if motion.events:
                if self.powered:
                    self._handle_events()
                else:
                    motion.pop_events()

    @property
    def joint_free(self) -> bool:
        """No powered loop holds the joint (power stage off): it coasts or is on its brake."""
        servo = self.motion.servo
        return not servo.powered and not servo.blocked

    def joint_dynamics(self) -> tuple[bool, float, float, float, int | None]:
        """(free, inertia kg·m², viscous N·m·s/rad, brake friction N·m, bench µs from which
        the brake holds or None), all at the joint: what the plant's coupling of a free
        joint needs (hil/plant/coupling.py ``JointDynamics``)."""
        servo = self.motion.servo
        p = servo.params
        n2 = p.gear_ratio**2
        brake = self.motion.brake
        since: int | None = None
        if servo.braked:
            friction = servo.brake_torque
        elif brake.commanded_engaged and brake.due_us is not None:
            friction, since = servo.brake_torque, brake.due_us
        else:
            friction = 0.0
        return (self.joint_free, p.joint_inertia, p.viscous_friction * n2, friction, since)

    def carry_joint(self, angle: float, velocity: float) -> None:
        """The plant stepped this free joint with its contact: take its state now."""
        self.advance()
        self.motion.servo.set_joint_state(angle, velocity)

    def set_load_torque(self, joint_Nm: float) -> None:
        """External torque on the joint output, N·m (positive = positive joint direction),
        held from now until the next call (the past sub-steps keep the previous one)."""
        self.advance()
        self._load_Nm = float(joint_Nm)
        self.motion.servo.set_load_torque(self._load_Nm)

    def block_joint(self, on: bool) -> None:
        """Hold the joint output fixed (True), e.g. against an obstacle, or release it."""
        self.advance()
        self._blocked = bool(on)
        self.motion.servo.blocked = self._blocked

    def push_ip(self, position: int, velocity: int | None = None) -> bool:
        """Add an IP data record directly (0x60C1:1 counts, :2 counts/s); False if dropped."""
        self.advance()
        ok = self.motion.push_ip(position, velocity)
        self._after_action()
        return ok

    def inject_fault(self, name: str) -> None:
        """Make fault ``name`` (``FAULTS``) happen now: EMCY, 0x603F, the CiA 402 fault."""
        fault = _fault(name)
        self.advance()
        if fault.persistent:
            self._conditions.add(name)
        self._raise_fault(name, fault)
        self._after_action()

    def clear_fault(self, name: str) -> None:
        """The condition of persistent fault ``name`` is gone (the reset still needs an edge)."""
        fault = _fault(name)
        self._conditions.discard(name)
        self.sm.clear_fault(fault.code)
        if name == "under_voltage":
            self.sm.voltage_present = True
        if name in ("under_voltage", "over_voltage"):
            self._dc_link_mv = DC_LINK_NOMINAL_MV
        self._after_action()

    @property
    def fault_conditions(self) -> frozenset[str]:
        """Persistent injected faults present now."""
        return frozenset(self._conditions)

    # ================================================================== node hooks

    def on_reset(self, kind: ResetKind) -> None:
        """Identity overrides every time; the axis is rebuilt on reset node / power-on."""
        self.od.set(0x1000, 0, self._device_type)
        if self._serial is not None and self.od.has(0x1018, 4):
            self.od.set(0x1018, 4, self._serial)
        self._pub_dirty = True
        if kind is not ResetKind.COMMUNICATION:
            self._build()
        self._start_tick()

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        """Finish the self test after boot; refresh every actual value on state changes."""
        self._pub_dirty = True
        if (
            old is NmtState.INITIALISING
            and new is NmtState.PRE_OPERATIONAL
            and self.sm.state is State.NOT_READY_TO_SWITCH_ON
        ):
            self.sm.self_test_complete()
            for name in sorted(self._conditions):  # still present after the reset
                self._raise_fault(name, FAULTS[name])
            self._apply_drive_state()
        if new is not NmtState.INITIALISING:
            self._publish_all()

    def on_sync(self, counter: int | None) -> None:
        """Physics to the SYNC, IP/CSx sampling, events; the TPDOs' actual values."""
        motion = self.motion
        if self._ip_warning == ELMO_IP_UNDERFLOW:
            self._check_ip_warning()  # records waiting: this SYNC ends the empty spell
        motion.on_sync(self.clock.now_us)
        if motion.events:
            self._handle_events()
        if self._ip_warning == ELMO_IP_OVERFLOW:
            self._check_ip_warning()  # the SYNC took a record: there is room again
        if self._pub_dirty:
            self._rebuild_publish()
        self._publish(self._sync_pub)

    def on_od_read(self, index: int, sub: int) -> None:
        """An SDO upload of an actual value reads it as of now."""
        get = self._getters.get((index, sub))
        if get is not None:
            self.advance()
            self._publish((((index, sub), index, sub, get),))

    def write(self, index: int, sub: int, data: bytes) -> None:
        """SDO download (marks the context: RPDO fields take another path in on_od_write)."""
        self._in_sdo = True
        try:
            super().write(index, sub, data)
        finally:
            self._in_sdo = False

    def on_od_write(self, index: int, sub: int, value: Any) -> None:
        """Route a write to the state machine or the motion layer (module docstring)."""
        if index < 0x2000:
            if 0x1800 <= index < 0x1C00:
                self._pub_dirty = True  # TPDO parameters: what to publish per SYNC
            return
        rpdo = not self._in_sdo
        if index == 0x6040:
            if rpdo:
                self._rpdo_cw = value
            else:
                self._controlword(value)
            return
        if index == 0x60C1 and sub == 1 and rpdo:
            self._rpdo_ip = value
            return
        self._setting(index, sub, value)
        if not rpdo:
            self._after_action()

    def on_rpdo(self, number: int) -> None:
        """After all fields of an RPDO: the IP record, then the controlword."""
        if self._rpdo_ip is not None:
            position, self._rpdo_ip = self._rpdo_ip, None
            self.advance()
            self.motion.push_ip(position)
        if self._rpdo_cw is not None:
            cw, self._rpdo_cw = self._rpdo_cw, None
            self._controlword(cw)
        else:
            self._after_action()

    def on_heartbeat_lost(self, node_id: int) -> None:
        """The master is gone: the CiA 402 abort connection reaction (0x6007)."""
        self.advance()
        self.sm.communication_fault()
        self._apply_drive_state()
        self._after_action()

    def heartbeat_emcy_data(self, node_id: int) -> bytes:
        """EMCY 0x8130 in the Elmo layout: Elmo code 0, data = the lost peer's node id."""
        return elmo_emcy_data(0, node_id)

    def power_off(self) -> None:
        """Unplugged: the node's timers and the servo tick stop; the power stage is off at
        once and the brake engages after its delay (the physics goes on, see `advance`)."""
        self.advance()
        self.motion.set_drive_state(False, False, immediate=True)
        super().power_off()
        if self._tick is not None:
            self._tick.cancel()
            self._tick = None

    # ================================================================== building

    def _build(self) -> None:
        """A new state machine, servo and motion controller from the dictionary now."""
        previous: MotionController | None = getattr(self, "motion", None)
        old = previous.servo if previous is not None else None
        values = self._od_values()
        params = self._params(values)
        now = self.clock.now_us
        t0 = now - now % params.dt_us
        angle = old.joint_angle if old is not None else self._initial_angle
        servo = ServoAxis(params, t_us=t0, joint_angle=angle)
        if old is not None:
            servo.set_position_actual(old.position_actual)  # absolute encoder, homed zero
            servo.temperature = old.temperature
        servo.set_load_torque(self._load_Nm)
        servo.blocked = self._blocked
        motion = MotionController(servo, MotionConfig(), home_switch=self._home_switch)
        motion.load_objects({k: v for k, v in values.items() if k not in _SERVO_KEYS})
        try:
            motion.set_mode(values.get((0x6060, 0), 0))
        except ValueError:
            log.warning("%s: saved mode of operation %s not supported", self.name,
                        values.get((0x6060, 0)))
        options = OptionCodes(**{
            field: values[(index, 0)] for index, field in OPTION_INDEX.items()
            if (index, 0) in values
        })
        self.sm = PowerStateMachine(options)
        self.motion = motion
        self._fault_emcys.clear()
        self._ip_warning = None
        self._rpdo_cw = self._rpdo_ip = None
        self._last_cw = self._last_cw_state = None
        self.sm.voltage_present = "under_voltage" not in self._conditions
        self._published.clear()
        self._pub_dirty = True
        self._tick_us = _tick_period(self._tick_request, params.dt_us)
        if self._tick is not None:  # a new sub-step may need a new tick period
            self._tick.cancel()
            self._tick = None

    def _od_values(self) -> dict[Key, int]:
        keys = set(MotionController.CONFIG_OBJECTS) | _SERVO_KEYS | {(0x6060, 0)}
        keys |= {(index, 0) for index in OPTION_INDEX}
        od = self.od
        return {k: od.get(*k) for k in keys if od.has(*k)}

    def _params(self, values: dict[Key, int]) -> ServoParameters:
        """The explicit parameters (written into the dictionary), else the dictionary's."""
        if self._fixed_params is not None:
            self._write_motor_objects(self._fixed_params)
            return self._fixed_params
        try:
            params = servo_parameters(values)
        except ValueError as exc:
            log.warning("%s: motor objects unusable (%s): EDS defaults", self.name, exc)
            defaults = {k: start_value(self.od.entry(*k)) for k in values}
            params = ServoParameters.from_objects(defaults)
        self.od.set(0x6092, 1, round(params.factor_group().increments_per_joint_rev))
        self.od.set(0x6092, 2, 1)
        return params

    def _write_motor_objects(self, p: ServoParameters) -> None:
        fg = p.factor_group()
        rise = p.heating_resistance * p.thermal_resistance * p.rated_current**2
        for (index, sub), value in {
            (0x6075, 0): p.rated_current_ma, (0x6076, 0): round(p.rated_torque * 1000),
            (0x6073, 0): p.max_current_permille, (0x6080, 0): round(p.max_motor_speed_rpm),
            (0x608F, 1): p.encoder_increments, (0x608F, 2): 1,
            (0x6091, 1): p.gear_motor_revs, (0x6091, 2): p.gear_shaft_revs,
            (0x6092, 1): round(fg.increments_per_joint_rev), (0x6092, 2): 1,
            (0x2F01, 0): round(p.over_temperature), (0x2F03, 0): round(p.ambient_temperature),
            (0x2F04, 0): round(p.thermal_time_constant), (0x2F05, 0): round(rise),
        }.items():
            if self.od.has(index, sub):
                self.od.set(index, sub, value)

    def _start_tick(self) -> None:
        if self._tick is not None or not self._tick_us:
            return
        period = self._tick_us
        now = self.clock.now_us
        first = now - now % period + period
        self._tick = self.clock.call_every(period, self._on_tick, first, name=f"{self.name}-servo")

    def _on_tick(self) -> None:
        motion = self.motion
        if self.clock.now_us - motion.t_us < motion.dt_us:
            return  # a SYNC (or a write) already brought the axis here
        self.advance()
        if self._pub_dirty:
            self._rebuild_publish()
        if self._event_pub:
            self._publish(self._event_pub)

    # ================================================================== actions

    def _controlword(self, cw: int) -> None:
        self.advance()
        sm = self.sm
        if cw == self._last_cw and sm.state is self._last_cw_state:
            # The RPDO repeats the word every SYNC: applied again in the state it led to,
            # it can neither start a transition (the command was decoded there already)
            # nor change a bit the motion layer acts on (no edge).
            self._after_action()
            return
        steps = sm.apply_controlword(cw)
        if 15 in steps:
            self._clear_fault_emcys()
        self._apply_drive_state()
        self.motion.write(0x6040, 0, cw)
        self._last_cw, self._last_cw_state = cw, sm.state
        self._after_action()

    def _setting(self, index: int, sub: int, value: Any) -> None:
        """A non-command write; raises SdoAbort for values the drive refuses."""
        role = DRIVE_OBJECTS.get((index, sub))
        if role is None or role.role in ("stored", "live"):
            return
        try:
            if index in OPTION_INDEX:
                self.sm.set_option(index, value)
                if index != 0x605D:
                    return
            if index == 0x6086:
                if value != 0:
                    raise ValueError("only motion profile type 0 (linear ramp) is supported")
                return
            if index == 0x6092:
                self._check_feed(sub, value)
                return
            if role.role == "reset":
                return  # acts at the next reset node
            self.advance()
            self.motion.write(index, sub, value)
        except ValueError as exc:
            raise SdoAbort(VALUE_RANGE, str(exc)) from None

    def _check_feed(self, sub: int, value: int) -> None:
        other = self.od.get(0x6092, 2 if sub == 1 else 1)
        feed, revs = (value, other) if sub == 1 else (other, value)
        per_rev = self.motion.servo.params.factor_group().increments_per_joint_rev
        if revs <= 0 or feed != per_rev * revs:
            raise ValueError(f"0x6092 must keep the factor group at 1 ({per_rev:.0f} per rev)")

    def _apply_drive_state(self, *, immediate: bool = False) -> None:
        sm = self.sm
        self.motion.set_drive_state(sm.power_stage_on, sm.operation_enabled, sm.required_stop,
                                    immediate=immediate)

    def _after_action(self) -> None:
        """Events of what was just done, then the values event-driven TPDOs watch."""
        if self.motion.events:
            self._handle_events()
        if self._pub_dirty:
            self._rebuild_publish()
        if self._event_pub:
            self._publish(self._event_pub)

    # ================================================================== events and faults

    def _handle_events(self) -> None:
        motion = self.motion
        while motion.events:
            for event in motion.pop_events():
                self._on_event(event)

    def _on_event(self, event: MotionEvent) -> None:
        name = event.name
        if name == STOP_COMPLETE:
            self.sm.stop_complete()
            self._apply_drive_state()
        elif name in _FAULT_EVENTS:
            register, persistent = _FAULT_EVENTS[name]
            code, elmo = EMCY[name]
            self._fault(code, register, elmo_emcy_data(elmo, event.value), persistent=persistent)
        elif name == OVER_TEMPERATURE_CLEARED:
            self.sm.clear_fault(EMCY[OVER_TEMPERATURE][0])
        elif name in (IP_UNDERFLOW, IP_OVERFLOW):
            elmo = EMCY[name][1]
            self._ip_warning = elmo
            self.raise_error(IP_EMCY_CODE, ErrorRegister.MANUFACTURER,
                             elmo_emcy_data(elmo, event.value))

    def _raise_fault(self, name: str, fault: InjectableFault) -> None:
        if name == "under_voltage":
            self.sm.voltage_present = False
            self._dc_link_mv = DC_LINK_UNDER_MV
        elif name == "over_voltage":
            self._dc_link_mv = DC_LINK_OVER_MV
        self._fault(fault.code, fault.register, elmo_emcy_data(), persistent=fault.persistent,
                    immediate=fault.immediate)

    def _fault(self, code: int, register: int, data: bytes, *, persistent: bool = False,
               immediate: bool = False) -> None:
        self.raise_error(code, register, data)
        self._fault_emcys.add(code)
        self.sm.fault(code, persistent=persistent, immediate=immediate)
        self._apply_drive_state(immediate=immediate)

    def _clear_fault_emcys(self) -> None:
        """Transition 15: the faults' errors are gone (0x0000 once nothing else is active)."""
        codes = sorted(self._fault_emcys)
        self._fault_emcys.clear()
        for code in codes:
            self.clear_error(code)

    def _check_ip_warning(self) -> None:
        ip = self.motion.ip
        if self._ip_warning == ELMO_IP_UNDERFLOW:
            over = ip.fill > 0 or not ip.active
        else:
            over = ip.fill < ip.capacity
        if over:
            self._ip_warning = None
            self.clear_error(IP_EMCY_CODE)

    # ================================================================== actual values

    def _bind_getters(self) -> dict[Key, Getter]:
        """How each live object is computed (closures read ``self.motion`` at call time)."""

        def motion_read(index: int) -> Getter:
            return lambda: self.motion.read(index)

        getters: dict[Key, Getter] = {key: motion_read(key[0]) for key in _LIVE_KEYS}
        getters[(0x6041, 0)] = self._statusword
        getters[(0x603F, 0)] = lambda: self.sm.error_code
        getters[(0x6079, 0)] = lambda: self._dc_link_mv
        for key in (0x6074, 0x6077, 0x6078, 0x2F00):  # 16-bit: clamp a wild value
            getters[(key, 0)] = _clamped(getters[(key, 0)], *_INT_RANGE[I16])
        return getters

    def _statusword(self) -> int:
        sm, motion = self.sm, self.motion
        sm.target_reached, sm.internal_limit, sm.mode_bit_12, sm.mode_bit_13 = (
            motion.status_flags())
        sm.warning = motion.warning
        return sm.statusword

    def _rebuild_publish(self) -> None:
        """Which actual values active TPDOs map (per SYNC) and event-driven ones (per tick)."""
        sync: dict[Key, _PubItem] = {}
        event: dict[Key, _PubItem] = {}
        for tpdo in self.tpdos.values():
            if not tpdo.active:
                continue
            for key in tpdo.layout.keys:
                get = self._getters.get(key)
                if get is None:
                    continue
                item = (key, key[0], key[1], get)
                sync[key] = item
                if tpdo.event_driven:
                    event[key] = item
        # the statusword first: its flags are what the others are consistent with
        order = sorted(sync, key=lambda k: (k != (0x6041, 0), k))
        self._sync_pub = tuple(sync[k] for k in order)
        self._event_pub = tuple(event[k] for k in order if k in event)
        self._pub_dirty = False

    def _publish(self, items: tuple[_PubItem, ...]) -> None:
        last = self._published
        for key, index, sub, get in items:
            value = get()
            if last.get(key) != value:
                last[key] = value
                self.od_set_by_device(index, sub, value)

    def _publish_all(self) -> None:
        self.advance()
        self._publish(tuple((k, k[0], k[1], g) for k, g in sorted(self._getters.items())
                            if self.od.has(*k)))


def _fault(name: str) -> InjectableFault:
    try:
        return FAULTS[name]
    except KeyError:
        raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULTS)}") from None


def _tick_period(request_us: int, dt_us: int) -> int:
    """The servo tick rounded up to whole sub-steps (0 stays 0: no tick)."""
    if request_us <= 0:
        return 0
    return -(-request_us // dt_us) * dt_us


def _clamped(get: Getter, low: int, high: int) -> Getter:
    return lambda: max(low, min(high, get()))
