"""The emulated six-axis F/T sensor as a CANopen device: ``FtSensorNode``.

The object dictionary is ``sensor/data/ft_sensor.eds`` (ATI CANopen-over-EtherCAT style
objects, SPEC §5); the signal chain is :mod:`sensor.ft_model`. This module only joins them
to the CiA 301 slave (:class:`hil.canopen.node.EmulatedNode`).

Timing: one sample per SYNC. The node's ``on_sync`` hook runs after synchronous RPDOs are
applied and before synchronous TPDOs are sampled, so each SYNC's TPDOs carry the sample of
that SYNC's bench time, and a tare sent in a synchronous RPDO acts on that very sample.
SYNCs are handled in PRE-OPERATIONAL too, so SDO reads of 0x6000 stay fresh while the
TPDOs are off. Without SYNC nothing is sampled.

Objects (all writes device-side with ``od_set_by_device``, so event-driven TPDOs work):

* 0x6000:1–6 Fx Fy Fz Tx Ty Tz, INTEGER32 counts; N = counts / 0x2021:37,
  N·m = counts / 0x2021:38.
* 0x6010 status, UNSIGNED32 (:class:`sensor.ft_model.Status`): bits 0–5 axis over range
  in this sample, 26 acquisition stalled (``inject_dropout(on, flag_error=True)``),
  27 device fault (``force_error``), 28 filter on, 29 tare active, 30 sensing range
  exceeded, 31 any error (26, 27 or 30). Per sample, not latched.
* 0x6020 sample counter, UNSIGNED32, +1 per sample, 0 after power-on/reset node. It rides
  in TPDO4 with the status so the controller can tell a stale sample (same counter as the
  last cycle) from a fresh one in the same frame that carries the error flags.
* 0x2021 calibration, const, set from :class:`FtSensorParameters` at every reset:
  :2F force unit 2 (N), :30 torque unit 3 (N·m), :31–36 rated range per axis in counts,
  :37 counts per N, :38 counts per N·m. The EDS defaults equal the default parameters;
  a sensor built with other parameters reports its own values (read them by SDO).
* 0x7010:1 control, UNSIGNED32 rw (mappable into RPDO1): bit 0 tare, bit 1 clear tare —
  each acts at the next sample, reads back 1 until then and is cleared by the device when
  done (a handshake a master can poll); bits 4–7 filter selection, 0 off or 1–8 for the
  cut-offs of ``FtSensorParameters.filter_cutoffs_hz`` (default 40 Hz/2^(n−1)), kept.
  Tare and clear together, any reserved bit (2–3, 8–31) or an unknown filter → SDO abort
  0x06090030 (an RPDO carrying such a value is ignored for that field).

Resets: power-on and reset node reset the device (counter, tare, filter state; 0x7010:1
from the EDS default or the saved application set, pending bits dropped); reset
communication leaves it alone. Noise, drift and the fault switches carry on through
resets. ``force_error`` also raises EMCY 0x5000 (device hardware) while it is on.

Threads: call the public methods from the loop thread (``loop.call(...)`` from elsewhere).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from hil.canopen.emcy import ErrorRegister
from hil.canopen.nmt import NmtState, ResetKind
from hil.canopen.node import EmulatedNode
from hil.canopen.sdo_abort import VALUE_RANGE, SdoAbort

from .ft_model import AXES, FtSample, FtSensorModel, FtSensorParameters, Status

if TYPE_CHECKING:
    from hil.canopen.clock import BenchClock
    from hil.canopen.hub import FrameHub
    from hil.canopen.store import ParameterStore

__all__ = [
    "CALIBRATION_INDEX",
    "CONTROL_CLEAR_TARE",
    "CONTROL_FILTER_MASK",
    "CONTROL_FILTER_SHIFT",
    "CONTROL_INDEX",
    "CONTROL_TARE",
    "COUNTER_INDEX",
    "DEVICE_OBJECTS",
    "EDS_PATH",
    "EMCY_DEVICE_FAULT",
    "READING_INDEX",
    "STATUS_INDEX",
    "DeviceObject",
    "FtSensorNode",
    "control_word",
]

#: The packaged object dictionary of the sensor.
EDS_PATH: Final = Path(__file__).resolve().parent / "data" / "ft_sensor.eds"

READING_INDEX: Final = 0x6000
STATUS_INDEX: Final = 0x6010
COUNTER_INDEX: Final = 0x6020
CALIBRATION_INDEX: Final = 0x2021
CONTROL_INDEX: Final = 0x7010
CONTROL_SUB: Final = 1

CAL_FORCE_UNIT: Final = 0x2F
CAL_TORQUE_UNIT: Final = 0x30
CAL_RANGE_FIRST: Final = 0x31  # :31–:36 rated range Fx..Tz in counts
CAL_COUNTS_PER_FORCE: Final = 0x37
CAL_COUNTS_PER_TORQUE: Final = 0x38

CONTROL_TARE: Final = 1 << 0
CONTROL_CLEAR_TARE: Final = 1 << 1
CONTROL_FILTER_SHIFT: Final = 4
CONTROL_FILTER_MASK: Final = 0xF << CONTROL_FILTER_SHIFT
_CONTROL_ACTIONS: Final = CONTROL_TARE | CONTROL_CLEAR_TARE
_CONTROL_DEFINED: Final = _CONTROL_ACTIONS | CONTROL_FILTER_MASK

#: EMCY code while ``force_error`` is on (CiA 301 class 0x5000: device hardware).
EMCY_DEVICE_FAULT: Final = 0x5000

_INTEGER32: Final = 0x0004
_UNSIGNED8: Final = 0x0005
_UNSIGNED32: Final = 0x0007


@dataclass(frozen=True, slots=True)
class DeviceObject:
    """An object of the device area the behaviour reads or writes, as the EDS must declare it."""

    name: str
    data_type: int  # CiA 301 data type code
    access: str  # EDS AccessType
    mappable: bool


def _device_objects() -> dict[tuple[int, int], DeviceObject]:
    objects = {
        (READING_INDEX, k + 1): DeviceObject(axis, _INTEGER32, "ro", True)
        for k, axis in enumerate(AXES)
    }
    objects[(STATUS_INDEX, 0)] = DeviceObject("Status code", _UNSIGNED32, "ro", True)
    objects[(COUNTER_INDEX, 0)] = DeviceObject("Sample counter", _UNSIGNED32, "ro", True)
    objects[(CALIBRATION_INDEX, CAL_FORCE_UNIT)] = DeviceObject(
        "Force unit", _UNSIGNED8, "const", False
    )
    objects[(CALIBRATION_INDEX, CAL_TORQUE_UNIT)] = DeviceObject(
        "Torque unit", _UNSIGNED8, "const", False
    )
    for k, axis in enumerate(AXES):
        objects[(CALIBRATION_INDEX, CAL_RANGE_FIRST + k)] = DeviceObject(
            f"Rated range {axis} (counts)", _UNSIGNED32, "const", False
        )
    objects[(CALIBRATION_INDEX, CAL_COUNTS_PER_FORCE)] = DeviceObject(
        "Counts per force unit", _UNSIGNED32, "const", False
    )
    objects[(CALIBRATION_INDEX, CAL_COUNTS_PER_TORQUE)] = DeviceObject(
        "Counts per torque unit", _UNSIGNED32, "const", False
    )
    objects[(CONTROL_INDEX, CONTROL_SUB)] = DeviceObject("Control 1", _UNSIGNED32, "rw", True)
    return objects


#: Every device-area entry (0x2000–0x7FFF, sub-index 0 of records aside) the node uses.
DEVICE_OBJECTS: Final[Mapping[tuple[int, int], DeviceObject]] = _device_objects()


def control_word(*, tare: bool = False, clear_tare: bool = False, filter_selection: int = 0) -> int:
    """The 0x7010:1 value for a request (a master's helper; no validity checks)."""
    return (
        (CONTROL_TARE if tare else 0)
        | (CONTROL_CLEAR_TARE if clear_tare else 0)
        | (filter_selection << CONTROL_FILTER_SHIFT)
    )


class FtSensorNode(EmulatedNode):
    """Six-axis F/T sensor on a CANopen bus (see the module docstring).

    Same constructor as :class:`EmulatedNode` (``eds=None`` is the packaged
    ``ft_sensor.eds``) plus the sensor's ``ft_params`` (default: FtSensorParameters()).
    """

    def __init__(
        self,
        eds: str | Path | Any | None,
        node_id: int,
        hub: FrameHub,
        clock: BenchClock,
        store: ParameterStore | None = None,
        name: str | None = None,
        *,
        ft_params: FtSensorParameters | None = None,
    ) -> None:
        super().__init__(EDS_PATH if eds is None else eds, node_id, hub, clock, store, name)
        self.model = FtSensorModel(ft_params)
        self._dropout = False
        self._dropout_flagged = False
        self._fault = False
        self._fault_emcy = True
        #: Signal-chain status bits of the sample now in 0x6000 (fault bits come on top).
        self._published_chain = 0

    @property
    def ft_params(self) -> FtSensorParameters:
        """The sensor's parameters (``params`` is the base class's parameter store)."""
        return self.model.params

    # ================================================================== plant / test API

    def set_true_wrench(
        self, fx: float, fy: float, fz: float, tx: float, ty: float, tz: float
    ) -> None:
        """The wrench the sensor feels in its own frame (N, N·m), from the plant or a test."""
        self.model.set_true_wrench((fx, fy, fz, tx, ty, tz))

    def inject_dropout(self, on: bool, *, flag_error: bool = False) -> None:
        """Stop (True) or resume publishing samples.

        While on, the model keeps sampling (so noise and drift stay on their timeline) but
        0x6000 and 0x6020 keep their last values: TPDOs repeat a stale sample with the same
        counter. ``flag_error`` also sets status bits 26 and 31; without it the status is
        frozen too, and only the counter betrays the dropout.
        """
        self._dropout = bool(on)
        self._dropout_flagged = bool(on) and flag_error
        self._publish_status()

    def force_error(self, on: bool, *, emcy: bool = True) -> None:
        """Switch an emulated device fault on or off: status bits 27 and 31 at once, and
        (``emcy``) EMCY 0x5000 while on; the readings go on as before."""
        on = bool(on)
        was = self._fault
        self._fault = on
        if on and not was:
            self._fault_emcy = emcy
            if emcy:
                self.raise_error(EMCY_DEVICE_FAULT, ErrorRegister.GENERIC)
        elif was and not on and self.emcy.is_active(EMCY_DEVICE_FAULT):
            self.clear_error(EMCY_DEVICE_FAULT)
        self._publish_status()

    @property
    def last_sample(self) -> FtSample | None:
        """The model's most recent sample (published or, during a dropout, not)."""
        return self.model.last

    def reading(self) -> tuple[float, ...]:
        """The published 0x6000:1–6 in N and N·m (what a master would compute)."""
        counts = [self.od.get(READING_INDEX, k + 1) for k in range(6)]
        return self.ft_params.to_wrench(counts)

    # ================================================================== hooks

    def on_reset(self, kind: ResetKind) -> None:
        """Device state follows reset node / power-on; calibration is rewritten every time."""
        if kind is not ResetKind.COMMUNICATION:
            self.model.reset()
            control = self.od.get(CONTROL_INDEX, CONTROL_SUB) & ~_CONTROL_ACTIONS
            try:
                self.model.set_filter(
                    (control & CONTROL_FILTER_MASK) >> CONTROL_FILTER_SHIFT
                )
            except ValueError:  # a saved set from a sensor with more filters
                control &= ~CONTROL_FILTER_MASK
            self.od.set(CONTROL_INDEX, CONTROL_SUB, control & _CONTROL_DEFINED)
            self._published_chain = Status.FILTER_ON if self.model.filter_selection else 0
            self._publish_status()
        self._write_calibration()

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        """After boot, a fault that is still switched on is announced again by EMCY."""
        if (
            old is NmtState.INITIALISING
            and new is NmtState.PRE_OPERATIONAL
            and self._fault
            and self._fault_emcy
        ):
            self.raise_error(EMCY_DEVICE_FAULT, ErrorRegister.GENERIC)

    def on_od_write(self, index: int, sub: int, value: Any) -> None:
        """0x7010:1: check the control word, then request tare/clear and select the filter."""
        if (index, sub) != (CONTROL_INDEX, CONTROL_SUB):
            return
        value = int(value)
        if value & ~_CONTROL_DEFINED:
            raise SdoAbort(VALUE_RANGE, f"reserved control bits set: 0x{value:08X}")
        if value & _CONTROL_ACTIONS == _CONTROL_ACTIONS:
            raise SdoAbort(VALUE_RANGE, "tare and clear tare at once")
        selection = (value & CONTROL_FILTER_MASK) >> CONTROL_FILTER_SHIFT
        if selection > len(self.ft_params.filter_cutoffs_hz):
            raise SdoAbort(VALUE_RANGE, f"no low-pass filter {selection}")
        if selection != self.model.filter_selection:
            self.model.set_filter(selection)
        if value & CONTROL_TARE:
            self.model.request_tare()
        elif value & CONTROL_CLEAR_TARE:
            self.model.request_clear_tare()

    def on_sync(self, counter: int | None) -> None:
        """Take this SYNC's sample and publish it (unless a dropout is injected)."""
        sample = self.model.sample(self.clock.now_us)
        if not self._dropout:
            for k, value in enumerate(sample.counts):
                self.od_set_by_device(READING_INDEX, k + 1, value)
            self.od_set_by_device(COUNTER_INDEX, 0, sample.counter)
            self._published_chain = sample.status
            self._publish_status()
        control = self.od.get(CONTROL_INDEX, CONTROL_SUB)
        if control & _CONTROL_ACTIONS:  # the tare request was executed by this sample
            self.od_set_by_device(CONTROL_INDEX, CONTROL_SUB, control & ~_CONTROL_ACTIONS)

    # ================================================================== internals

    def _publish_status(self) -> None:
        """0x6010 = chain bits of the published sample + the live fault bits + bit 31."""
        word = self._published_chain & ~Status.ANY_ERROR
        if self._fault:
            word |= Status.DEVICE_FAULT
        if self._dropout_flagged:
            word |= Status.ACQUISITION_STALLED
        if word & Status.ERRORS:
            word |= Status.ANY_ERROR
        self.od_set_by_device(STATUS_INDEX, 0, word)

    def _write_calibration(self) -> None:
        p = self.ft_params
        values = {
            CAL_FORCE_UNIT: p.force_unit,
            CAL_TORQUE_UNIT: p.torque_unit,
            CAL_COUNTS_PER_FORCE: p.counts_per_force,
            CAL_COUNTS_PER_TORQUE: p.counts_per_torque,
        }
        for k, counts in enumerate(p.range_counts):
            values[CAL_RANGE_FIRST + k] = counts
        for sub, value in values.items():
            self.od.set(CALIBRATION_INDEX, sub, value)
