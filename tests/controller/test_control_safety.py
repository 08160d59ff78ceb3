"""The safety supervisor: every trip reason, the latch of the first one, no false trips."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.config import load_config
from controller.control.ft_processing import SampleQuality
from controller.control.safety import (
    EmcyRecord,
    SafetyInputs,
    SafetySupervisor,
    TripReason,
)

CONFIG = load_config()
STEP = CONFIG.limits.joint_step[0]


def healthy(cycle: int = 1) -> SafetyInputs:
    return SafetyInputs(
        cycle=cycle,
        contact_wrench=np.array([10.0, -20.0, 320.0, 5.0, 1.0, 0.0]),
        emcy=(EmcyRecord(node=1, code=0x0000),),  # error reset: not a fault
        heartbeat_age={1: 0.1, 2: 0.1, 20: 0.2, 21: 0.0},
        sync_age=0.05,
        ft_quality=SampleQuality.FRESH,
        following_error=np.full(7, 0.001),
        following_error_flags=(False,) * 7,
        ik_failure=None,
        commanded_step=np.full(7, STEP),  # exactly at the limit is allowed
    )


def test_healthy_inputs_do_not_trip() -> None:
    supervisor = SafetySupervisor.from_config(CONFIG)
    for cycle in range(100):
        assert supervisor.check(healthy(cycle)) == []
    assert not supervisor.tripped


CASES = [
    (TripReason.CONTACT_FORCE, dict(contact_wrench=np.array([0, 0, 801.0, 0, 0, 0])), None),
    (
        TripReason.CONTACT_FORCE,
        dict(contact_wrench=np.array([600.0, 600.0, 0, 0, 0, 0])),
        None,
    ),  # |F| = 849 N: the norm, not an axis, is limited
    (TripReason.CONTACT_FORCE, dict(contact_wrench=np.array([np.nan, 0, 0, 0, 0, 0])), None),
    (TripReason.CONTACT_TORQUE, dict(contact_wrench=np.array([0, 0, 0, 250.0, 200.0, 0])), None),
    (TripReason.EMCY, dict(emcy=(EmcyRecord(node=2, code=0x8611, register=0x20),)), None),
    (TripReason.HEARTBEAT_LOST, dict(heartbeat_age={1: 0.1, 20: 0.31}), None),
    (TripReason.SYNC_LOST, dict(sync_age=1.5), None),
    (TripReason.FT_STATUS, dict(ft_quality=SampleQuality.ERROR), None),
    (TripReason.FT_STATUS, dict(ft_quality=SampleQuality.RANGE_EXCEEDED), None),
    (TripReason.FOLLOWING_ERROR, dict(following_error=np.array([0, 0, 0.02, 0, 0, 0, 0])), 3),
    (TripReason.FOLLOWING_ERROR, dict(following_error_flags=(False,) * 6 + (True,)), 7),
    (TripReason.IK_FAILURE, dict(ik_failure="IK: no solution"), None),
    (TripReason.JOINT_LIMIT, dict(commanded_step=np.array([0, STEP * 1.01, 0, 0, 0, 0, 0])), 2),
    (TripReason.JOINT_LIMIT, dict(commanded_step=np.array([0, 0, 0, 0, -STEP * 2, 0, 0])), 5),
]


@pytest.mark.parametrize(("reason", "change", "joint"), CASES)
def test_each_reason_trips_and_latches(reason: TripReason, change: dict, joint) -> None:
    supervisor = SafetySupervisor.from_config(CONFIG)
    supervisor.check(healthy(1))
    trips = supervisor.check(dataclasses.replace(healthy(2), **change))
    assert [t.reason for t in trips] == [reason]
    assert supervisor.first == trips[0] and supervisor.first.cycle == 2
    assert trips[0].joint == joint
    assert trips[0].as_dict()["reason"] == reason.name.lower()
    # Latched: healthy cycles afterwards do not clear it.
    supervisor.check(healthy(3))
    assert supervisor.tripped and supervisor.first.reason is reason


def test_emcy_and_heartbeat_trips_name_the_node() -> None:
    supervisor = SafetySupervisor.from_config(CONFIG)
    trips = supervisor.check(
        dataclasses.replace(
            healthy(), emcy=(EmcyRecord(node=21, code=0xFF02),), heartbeat_age={2: 9.0}
        )
    )
    assert {(t.reason, t.node) for t in trips} == {
        (TripReason.EMCY, 21),
        (TripReason.HEARTBEAT_LOST, 2),
    }
    assert "0xFF02" in trips[0].detail


@pytest.mark.parametrize(
    "quality", [SampleQuality.STALE, SampleQuality.NO_SAMPLE, SampleQuality.BACKWARDS]
)
def test_stale_samples_trip_after_n_consecutive(quality: SampleQuality) -> None:
    n = CONFIG.ft.stale_cycles
    supervisor = SafetySupervisor.from_config(CONFIG)
    stale = dataclasses.replace(healthy(), ft_quality=quality)
    for k in range(n - 1):
        assert supervisor.check(dataclasses.replace(stale, cycle=k)) == []
    assert supervisor.check(healthy(n)) == []  # a fresh sample restarts the count
    for k in range(n - 1):
        assert supervisor.check(dataclasses.replace(stale, cycle=n + 1 + k)) == []
    trips = supervisor.check(dataclasses.replace(stale, cycle=2 * n))
    assert [t.reason for t in trips] == [TripReason.FT_STALE]


def test_first_trip_of_a_cycle_with_several_is_latched() -> None:
    supervisor = SafetySupervisor.from_config(CONFIG)
    trips = supervisor.check(
        dataclasses.replace(
            healthy(),
            contact_wrench=np.array([0, 0, 900.0, 0, 0, 0]),
            sync_age=5.0,
            ik_failure="IK: out of reach",
        )
    )
    assert [t.reason for t in trips] == [
        TripReason.CONTACT_FORCE,
        TripReason.SYNC_LOST,
        TripReason.IK_FAILURE,
    ]
    assert supervisor.first.reason is TripReason.CONTACT_FORCE
    later = supervisor.check(dataclasses.replace(healthy(2), sync_age=5.0))
    assert later[0].reason is TripReason.SYNC_LOST
    assert supervisor.first.reason is TripReason.CONTACT_FORCE
    assert len(supervisor.trips) == 4


def test_missing_inputs_are_not_checked() -> None:
    assert SafetySupervisor.from_config(CONFIG).check(SafetyInputs(cycle=0)) == []


def test_every_reason_is_covered_by_a_case() -> None:
    assert {reason for reason, _, _ in CASES} | {TripReason.FT_STALE} == set(TripReason)
