"""The run-time watch on a booted emulated bus: EMCY, silent nodes, reboots, SYNC loss.

Why: each is a reason the safety supervisor trips on, and each must be learned from
frames only. The bench rig is the one of test_master_boot.py (devices in-process,
real-time loop, controller on another instance of the virtual channel).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest
from test_master_boot import Bench, boot

from controller.control.safety import EmcyRecord, SafetyInputs, SafetySupervisor, TripReason
from controller.master import BusWatch, Master, RebootEvent
from controller.master.watch import BOOTUP

# Real-time rigs: with a bench on the other xdist worker the emulation thread starves and
# drives drop their heartbeats; one real-time rig or bench at a time (tox: loadgroup).
pytestmark = pytest.mark.xdist_group("bench")

Booted = tuple[Bench, Master, BusWatch, list[RebootEvent]]


@pytest.fixture
def booted() -> Iterator[Booted]:
    rig = Bench().start()
    config = rig.config()
    master = boot(config)
    seen: list[RebootEvent] = []
    watch = BusWatch(master.network, config, on_reboot=seen.append)
    watch.start()
    try:
        yield rig, master, watch, seen
    finally:
        watch.stop()
        master.close()
        rig.close()


def wait_for(pred: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_emcy_becomes_a_record_and_trips_the_supervisor(booted: Booted) -> None:
    rig, master, watch, _ = booted
    rig.loop.call(lambda: rig.nodes[20].force_emcy(0x5000, 0x01, b"\x01\x02"))
    records: list[EmcyRecord] = []
    assert wait_for(lambda: bool(records.extend(watch.take_emcy()) or records))
    record = records[0]
    assert (record.node, record.code, record.register) == (20, 0x5000, 0x01)
    assert record.data[:2] == b"\x01\x02"
    supervisor = SafetySupervisor.from_config(master.config)
    trips = supervisor.check(SafetyInputs(cycle=watch.cycle, emcy=records))
    assert [t.reason for t in trips] == [TripReason.EMCY]


def test_silent_node_is_named(booted: Booted) -> None:
    rig, _, watch, _ = booted
    assert watch.silent_nodes() == []
    rig.loop.call(lambda: rig.nodes[21].silence_heartbeat(True))
    assert wait_for(lambda: watch.silent_nodes() == ["ft_base"])
    assert watch.heartbeat_age()[21] > 0.3


def test_reboot_mid_run_is_reported(booted: Booted) -> None:
    rig, _, watch, seen = booted
    rig.loop.call(lambda: rig.nodes[20].power_cycle())
    assert wait_for(lambda: bool(seen))
    assert seen[0].node == 20 and seen[0].name == "ft_tool"
    assert watch.reboots == seen
    assert watch.nmt_state(20) in (BOOTUP, 0x7F)  # back in pre-operational


def test_rebooted_maestro_is_reconfigured(booted: Booted) -> None:
    """The "re-configure" reaction: a Maestro reset mid-run gets its axes enabled again."""
    rig, master, watch, seen = booted
    rig.loop.call(lambda: rig.nodes[2].power_cycle())
    assert wait_for(lambda: bool(seen))
    assert seen[0].name == "maestro_b"
    master.reconfigure("maestro_b")  # the test thread: not the notifier thread
    assert wait_for(lambda: watch.nmt_state(2) == 0x05)
    for axis in master.config.joints_of("maestro_b"):
        statusword = master.nodes["maestro_b"].sdo.upload(0x6041 + axis.object_offset, 0)
        assert int.from_bytes(statusword, "little") & 0x6F == 0x27, axis


def test_controller_heartbeat_is_watched_by_the_maestro(booted: Booted) -> None:
    """0x1016 was configured: without the controller's heartbeat the Maestro sends 0x8130."""
    _, master, watch, _ = booted
    assert master.heartbeat is not None
    master.heartbeat.stop()
    records: list[EmcyRecord] = []
    assert wait_for(lambda: bool(records.extend(watch.take_emcy()) or any(
        r.code == 0x8130 and r.node in (1, 2) for r in records)))


def test_sync_loss_is_detected(booted: Booted) -> None:
    rig, _, watch, _ = booted
    assert wait_for(lambda: watch.cycle >= 3)
    assert not watch.sync_lost()
    rig.loop.call(lambda: rig.nodes[1].power_off())  # Maestro A produces the SYNC
    assert wait_for(watch.sync_lost, timeout=3.0)
    cycle = watch.cycle
    time.sleep(0.2)
    assert watch.cycle == cycle
