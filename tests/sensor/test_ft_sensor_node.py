"""FtSensorNode on the bus: samples per SYNC, TPDOs, control word, faults, resets, e2e."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator

import can
import pytest
from canopen.sdo.exceptions import SdoAbortedError
from ft_rig import EMCY_ID, NODE_ID, SYNC_ID, TPDO_IDS, ManualFtRig, MasterFtRig, wait_for

from hil.canopen.sdo_abort import READ_ONLY, VALUE_RANGE, SdoAbort
from sensor.ft_model import FtSensorParameters, Status
from sensor.ft_sensor import (
    CONTROL_INDEX,
    COUNTER_INDEX,
    DEVICE_OBJECTS,
    EMCY_DEVICE_FAULT,
    READING_INDEX,
    STATUS_INDEX,
    FtSensorNode,
    control_word,
)

IDEAL = FtSensorParameters.ideal()
WRENCH = (12.5, -30.25, 1200.0, 45.5, -80.0, 3.125)


def decode(frames: list[can.Message]) -> tuple[tuple[int, ...], int, int]:
    """(six counts, status, counter) from one SYNC's four TPDOs, checking their order."""
    tpdos = [m for m in frames if m.arbitration_id in TPDO_IDS]
    assert [m.arbitration_id for m in tpdos] == list(TPDO_IDS)
    counts = sum((struct.unpack("<ii", bytes(m.data)) for m in tpdos[:3]), ())
    status, counter = struct.unpack("<II", bytes(tpdos[3].data))
    return counts, status, counter


@pytest.fixture
def rig() -> Iterator[ManualFtRig]:
    r = ManualFtRig(IDEAL, tag="node")
    yield r
    r.close()


# -- sampling and TPDOs -------------------------------------------------------------------------


def test_every_sync_gives_one_coherent_sample_in_four_tpdos(rig: ManualFtRig) -> None:
    rig.node.set_true_wrench(*WRENCH)
    for k in range(1, 6):
        counts, status, counter = decode(rig.sync())
        assert counter == k
        assert counts == IDEAL.to_counts(WRENCH)
        assert status == 0
    assert rig.node.reading() == pytest.approx(WRENCH, abs=0.5e-4)


def test_tpdos_carry_the_sample_of_their_own_sync(rig: ManualFtRig) -> None:
    for k in range(1, 4):
        rig.node.set_true_wrench(100.0 * k, 0, 0, 0, 0, 0)
        counts, _, counter = decode(rig.sync())
        assert (counts[0], counter) == (1_000_000 * k, k)
        assert rig.node.last_sample is not None
        assert rig.node.last_sample.t_us == rig.loop.clock.now_us


def test_pre_operational_samples_but_sends_no_tpdo() -> None:
    r = ManualFtRig(IDEAL, tag="preop", boot=False)
    try:
        r.node.power_on()
        assert r.read(COUNTER_INDEX) == 0  # no sample yet
        r.node.set_true_wrench(*WRENCH)
        assert [m for m in r.sync() if m.arbitration_id in TPDO_IDS] == []
        assert r.read(COUNTER_INDEX) == 1
        assert r.read(READING_INDEX, 3) == 12_000_000
        r.nmt(0x02)  # STOPPED: no SYNC handling at all
        r.sync()
        r.nmt(0x80)
        assert r.read(COUNTER_INDEX) == 1
    finally:
        r.close()


def test_saturation_shows_in_the_status_tpdo(rig: ManualFtRig) -> None:
    rig.node.set_true_wrench(0, 0, 4000.0, 0, 0, 0)  # exactly the Fz range
    counts, status, _ = decode(rig.sync())
    assert (counts[2], status) == (40_000_000, 0)
    rig.node.set_true_wrench(0, 0, 4000.001, 0, 0, -1000.5)
    counts, status, _ = decode(rig.sync())
    assert counts[2] == 40_000_000 and counts[5] == -10_000_000
    assert status == (1 << 2) | (1 << 5) | Status.RANGE_EXCEEDED | Status.ANY_ERROR


# -- control word 0x7010:1 ---------------------------------------------------------------------


def test_tare_over_sdo_is_a_handshake_and_zeroes_that_sample() -> None:
    r = ManualFtRig(FtSensorParameters.ideal(bias_offset=(4, -3, 8, 0.4, -0.3, 0.2)), tag="tare")
    try:
        r.node.set_true_wrench(*WRENCH)
        r.sync()
        r.write(CONTROL_INDEX, 1, control_word(tare=True))
        assert r.read(CONTROL_INDEX, 1) == 1  # pending until the next sample
        counts, status, _ = decode(r.sync())
        assert counts == (0,) * 6 and status == Status.TARE_ACTIVE
        assert r.read(CONTROL_INDEX, 1) == 0  # done
        r.node.set_true_wrench(*(v + 1.0 for v in WRENCH))
        counts, _, _ = decode(r.sync())
        assert counts == (10_000,) * 6
        r.write(CONTROL_INDEX, 1, control_word(clear_tare=True))
        counts, status, _ = decode(r.sync())
        assert status == 0 and r.read(CONTROL_INDEX, 1) == 0
        assert counts[2] == 12_090_000  # 1201 N + 8 N offset
    finally:
        r.close()


def test_filter_selection_is_kept_and_flagged(rig: ManualFtRig) -> None:
    rig.sync()
    rig.write(CONTROL_INDEX, 1, control_word(filter_selection=3))
    assert rig.read(CONTROL_INDEX, 1) == 0x30
    assert decode(rig.sync())[1] == Status.FILTER_ON  # starts at its input (0)
    rig.node.set_true_wrench(100.0, 0, 0, 0, 0, 0)
    counts, status, _ = decode(rig.sync())  # 10 ms at a 10 Hz cut-off
    assert status == Status.FILTER_ON
    assert counts[0] == round(1_000_000 * (1 - math.exp(-0.010 * 2 * math.pi * 10.0)))
    assert rig.read(CONTROL_INDEX, 1) == 0x30
    rig.write(CONTROL_INDEX, 1, control_word(filter_selection=0))
    counts, status, _ = decode(rig.sync())
    assert (counts[0], status) == (1_000_000, 0)


@pytest.mark.parametrize(
    "value",
    [
        control_word(tare=True, clear_tare=True),
        1 << 2,
        1 << 3,
        1 << 8,
        1 << 31,
        control_word(filter_selection=9),
        control_word(filter_selection=15),
    ],
)
def test_invalid_control_values_are_refused_and_change_nothing(
    rig: ManualFtRig, value: int
) -> None:
    rig.write(CONTROL_INDEX, 1, control_word(filter_selection=2))
    with pytest.raises(SdoAbort) as err:
        rig.write(CONTROL_INDEX, 1, value)
    assert err.value.code == VALUE_RANGE
    assert rig.read(CONTROL_INDEX, 1) == 0x20
    assert rig.node.model.filter_selection == 2 and not rig.node.model.tare_pending


def test_calibration_is_read_only_and_follows_the_parameters() -> None:
    params = FtSensorParameters.ideal(
        rated_range=(500, 500, 900, 20, 20, 20), counts_per_force=1_000_000,
        counts_per_torque=100_000,
    )
    r = ManualFtRig(params, tag="cal")
    try:
        assert (r.read(0x2021, 0x2F), r.read(0x2021, 0x30)) == (2, 3)
        assert (r.read(0x2021, 0x37), r.read(0x2021, 0x38)) == (1_000_000, 100_000)
        assert [r.read(0x2021, 0x31 + k) for k in range(6)] == [
            500_000_000, 500_000_000, 900_000_000, 2_000_000, 2_000_000, 2_000_000,
        ]
        for sub in (0x2F, 0x37, 0x31):
            with pytest.raises(SdoAbort) as err:
                r.write(0x2021, sub, 1)
            assert err.value.code == READ_ONLY
        for index, sub in ((READING_INDEX, 1), (STATUS_INDEX, 0), (COUNTER_INDEX, 0)):
            with pytest.raises(SdoAbort) as err:
                r.write(index, sub, 0)
            assert err.value.code == READ_ONLY
    finally:
        r.close()


def test_synchronous_rpdo_tare_acts_on_the_same_sync(rig: ManualFtRig) -> None:
    rig.write(0x1400, 2, 0)  # RPDO1 synchronous (while invalid)
    rig.write(0x1400, 1, 0x200 + NODE_ID)  # valid
    rig.node.set_true_wrench(*WRENCH)
    rig.sync()
    rig.inject(0x200 + NODE_ID, struct.pack("<I", control_word(tare=True)))
    assert not rig.node.model.tare_pending  # buffered until the SYNC
    counts, status, _ = decode(rig.sync())
    assert counts == (0,) * 6 and status == Status.TARE_ACTIVE
    assert rig.read(CONTROL_INDEX, 1) == 0
    rig.inject(0x200 + NODE_ID, struct.pack("<I", 0xFFFFFFFF))  # refused field: ignored
    rig.sync()
    assert rig.read(CONTROL_INDEX, 1) == 0


# -- faults ------------------------------------------------------------------------------------


def test_dropout_repeats_a_stale_sample_and_can_flag_it(rig: ManualFtRig) -> None:
    rig.node.set_true_wrench(*WRENCH)
    before = decode(rig.sync())
    rig.node.inject_dropout(True)
    rig.node.set_true_wrench(0, 0, 0, 0, 0, 0)
    assert decode(rig.sync()) == before == decode(rig.sync())  # same counter: stale
    rig.node.inject_dropout(True, flag_error=True)
    counts, status, counter = decode(rig.sync())
    assert (counts, counter) == before[::2]
    assert status == Status.ACQUISITION_STALLED | Status.ANY_ERROR
    rig.node.inject_dropout(False)
    counts, status, counter = decode(rig.sync())
    assert (counts, status) == ((0,) * 6, 0)
    assert counter == before[2] + 4  # the sensor kept sampling: the gap shows


def test_force_error_sets_status_at_once_and_sends_emcy(rig: ManualFtRig) -> None:
    rig.sync()
    before = len(rig.sent)
    rig.node.force_error(True)
    out = rig.sent[before:]
    assert [m.arbitration_id for m in out] == [EMCY_ID]
    assert bytes(out[0].data[:3]) == bytes((0x00, 0x50, 0x01))
    assert rig.read(STATUS_INDEX) == Status.DEVICE_FAULT | Status.ANY_ERROR
    _, status, _ = decode(rig.sync())
    assert status == Status.DEVICE_FAULT | Status.ANY_ERROR
    assert rig.node.reading() == (0.0,) * 6  # readings go on
    before = len(rig.sent)
    rig.node.force_error(True)  # already on: nothing new
    assert rig.sent[before:] == []
    rig.node.force_error(False)
    assert [bytes(m.data[:2]) for m in rig.sent[before:]] == [b"\x00\x00"]  # error reset
    assert rig.read(STATUS_INDEX) == 0
    rig.node.force_error(True, emcy=False)
    assert rig.read(STATUS_INDEX) & Status.DEVICE_FAULT
    assert EMCY_DEVICE_FAULT not in rig.node.active_errors


# -- resets ------------------------------------------------------------------------------------


def test_reset_node_resets_the_device_but_keeps_saved_filter(rig: ManualFtRig) -> None:
    rig.node.set_true_wrench(*WRENCH)
    for _ in range(3):
        rig.sync()
    rig.write(CONTROL_INDEX, 1, control_word(tare=True, filter_selection=5))
    rig.write(0x1010, 3, 0x65766173)  # save application parameters (0x7010:1 = 0x51)
    rig.sync()
    assert rig.node.model.tare_offset is not None
    rig.nmt(0x81)  # reset node
    assert rig.read(COUNTER_INDEX) == 0 and rig.read(READING_INDEX, 3) == 0
    assert rig.read(CONTROL_INDEX, 1) == 0x50  # saved filter, pending tare dropped
    assert rig.read(STATUS_INDEX) == Status.FILTER_ON
    assert rig.node.model.filter_selection == 5 and rig.node.model.tare_offset is None
    assert rig.read(0x2021, 0x37) == 10_000
    rig.nmt(0x01)
    _, status, counter = decode(rig.sync())
    assert (status, counter) == (Status.FILTER_ON, 1)


def test_reset_communication_leaves_the_device_alone(rig: ManualFtRig) -> None:
    rig.write(CONTROL_INDEX, 1, control_word(filter_selection=1))
    rig.sync()
    rig.nmt(0x82)
    assert rig.read(COUNTER_INDEX) == 1 and rig.read(CONTROL_INDEX, 1) == 0x10
    rig.nmt(0x01)
    assert decode(rig.sync())[2] == 2


def test_a_fault_left_on_is_announced_again_after_a_power_cycle(rig: ManualFtRig) -> None:
    rig.node.force_error(True)
    before = len(rig.sent)
    rig.node.power_cycle()
    ids = [m.arbitration_id for m in rig.sent[before:]]
    assert ids == [0x700 + NODE_ID, EMCY_ID]  # boot-up first, then the EMCY
    assert rig.read(STATUS_INDEX) == Status.DEVICE_FAULT | Status.ANY_ERROR


# -- the behaviour uses exactly the EDS's device objects ---------------------------------------


def test_behaviour_writes_and_handles_every_device_object() -> None:
    written: set[tuple[int, int]] = set()
    handled: set[tuple[int, int]] = set()

    class Recording(FtSensorNode):
        def od_set_by_device(self, index: int, sub: int, value: object) -> None:
            written.add((index, sub))
            super().od_set_by_device(index, sub, value)

        def on_od_write(self, index: int, sub: int, value: object) -> None:
            if 0x2000 <= index <= 0x7FFF:
                handled.add((index, sub))
            super().on_od_write(index, sub, value)

    r = ManualFtRig(IDEAL, tag="cover", boot=False)
    try:
        node = Recording(None, NODE_ID, r.hub, r.loop.clock, ft_params=IDEAL)
        store_writes: set[tuple[int, int]] = set()
        original = node.od.set

        def recording_set(index: int, sub: int, value: object) -> None:
            store_writes.add((index, sub))
            original(index, sub, value)

        node.od.set = recording_set  # type: ignore[method-assign]
        node.power_on()
        r.hub.receive(can.Message(arbitration_id=0, data=bytes((1, NODE_ID)), is_extended_id=False))
        node.set_true_wrench(*WRENCH)
        node.write(CONTROL_INDEX, 1, struct.pack("<I", control_word(tare=True)))
        r.loop.advance_by(10_000)
        r.hub.receive(can.Message(arbitration_id=SYNC_ID, is_extended_id=False))
        device_writes = {k for k in written | store_writes if 0x2000 <= k[0] <= 0x7FFF}
        read_only = {k for k, spec in DEVICE_OBJECTS.items() if spec.access != "rw"}
        writable = {k for k, spec in DEVICE_OBJECTS.items() if spec.access == "rw"}
        assert read_only <= device_writes <= set(DEVICE_OBJECTS)
        assert handled == writable
    finally:
        r.close()


# -- end to end with canopen's master -----------------------------------------------------------


@pytest.fixture
def master() -> Iterator[MasterFtRig]:
    r = MasterFtRig(IDEAL, tag="e2e")
    r.boot()
    yield r
    r.close()


def test_master_reads_the_wrench_from_tpdos(master: MasterFtRig) -> None:
    remote = master.remote
    remote.tpdo.read()
    assert [(v.index, v.subindex) for v in remote.tpdo[4].map] == [(0x6010, 0), (0x6020, 0)]
    remote.nmt.state = "OPERATIONAL"
    master.call(lambda: master.node.set_true_wrench(*WRENCH))
    counter = remote.tpdo[4].map[1]
    for k in range(1, 4):
        master.net.sync.transmit()
        wait_for(lambda k=k: counter.raw == k)
    tpdo = remote.tpdo
    counts = [tpdo[n].map[j].raw for n in (1, 2, 3) for j in (0, 1)]
    cpf = remote.sdo[0x2021][0x37].raw
    cpt = remote.sdo[0x2021][0x38].raw
    wrench = [c / cpf for c in counts[:3]] + [c / cpt for c in counts[3:]]
    for got, want in zip(wrench, WRENCH, strict=True):
        assert abs(got - want) <= 0.5 / 10_000
    assert tpdo[1]["Reading data.Fx"].raw == counts[0]
    assert tpdo[3]["Reading data.Tz"].raw == counts[5]
    assert tpdo[4]["Status code"].raw == 0


def test_master_tares_and_is_refused_bad_control(master: MasterFtRig) -> None:
    remote = master.remote
    remote.tpdo.read()
    remote.nmt.state = "OPERATIONAL"
    master.call(lambda: master.node.set_true_wrench(*WRENCH))
    master.net.sync.transmit()
    wait_for(lambda: remote.tpdo[4].map[1].raw == 1)
    remote.sdo[CONTROL_INDEX][1].raw = control_word(tare=True)
    assert remote.sdo[CONTROL_INDEX][1].raw == 1
    master.net.sync.transmit()
    wait_for(lambda: remote.tpdo[4].map[1].raw == 2)
    assert [remote.tpdo[n].map[j].raw for n in (1, 2, 3) for j in (0, 1)] == [0] * 6
    assert remote.tpdo[4].map[0].raw == Status.TARE_ACTIVE
    assert remote.sdo[CONTROL_INDEX][1].raw == 0
    with pytest.raises(SdoAbortedError) as err:
        remote.sdo[CONTROL_INDEX][1].raw = control_word(tare=True, clear_tare=True)
    assert err.value.code == VALUE_RANGE
    with pytest.raises(SdoAbortedError) as err:
        remote.sdo[0x2021][0x37].raw = 1
    assert err.value.code == READ_ONLY
