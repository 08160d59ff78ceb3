"""ElmoDrive as a CANopen device: CiA 402 with a third-party master, IP buffer, faults,
the EDS ↔ behaviour contract, determinism, heartbeat loss, NMT and resets.

The real-time tests use canopen's ``BaseNode402`` (canopen 2.4.1) as the master, so the
drive is checked against someone else's reading of CiA 402; the others run on manual bench
time, where every time can be pinned down exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable
from drive_rig import (
    EMCY_ID,
    MASTER_ID,
    NODE_ID,
    RPDO_IDS,
    SYNC_ID,
    TPDO_IDS,
    ManualDriveRig,
    MasterDriveRig,
    emcys,
    mapping,
    wait_for,
)

from drives.cia402 import OPTION_INDEX, State
from drives.elmo import (
    DEVICE_TYPE,
    DRIVE_OBJECTS,
    EDS_PATH,
    FAULTS,
    STORED_ONLY,
    ElmoDrive,
    elmo_emcy_data,
)
from drives.motion import SUPPORTED_MODES
from hil.canopen.nmt import NmtState
from hil.canopen.sdo_abort import VALUE_RANGE, SdoAbort

EDS_OD = canopen.import_od(str(EDS_PATH), NODE_ID)
W = 40_960  # 0x6065 default, counts
ACC = 819_200  # 0x6083 default, counts/s²
QS_DEC = 4_096_000  # 0x6085 default
FE_TIMEOUT_US = 20_000  # 0x6066 default
DT_US = 5_000  # servo sub-step (ServoParameters.dt_us)
TICK_US = 10_000  # servo tick (ElmoDrive default)


@pytest.fixture
def rig() -> Iterator[ManualDriveRig]:
    r = ManualDriveRig()
    yield r
    r.close()


@pytest.fixture
def master_rig() -> Iterator[MasterDriveRig]:
    r = MasterDriveRig(joint_angle=0.01)
    try:
        r.boot()
        yield r
    finally:
        r.close()


def statuswords(frames: list[Any]) -> list[int]:
    return [m.data[0] | m.data[1] << 8 for m in frames if m.arbitration_id == TPDO_IDS[0]]


# =========================================================================== BaseNode402


def _operational(r: MasterDriveRig) -> Any:
    m = r.master
    m.setup_402_state_machine()
    assert 0x6040 in m.rpdo_pointers and 0x6041 in m.tpdo_values  # the EDS defaults
    m.nmt.state = "OPERATIONAL"
    m.check_statusword(0.5)
    m.check_statusword(0.5)
    return m


def test_base_node_402_reaches_every_state_through_its_setter(master_rig: MasterDriveRig) -> None:
    r = master_rig
    m = _operational(r)
    m.sdo[0x605A].raw = 6  # quick stop ramp, then stay in QUICK STOP ACTIVE (16 allowed)
    path = [
        "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED",
        "SWITCHED ON", "READY TO SWITCH ON", "SWITCH ON DISABLED", "OPERATION ENABLED",
        "READY TO SWITCH ON", "OPERATION ENABLED", "QUICK STOP ACTIVE", "OPERATION ENABLED",
        "QUICK STOP ACTIVE", "SWITCH ON DISABLED",
    ]
    for target in path:
        m.state = target
        assert m.state == target
        drive_state = r.call(lambda: r.node.cia402_state)
        assert drive_state.value == target.lower()
    assert m.is_op_mode_supported("PROFILED POSITION")
    assert not m.is_op_mode_supported("VELOCITY")  # 0x6502 = 0x3ED: no mode 2


def test_base_node_402_with_pdos_it_configured_itself(master_rig: MasterDriveRig) -> None:
    """canopen's own remapping (PdoMap.save) and op_mode through RPDO/TPDO."""
    r = master_rig
    m = r.master
    m.tpdo.read()
    m.rpdo.read()
    tpdo = m.tpdo[2]
    tpdo.clear()
    for index in (0x6041, 0x6061, 0x6064):
        tpdo.add_variable(index)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    rpdo = m.rpdo[2]
    rpdo.clear()
    rpdo.add_variable(0x6060)
    rpdo.trans_type = 255
    rpdo.enabled = True
    rpdo.save()
    m.setup_402_state_machine()
    assert {0x6041, 0x6061, 0x6064} <= set(m.tpdo_pointers)
    assert 0x6060 in m.rpdo_pointers
    m.nmt.state = "OPERATIONAL"
    m.check_statusword(0.5)
    m.state = "OPERATION ENABLED"
    m.op_mode = "PROFILED POSITION"
    assert m.op_mode == "PROFILED POSITION"
    assert m.tpdo_values[0x6061] == 1
    m.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    assert m.tpdo_values[0x6061] == 8
    position = m.tpdo_values[0x6064]
    assert position == r.call(lambda: r.node.servo.position_actual)
    assert m.state == "OPERATION ENABLED"


def test_base_node_402_fault_and_reset_from_fault(master_rig: MasterDriveRig) -> None:
    r = master_rig
    m = _operational(r)
    m.state = "OPERATION ENABLED"
    r.call(lambda: r.node.inject_fault("over_current"))
    wait_for(lambda: any(e.code == 0x8311 for e in m.emcy.log))
    m.check_statusword()
    m.check_statusword()
    assert m.state == "FAULT" and m.is_faulted()
    emcy = next(e for e in m.emcy.log if e.code == 0x8311)
    assert emcy.register & 0x03 == 0x03  # generic + current
    assert emcy.data == elmo_emcy_data(0, 0)  # [3] Elmo code, [4–7] data
    assert m.sdo[0x603F].raw == 0x8311
    m.reset_from_fault()
    assert m.state == "OPERATION ENABLED"
    wait_for(lambda: any(e.code == 0x0000 for e in m.emcy.log))
    assert m.sdo[0x603F].raw == 0


def test_base_node_402_profile_position_move(master_rig: MasterDriveRig) -> None:
    r = master_rig
    m = _operational(r)
    m.state = "OPERATION ENABLED"
    m.op_mode = "PROFILED POSITION"
    start = m.sdo[0x6064].raw
    target = start + 40_960  # 10 motor revs: a 0.45 s triangle at the default 0x6083
    m.sdo[0x607A].raw = target
    m.controlword = 0x0F
    m.controlword = 0x1F  # new set-point
    wait_for(lambda: m.check_statusword() & (1 << 12))  # set-point acknowledge
    m.controlword = 0x0F
    wait_for(lambda: not m.check_statusword() & (1 << 12))
    wait_for(lambda: m.check_statusword() & (1 << 10), timeout=3.0)  # target reached
    assert abs(m.sdo[0x6064].raw - target) <= m.sdo[0x6067].raw
    assert m.state == "OPERATION ENABLED"


@pytest.mark.parametrize(("method", "offset"), [(35, 1000), (37, -500)])
def test_base_node_402_homing_here(
    master_rig: MasterDriveRig, method: int, offset: int
) -> None:
    r = master_rig
    m = _operational(r)
    assert m.sdo[0x6064].raw != offset  # started at joint angle 0.01 rad
    m.sdo[0x6098].raw = method
    m.sdo[0x607C].raw = offset
    assert m.homing(timeout=3)
    assert m.sdo[0x6064].raw == offset
    assert m.op_mode == "HOMING"
    angle = r.call(lambda: r.node.joint_angle)
    assert angle == pytest.approx(0.01, abs=1e-6)  # homing moves the zero, not the joint


# =========================================================================== IP buffer


def _ip_ready(rig: ManualDriveRig) -> None:
    rig.map_pdo(0x1403, [mapping(0x60C1, 1, 32), mapping(0x60C1, 2, 32)], trans_type=255)
    rig.write(0x60C2, 1, 10)  # = the SYNC period of these tests
    rig.write(0x6060, 0, 7)
    rig.enable()
    rig.syncs(2)
    rig.write(0x6040, 0, 0x1F)  # IP enable (bit 4)
    assert rig.read(0x6041) & (1 << 12)  # IP active


def test_ip_overflow_gives_ff02_with_elmo_code_ba(rig: ManualDriveRig) -> None:
    _ip_ready(rig)
    base = rig.read(0x6064)
    out = []
    for k in range(16):
        out += rig.rpdo(4, ((base + 100 * k).to_bytes(4, "little", signed=True)
                            + (0).to_bytes(4, "little")))
    assert emcys(out) == []
    out = rig.rpdo(4, (base + 9999).to_bytes(4, "little", signed=True) + bytes(4))
    assert emcys(out) == [(0xFF02, 0x81, elmo_emcy_data(0xBA, base + 9999))]
    assert rig.node.motion.ip.fill == 16
    out = rig.sync()  # consumes a record: room again, the warning ends
    assert emcys(out) == [(0x0000, 0x00, bytes(5))]
    assert rig.node.cia402_state is State.OPERATION_ENABLED


def test_ip_records_by_sdo_velocity_first(rig: ManualDriveRig) -> None:
    _ip_ready(rig)
    base = rig.read(0x6064)
    rig.write(0x60C1, 2, 1234)
    rig.write(0x60C1, 1, base + 50)
    assert list(rig.node.motion.ip.buffer) == [(base + 50.0, 1234.0)]


def test_ip_underflow_gives_ff02_with_elmo_code_8a_once_per_spell(rig: ManualDriveRig) -> None:
    # synchronous RPDO3 [controlword, IP position]: one record per SYNC, as a Maestro streams
    rig.map_pdo(0x1402, [mapping(0x6040, 0, 16), mapping(0x60C1, 1, 32)], trans_type=1)
    _ip_ready(rig)
    p = rig.read(0x6064)
    out = []
    for _ in range(10):
        p += 400
        out += rig.rpdo(3, (0x1F).to_bytes(2, "little") + p.to_bytes(4, "little", signed=True))
        out += rig.sync()
    assert emcys(out) == []
    assert rig.read(0x6064) == pytest.approx(p - 400, abs=50)  # one period behind
    out = rig.sync()  # nothing pushed while IP is active: the next SYNC finds it empty
    assert emcys(out) == [(0xFF02, 0x81, elmo_emcy_data(0x8A, 0))]
    assert emcys(rig.syncs(3)) == []  # one EMCY per empty spell
    held = rig.read(0x6062)
    assert held == p
    p += 400
    out = rig.rpdo(3, (0x1F).to_bytes(2, "little") + p.to_bytes(4, "little", signed=True))
    out += rig.sync()  # this SYNC takes the record: the empty spell is over
    assert emcys(out) == [(0x0000, 0x00, bytes(5))]
    assert rig.node.cia402_state is State.OPERATION_ENABLED


# =========================================================================== faults


def test_blocked_joint_following_error_and_fault_within_the_derived_bound(
    rig: ManualDriveRig,
) -> None:
    """Blocked joint, PP move from rest: actual stays put, demand = ½·a·t².

    |demand − actual| > 0x6065 from t_c = √(2·W/a) = 316.2 ms on; the monitor sees it at
    the first sub-step after t_c and faults 0x6066 = 20 ms later (sub-step resolution), the
    EMCY leaves at the next servo tick: t_emcy ∈ [t_c + 20 ms, t_c + 20 ms + dt + tick].
    FAULT follows the fault reaction (0x605E = 2: quick-stop ramp 0x6085 from the demand
    speed v = a·t_emcy, no motion to wait for): t_fault − t_emcy ≤ v/0x6085 + dt + tick.
    """
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.syncs(2)
    rig.node.block_joint(True)
    rig.write(0x607A, 0, 10_000_000)
    t0 = rig.node.motion.t_us
    rig.write(0x6040, 0, 0x1F)
    rig.write(0x6040, 0, 0x0F)
    t_emcy = t_fault = None
    found: list[tuple[int, int, bytes]] = []
    clock = rig.loop.clock
    while t_fault is None and clock.now_us - t0 < 1_000_000:
        out = rig.advance(1_000)
        if clock.now_us % 10_000 == 0:
            out += rig.inject(SYNC_ID)
        for msg in out:
            if msg.arbitration_id == EMCY_ID and t_emcy is None:
                t_emcy = round(msg.timestamp * 1e6) - t0
                found = emcys([msg])
        if rig.node.cia402_state is State.FAULT:
            t_fault = clock.now_us - t0
    assert t_emcy is not None and t_fault is not None
    t_c = math.sqrt(2 * W / ACC) * 1e6
    assert t_c + FE_TIMEOUT_US <= t_emcy <= t_c + FE_TIMEOUT_US + DT_US + TICK_US
    v = ACC * t_emcy * 1e-6
    assert t_emcy < t_fault <= t_emcy + v / QS_DEC * 1e6 + DT_US + TICK_US
    (code, register, data), = found
    assert code == 0x8611 and register == 0x21  # generic + profile
    assert data[0] == 0 and int.from_bytes(data[1:5], "little", signed=True) > W
    assert rig.read(0x603F) == 0x8611


def test_the_same_move_unblocked_has_no_following_error(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.write(0x607A, 0, 10_000_000)
    rig.write(0x6040, 0, 0x1F)
    rig.write(0x6040, 0, 0x0F)
    out = rig.syncs(60)
    assert emcys(out) == []
    assert abs(rig.read(0x60F4)) < W / 10
    assert rig.node.cia402_state is State.OPERATION_ENABLED


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_injected_faults(rig: ManualDriveRig, name: str) -> None:
    fault = FAULTS[name]
    rig.enable()
    rig.syncs(2)
    before = len(rig.sent)
    rig.node.inject_fault(name)
    out = rig.sent[before:]
    assert (fault.code, 0x01 | fault.register, elmo_emcy_data()) in emcys(out)
    rig.syncs(20)  # the fault reaction (quick-stop ramp from standstill) is over
    assert rig.node.cia402_state is State.FAULT
    assert rig.read(0x603F) == fault.code
    if name == "under_voltage":
        assert not rig.read(0x6041) & (1 << 4) and rig.read(0x6079) < 48_000
    rig.write(0x6040, 0, 0x00)
    if fault.persistent:
        rig.write(0x6040, 0, 0x80)  # fault reset edge
        assert rig.node.cia402_state is State.FAULT  # the condition is still there
        rig.node.clear_fault(name)
        rig.write(0x6040, 0, 0x00)
    before = len(rig.sent)
    rig.write(0x6040, 0, 0x80)
    out = rig.sent[before:]
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    assert (0x0000, 0x00, bytes(5)) in emcys(out)
    assert rig.read(0x603F) == 0 and rig.read(0x1001) == 0
    assert rig.read(0x6041) & (1 << 4) and rig.read(0x6079) == 48_000


def test_immediate_faults_cut_the_power_stage_others_run_the_reaction(
    rig: ManualDriveRig,
) -> None:
    rig.enable()
    rig.node.inject_fault("over_voltage")  # fault reaction: quick-stop ramp
    assert rig.node.cia402_state is State.FAULT_REACTION_ACTIVE
    assert rig.node.motion.servo.powered
    rig.syncs(2)
    assert rig.node.cia402_state is State.FAULT
    rig.syncs(rig.read(0x2F10) // 10 + 1)  # the loop holds while the brake closes (0x2F10)
    assert not rig.node.motion.servo.powered and rig.node.motion.servo.braked
    rig.node.clear_fault("over_voltage")
    rig.write(0x6040, 0, 0x80)
    rig.enable()
    rig.node.inject_fault("short_circuit")  # off at once, the brake closes later
    assert rig.node.cia402_state is State.FAULT and not rig.node.motion.servo.powered
    assert not rig.node.motion.servo.braked
    with pytest.raises(ValueError, match="known"):
        rig.node.inject_fault("gremlins")


def test_persistent_fault_comes_back_after_reset_node(rig: ManualDriveRig) -> None:
    rig.node.inject_fault("feedback_loss")
    before = len(rig.sent)
    rig.nmt(0x81)
    assert rig.node.cia402_state is State.FAULT
    assert (0x7300, 0x81, bytes(5)) in emcys(rig.sent[before:])


# =========================================================================== heartbeat


def _watch_master(rig: ManualDriveRig, option: int, behaviour: int = 1) -> None:
    rig.write(0x6007, 0, option)
    rig.write(0x1029, 1, behaviour)
    rig.write(0x1016, 1, (MASTER_ID << 16) | 50)  # 50 ms
    rig.inject(0x700 + MASTER_ID, b"\x05")
    rig.enable()
    for _ in range(5):
        rig.advance(20_000)
        rig.inject(0x700 + MASTER_ID, b"\x05")
    assert rig.node.cia402_state is State.OPERATION_ENABLED


@pytest.mark.parametrize(
    ("option", "after"),
    [
        (0, State.OPERATION_ENABLED),
        (1, State.FAULT),
        (2, State.SWITCH_ON_DISABLED),
        (3, State.SWITCH_ON_DISABLED),  # quick stop (0x605A = 2), at rest → 12
    ],
)
def test_master_heartbeat_loss_emcy_8130_and_the_6007_reaction(
    rig: ManualDriveRig, option: int, after: State
) -> None:
    _watch_master(rig, option)
    out = rig.advance(60_000)  # the master falls silent
    assert (0x8130, 0x11, elmo_emcy_data(0, MASTER_ID)) in emcys(out)
    rig.advance(20_000)
    assert rig.node.cia402_state is after
    assert rig.node.state is NmtState.OPERATIONAL  # 0x1029 = 1: no NMT reaction
    if option == 1:
        assert rig.read(0x603F) == 0x8130
        out = rig.inject(0x700 + MASTER_ID, b"\x05")  # heard again: the CiA 301 error ends
        assert emcys(out) == [(0x0000, 0x00, bytes(5))]
        rig.write(0x6040, 0, 0x80)
        assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
        assert rig.read(0x603F) == 0


def test_heartbeat_loss_with_default_1029_also_leaves_operational(rig: ManualDriveRig) -> None:
    _watch_master(rig, 1, behaviour=0)
    rig.advance(60_000)
    assert rig.node.state is NmtState.PRE_OPERATIONAL
    assert rig.node.cia402_state is State.FAULT


# =========================================================================== NMT and resets


def test_nmt_stop_and_pre_operational_do_not_disable_the_drive(rig: ManualDriveRig) -> None:
    rig.enable()
    rig.nmt(0x02)
    rig.advance(100_000)
    assert rig.node.cia402_state is State.OPERATION_ENABLED
    rig.nmt(0x80)
    assert rig.node.cia402_state is State.OPERATION_ENABLED
    assert rig.read(0x6041) & 0x6F == 0x27


def test_reset_node_restarts_the_state_machine_and_keeps_the_position(
    rig: ManualDriveRig,
) -> None:
    rig.write(0x6060, 0, 1)
    rig.write(0x6098, 0, 35)
    rig.write(0x607C, 0, 777)
    rig.enable()
    rig.write(0x6060, 0, 6)
    rig.write(0x6040, 0, 0x1F)  # home here: 0x6064 = 777
    rig.write(0x6040, 0, 0x0F)
    rig.write(0x6060, 0, 1)
    rig.write(0x607A, 0, 5_000)
    rig.write(0x6040, 0, 0x1F)
    rig.syncs(40)
    position, angle = rig.read(0x6064), rig.node.joint_angle
    assert position == pytest.approx(5_000, abs=400)
    before = len(rig.sent)
    rig.nmt(0x81)
    boot = rig.sent[before:]
    assert boot[0].arbitration_id == 0x700 + NODE_ID and bytes(boot[0].data) == b"\x00"
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    assert rig.read(0x6064) == position and rig.node.joint_angle == angle
    assert rig.read(0x6060) == 0 and rig.read(0x607C) == 0  # the EDS defaults again
    assert rig.read(0x6061) == 0


def test_reset_communication_leaves_the_drive_alone(rig: ManualDriveRig) -> None:
    rig.enable()
    rig.nmt(0x82)
    assert rig.node.cia402_state is State.OPERATION_ENABLED


def test_power_cycle_rebuilds_and_the_joint_is_held_while_off(rig: ManualDriveRig) -> None:
    start = rig.node.joint_angle
    rig.node.set_load_torque(500.0)  # switch on disabled: the brake holds this load
    rig.advance(200_000)
    assert rig.node.joint_angle == start
    rig.node.set_load_torque(6000.0)  # beyond the 4000 N·m holding torque: it slips
    rig.advance(200_000)
    moving = rig.node.joint_angle
    assert moving > start
    rig.node.set_load_torque(500.0)
    rig.advance(200_000)  # the slip stops again under the holding torque
    held = rig.node.joint_angle
    rig.node.power_off()
    rig.advance(500_000)
    assert rig.node.joint_angle == held  # the brake holds it unpowered as well
    rig.node.power_on()
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    assert rig.node.joint_angle == pytest.approx(held, abs=1e-12)


def test_device_type_is_a_constructor_option() -> None:
    r = ManualDriveRig()
    assert r.read(0x1000) == DEVICE_TYPE == 0x00020192
    r.close()
    r = ManualDriveRig(device_type=0x192, serial_number=42)
    assert r.read(0x1000) == 0x192 and r.read(0x1018, 4) == 42
    r.nmt(0x82)
    assert r.read(0x1000) == 0x192
    assert (r.read(0x1018, 1), r.read(0x1018, 2)) == (0x9A, 0x00030923)
    r.close()


def test_a_repeated_controlword_is_idempotent_until_an_automatic_transition(
    rig: ManualDriveRig,
) -> None:
    """A streaming RPDO repeats the controlword; drives/cia402.py decodes a command when it
    is applied, so a repeat after an automatic transition acts again (and only then)."""
    def cw(word: int) -> None:
        rig.rpdo(1, word.to_bytes(2, "little"))

    cw(0x06)
    cw(0x0F)
    for _ in range(5):
        cw(0x0F)
        rig.sync()
    assert rig.node.cia402_state is State.OPERATION_ENABLED
    cw(0x02)  # quick stop, 0x605A = 2: at rest, straight on to SWITCH ON DISABLED
    rig.sync()
    cw(0x02)
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    cw(0x06)
    cw(0x06)
    assert rig.node.cia402_state is State.READY_TO_SWITCH_ON
    rig.write(0x6007, 0, 2)
    rig.node.on_heartbeat_lost(MASTER_ID)  # 0x6007 = 2: as a "disable voltage"
    assert rig.node.cia402_state is State.SWITCH_ON_DISABLED
    cw(0x06)  # the same word as before, in a new state: decoded again
    assert rig.node.cia402_state is State.READY_TO_SWITCH_ON


# =========================================================================== time and plant


def test_moves_between_syncs_and_without_any_sync(rig: ManualDriveRig) -> None:
    """`hil device elmo` commanded by SDO in PP: the servo tick moves it."""
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.write(0x607A, 0, 40_960)
    rig.write(0x6040, 0, 0x1F)
    rig.write(0x6040, 0, 0x0F)
    rig.advance(250_000)
    halfway = rig.read(0x6064)
    assert 5_000 < halfway < 40_000
    rig.advance(500_000)
    assert rig.read(0x6064) == pytest.approx(40_960, abs=400)
    assert rig.read(0x6041) & (1 << 10)


def test_statusword_tpdo_carries_the_mode_bits(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.write(0x607A, 0, 4_096)
    rig.write(0x6040, 0, 0x1F)
    words = statuswords(rig.sync())
    assert words[-1] & 0x106F == 0x1027  # operation enabled + set-point acknowledge
    rig.write(0x6040, 0, 0x0F)
    words = statuswords(rig.syncs(50))
    assert words[-1] & 0x146F == 0x0427  # target reached, acknowledge cleared


def test_joint_angle_and_counts_agree(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.write(0x607A, 0, 65_536_000 // 360)  # one degree at the joint
    rig.write(0x6040, 0, 0x1F)
    rig.syncs(150)
    assert math.degrees(rig.node.joint_angle) == pytest.approx(1.0, abs=0.01)
    assert rig.node.joint_velocity == pytest.approx(0.0, abs=1e-4)


# =========================================================================== EDS ↔ behaviour


def _eds_var(index: int, sub: int) -> ODVariable:
    obj = EDS_OD[index]
    return obj if isinstance(obj, ODVariable) else obj[sub]


def _eds_device_keys() -> list[tuple[int, int]]:
    keys = []
    for index, obj in EDS_OD.items():
        if not isinstance(index, int) or not (0x2000 <= index <= 0x67FF):
            continue
        if isinstance(obj, ODVariable):
            keys.append((index, 0))
        else:
            keys += [(index, s) for s in obj.subindices if s != 0]
    return sorted(keys)


@pytest.mark.parametrize("key", sorted(DRIVE_OBJECTS), ids=lambda k: f"{k[0]:04X}sub{k[1]}")
def test_every_object_the_behaviour_uses_is_in_the_eds(key: tuple[int, int]) -> None:
    obj = DRIVE_OBJECTS[key]
    var = _eds_var(*key)
    assert var.data_type == obj.data_type, obj.name
    assert var.access_type == obj.access, obj.name
    if obj.role in ("live", "command"):
        assert var.pdo_mappable, obj.name


def test_every_eds_device_object_is_handled_by_the_behaviour() -> None:
    missing = [f"{i:04X}:{s}" for i, s in _eds_device_keys() if (i, s) not in DRIVE_OBJECTS]
    assert missing == []
    assert {k for k, *_ in STORED_ONLY} <= set(DRIVE_OBJECTS)


def test_supported_modes_object_matches_the_motion_layer() -> None:
    modes = EDS_OD[0x6502].default
    assert {m for m in range(1, 33) if modes >> (m - 1) & 1} == set(SUPPORTED_MODES) - {0}


def _record_od(node: ElmoDrive) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
    """Device-area keys the drive reads and writes device-side (od.get / od.set)."""
    reads: set[tuple[int, int]] = set()
    writes: set[tuple[int, int]] = set()
    od = node.od
    get, put = od.get, od.set

    def rec_get(index: int, sub: int = 0) -> Any:
        if index >= 0x2000:
            reads.add((index, sub))
        return get(index, sub)

    def rec_set(index: int, sub: int, value: Any) -> None:
        if index >= 0x2000:
            writes.add((index, sub))
        put(index, sub, value)

    od.get = rec_get  # type: ignore[method-assign]
    od.set = rec_set  # type: ignore[method-assign]
    return reads, writes


def test_objects_touched_in_a_busy_scenario_are_declared(rig: ManualDriveRig) -> None:
    reads, writes = _record_od(rig.node)
    rig.map_pdo(0x1802, [mapping(0x6064, 0, 32), mapping(0x606C, 0, 32)], trans_type=1)
    rig.map_pdo(0x1803, [mapping(0x60F4, 0, 32), mapping(0x6077, 0, 16),
                         mapping(0x603F, 0, 16)], trans_type=254)
    for mode in (1, 3, 6, 7, 8, 4, 10, 9):
        rig.write(0x6060, 0, mode)
        rig.enable()
        rig.write(0x6040, 0, 0x1F)
        rig.syncs(3)
    for key in sorted(DRIVE_OBJECTS):
        if DRIVE_OBJECTS[key].access != "wo":
            rig.read(*key)
    rig.node.inject_fault("under_voltage")
    rig.node.clear_fault("under_voltage")
    rig.nmt(0x81)
    rig.syncs(2)
    assert reads | writes <= set(DRIVE_OBJECTS)
    roles = {DRIVE_OBJECTS[k].role for k in writes}
    assert roles <= {"live", "reset"}, sorted(writes)
    live = {k for k, o in DRIVE_OBJECTS.items() if o.role == "live"}
    assert live <= writes  # every actual value is really produced


def _new_value(key: tuple[int, int]) -> int:
    var = _eds_var(*key)
    default = int(var.default)
    for candidate in (default + 3, default - 3, default + 1, default - 1, 1, 0):
        inside = (var.min is None or candidate >= var.min) and (
            var.max is None or candidate <= var.max)
        if inside and candidate != default:
            return candidate
    raise AssertionError(key)


SETTINGS = sorted(k for k, o in DRIVE_OBJECTS.items()
                  if o.role == "setting" and k not in ((0x6060, 0), (0x6086, 0), (0x60C4, 6)))


@pytest.mark.parametrize("key", SETTINGS, ids=lambda k: f"{k[0]:04X}sub{k[1]}")
def test_every_setting_written_by_sdo_reaches_the_behaviour(
    rig: ManualDriveRig, key: tuple[int, int]
) -> None:
    value = _new_value(key)
    if key in ((0x6073, 0), (0x6080, 0)):
        value = _eds_var(*key).default // 2
    rig.write(*key, value)
    index, sub = key
    if index in OPTION_INDEX:
        assert getattr(rig.node.sm.options, OPTION_INDEX[index]) == value
    if index in (0x2F01, 0x2F03, 0x2F04, 0x2F05):
        servo = rig.node.servo
        got = {0x2F01: servo.over_temperature_threshold, 0x2F03: servo._amb,
               0x2F04: servo._tau_th, 0x2F05: servo._heat * servo.params.rated_current**2}
        assert got[index] == pytest.approx(value)
    elif index not in OPTION_INDEX or index == 0x605D:
        assert rig.node.motion.read(index, sub) == value
    assert rig.read(*key) == value


def test_refused_settings_abort_with_value_range(rig: ManualDriveRig) -> None:
    for key, value in (((0x6060, 0), 2), ((0x6086, 0), 1), ((0x60C4, 2), 0),
                       ((0x6092, 1), 1_000)):
        with pytest.raises(SdoAbort) as err:
            rig.write(*key, value)
        assert err.value.code == VALUE_RANGE, key
    rig.write(0x6092, 1, 65_536_000)  # factor group 1 stays accepted


def test_ip_buffer_clearing_and_mode_objects(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 7)
    rig.write(0x60C1, 1, 10)
    assert rig.node.motion.ip.fill == 1
    rig.write(0x60C4, 6, 0)
    assert rig.node.motion.ip.fill == 0 and not rig.node.motion.ip.access
    rig.write(0x60C4, 6, 1)
    assert rig.read(0x6061) == 7


def test_stored_only_objects_keep_their_value_and_change_nothing(rig: ManualDriveRig) -> None:
    rig.enable()
    rig.syncs(2)
    before = (rig.node.cia402_state, rig.read(0x6041), rig.read(0x6064))
    for key, _why, _dt, access in STORED_ONLY:
        if access == "rw":
            value = _new_value(key) if key != (0x60C4, 3) else 0
            rig.write(*key, value)
            assert rig.read(*key) == value
    rig.syncs(2)
    assert (rig.node.cia402_state, rig.read(0x6041), rig.read(0x6064)) == before


def test_live_objects_read_by_sdo_are_the_behaviours_values(rig: ManualDriveRig) -> None:
    rig.write(0x6060, 0, 1)
    rig.enable()
    rig.write(0x607A, 0, 100_000)
    rig.write(0x6040, 0, 0x1F)
    rig.advance(123_000)  # between SYNCs, off the tick grid
    motion = rig.node.motion
    for key, obj in DRIVE_OBJECTS.items():
        if obj.role != "live":
            continue
        value = rig.read(*key)
        if key == (0x6041, 0):
            assert value == rig.node.sm.statusword
        elif key == (0x603F, 0):
            assert value == rig.node.sm.error_code
        elif key == (0x6079, 0):
            assert value == 48_000
        else:
            assert value == motion.read(*key), obj.name
    assert motion.t_us == 120_000  # the last sub-step before "now"


# =========================================================================== determinism


def _scenario(rig: ManualDriveRig) -> list[tuple[int, bytes, float]]:
    rig.map_pdo(0x1802, [mapping(0x6064, 0, 32), mapping(0x60F4, 0, 32)], trans_type=1)
    rig.map_pdo(0x1401, [mapping(0x6040, 0, 16), mapping(0x607A, 0, 32)], trans_type=1)
    rig.map_pdo(0x1403, [mapping(0x60C1, 1, 32), mapping(0x60C1, 2, 32)], trans_type=255)
    rig.write(0x1017, 0, 30)
    rig.write(0x60C2, 1, 0)  # follow the SYNC interval
    rig.write(0x6060, 0, 8)
    rig.node.set_load_torque(-800.0)
    for cw in (0x06, 0x07, 0x0F):
        rig.rpdo(1, cw.to_bytes(2, "little"))
        rig.sync(50_000)
    target = 0
    for k in range(40):  # CSP stream through a synchronous RPDO
        target += 3_000 + 50 * k
        rig.rpdo(2, (0x0F).to_bytes(2, "little") + target.to_bytes(4, "little", signed=True))
        rig.sync(50_000)
    rig.write(0x6060, 0, 7)
    rig.sync(50_000)
    rig.rpdo(1, (0x1F).to_bytes(2, "little"))
    for k in range(17):  # a burst into the IP buffer: overflow
        rig.rpdo(4, (target + k).to_bytes(4, "little", signed=True) + bytes(4))
    rig.syncs(20, 50_000)  # underflow once it runs dry
    rig.node.block_joint(True)
    rig.rpdo(1, (0x0F).to_bytes(2, "little"))
    rig.write(0x6060, 0, 1)
    rig.write(0x607A, 0, target + 10_000_000)
    rig.rpdo(1, (0x1F).to_bytes(2, "little"))
    rig.syncs(20, 50_000)  # following error, fault
    return [(m.arbitration_id, bytes(m.data), m.timestamp) for m in rig.sent]


def test_same_frames_in_give_the_same_frames_out() -> None:
    runs = []
    for _ in range(2):
        rig = ManualDriveRig(tag="det")
        runs.append(_scenario(rig))
        assert rig.node.cia402_state is State.FAULT
        rig.close()
    first, second = runs
    codes = {c for c, _r, _d in emcys_from(first)}
    assert {0x8611, 0xFF02, 0x0000} <= codes
    assert len(first) > 200
    assert first == second


def emcys_from(frames: list[tuple[int, bytes, float]]) -> list[tuple[int, int, bytes]]:
    return [(d[0] | d[1] << 8, d[2], d[3:]) for i, d, _t in frames if i == EMCY_ID]


# =========================================================================== cost


def test_a_lockstep_cycle_is_cheap(rig: ManualDriveRig) -> None:
    """Loose guard (the measured figure is in the report): CSP at a 50 ms SYNC."""
    rig.map_pdo(0x1802, [mapping(0x6064, 0, 32), mapping(0x606C, 0, 32)], trans_type=1)
    rig.map_pdo(0x1401, [mapping(0x6040, 0, 16), mapping(0x607A, 0, 32)], trans_type=1)
    rig.write(0x60C2, 1, 50)
    rig.write(0x6060, 0, 8)
    rig.enable()
    clock = rig.loop.clock
    hub = rig.hub
    data = [(0x0F).to_bytes(2, "little") + (k * 2_000).to_bytes(4, "little") for k in range(400)]
    msgs = [can.Message(arbitration_id=RPDO_IDS[1], data=d, is_extended_id=False) for d in data]
    sync = can.Message(arbitration_id=SYNC_ID, is_extended_id=False)
    t0 = time.perf_counter()
    for msg in msgs:
        clock.advance_to(clock.now_us + 50_000)
        hub.receive(msg)
        hub.receive(sync)
    per_cycle_us = (time.perf_counter() - t0) / len(msgs) * 1e6
    assert rig.node.cia402_state is State.OPERATION_ENABLED
    assert rig.read(0x6064) == pytest.approx(399 * 2_000, abs=2_000)
    assert per_cycle_us < 1_000, per_cycle_us
