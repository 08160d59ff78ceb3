"""Issue #5, without a bus: `ControlCycle.step` quick-stops in the cycle that sees a trip.

Synthetic `CycleInputs` (what `RunLoop` would have decoded from one SYNC's frames) for the
compliant hold at the pose (0, 0, 30, −60, 30, 0, 0)°: healthy cycles until the F/T bias is
captured and the impedance holds, then the inputs of one safety reason. The cycle that
sees the condition returns quick_stop with controlword 0x0002 on every axis and the
set-point of the previous cycle (frozen: the command of that cycle is never sent); every
later cycle too, with healthy inputs again (the trip latches: never 0x001F again).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from controller.config import ControllerConfig, load_config
from controller.control.ft_processing import FtCalibration
from controller.control.safety import EmcyRecord, TripReason
from controller.runtime.cycle import (
    CW_ENABLE_IP,
    CW_QUICK_STOP,
    ControlCycle,
    CycleInputs,
    CycleOutput,
)
from controller.runtime.pdo_io import AxisFeedback

CONFIG = load_config()
CALIBRATION = FtCalibration.from_device(2, 3, 10_000, 10_000)  # N, N·m; counts per unit
COUNTS = 10_000
START = np.radians([0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0])
SW_ENABLED = 0x1237  # operation enabled, IP active
BIAS = (4.0, -3.0, 8.0, 0.4, -0.3, 0.2)  # the sensor's zero drift (N, N·m)
NODES = {n.name: n.node_id for n in CONFIG.nodes}
AFTER = 5  # cycles checked after the trip


def configured(**sections: dict[str, Any]) -> ControllerConfig:
    return dataclasses.replace(CONFIG, **{
        name: dataclasses.replace(getattr(CONFIG, name), **fields)
        for name, fields in sections.items()
    })


@dataclass
class Feed:
    """One healthy SYNC cycle after the other; `inputs(**changes)` bends one of them."""

    config: ControllerConfig
    k: int = 0
    counter: int = 100
    q: np.ndarray = field(default_factory=lambda: START.copy())

    def inputs(self, *, advance: bool = True, **changes: Any) -> CycleInputs:
        if advance:
            self.counter += 1
        axes = tuple(AxisFeedback(SW_ENABLED, axis.to_counts(float(a)), 7)
                     for axis, a in zip(self.config.axes, self.q, strict=True))
        healthy = CycleInputs(
            cycle=self.k,
            t=self.k * self.config.period,
            axes=axes,
            ft_counts=tuple(round(v * COUNTS) for v in BIAS),
            ft_status=0,
            ft_counter=self.counter,
            heartbeat_age=dict.fromkeys(NODES.values(), 0.05),
            sync_age=0.01,
        )
        self.k += 1
        return dataclasses.replace(healthy, **changes)


def wrench_counts(extra: tuple[float, ...]) -> tuple[int, ...]:
    """The sensor's counts for the bias plus `extra` (N, N·m, sensor frame)."""
    return tuple(round((b + e) * COUNTS) for b, e in zip(BIAS, extra, strict=True))


def holding(config: ControllerConfig, *, hold: bool = True,
            settle: int = 3) -> tuple[ControlCycle, Feed, list[CycleOutput]]:
    """A ControlCycle past the bias (hold) or into the approach (docking), no trip yet."""
    cycle = ControlCycle(config, CALIBRATION, hold=hold)
    cycle.start(0, 0.0)
    feed = Feed(config)
    outs: list[CycleOutput] = []
    if hold:
        while cycle.state != "hold":
            outs.append(cycle.step(feed.inputs()))
            assert len(outs) < 3 * config.ft.bias_samples, cycle.state
        for _ in range(settle):
            outs.append(cycle.step(feed.inputs()))
    for out in outs:
        assert not out.quick_stop and out.controlwords == (CW_ENABLE_IP,) * 7, out.log
    return cycle, feed, outs


def assert_stopped_from(out: CycleOutput, previous: CycleOutput) -> None:
    """Quick stop on every axis with the previous cycle's set-point."""
    assert out.quick_stop
    assert out.controlwords == (CW_QUICK_STOP,) * 7
    assert np.array_equal(out.setpoint, previous.setpoint)
    assert out.positions == previous.positions


def assert_latched(cycle: ControlCycle, feed: Feed, stopped: CycleOutput) -> None:
    """Healthy inputs again: still quick stop, still the frozen set-point."""
    for _ in range(AFTER):
        later = cycle.step(feed.inputs())
        assert_stopped_from(later, stopped)
        assert later.log["controlword"] == CW_QUICK_STOP


@dataclass(frozen=True)
class Case:
    reason: TripReason
    changes: Callable[[Feed], dict[str, Any]]
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    detail: str = ""


CASES = {
    "contact force": Case(
        TripReason.CONTACT_FORCE,
        lambda f: {"ft_counts": wrench_counts((0, 0, 900.0, 0, 0, 0))}, detail="> 800 N"),
    "contact torque": Case(
        TripReason.CONTACT_TORQUE,
        lambda f: {"ft_counts": wrench_counts((0, 0, 0, 400.0, 0, 0))}, detail="> 300 N·m"),
    "emcy": Case(
        TripReason.EMCY,
        lambda f: {"emcy": (EmcyRecord(NODES["ft_base"], 0x5000, 0x01),)},
        detail="EMCY 0x5000 (error register 0x01) from node 21"),
    "heartbeat": Case(
        TripReason.HEARTBEAT_LOST,
        lambda f: {"heartbeat_age": {**dict.fromkeys(NODES.values(), 0.05),
                                     NODES["maestro_b"]: 0.35}},
        detail="node 2"),
    "sync": Case(
        TripReason.SYNC_LOST,  # as RunLoop feeds a cycle without SYNC: no frames at all
        lambda f: {"axes": (None,) * 7, "ft_counts": None, "ft_status": None,
                   "ft_counter": None, "sync_age": 1.2, "missing": ("SYNC",)},
        detail="no SYNC for 1.200 s"),
    "ft status": Case(
        TripReason.FT_STATUS, lambda f: {"ft_status": 1 << 31}, detail="status error"),
    "following error": Case(
        TripReason.FOLLOWING_ERROR,  # Maestro B's axis 1 = joint 5, forwarded 0x8611
        lambda f: {"emcy": (EmcyRecord(NODES["maestro_b"], 0x8611, 0x20,
                                       bytes((1, 15, 0x11, 0x86, 0x0B))),)},
        detail="joint 5"),
    "ik failure": Case(
        TripReason.IK_FAILURE,  # a push whose first admittance step exceeds joint_step
        lambda f: {"ft_counts": wrench_counts((0, 0, 700.0, 0, 0, 0))},
        config={"limits": {"joint_step": (1e-5,) * 7}}, detail="step limit"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_cycle_that_sees_the_reason_quick_stops_and_freezes(name: str) -> None:
    case = CASES[name]
    config = configured(**case.config) if case.config else CONFIG
    cycle, feed, outs = holding(config)
    out = cycle.step(feed.inputs(**case.changes(feed)))
    assert [t.reason for t in out.trips][:1] == [case.reason], out.trips
    assert case.detail in out.trips[0].detail
    assert_stopped_from(out, outs[-1])
    assert out.state == "aborted"
    assert cycle.first_trip is not None and cycle.first_trip.reason is case.reason
    assert cycle.stopped_at == out.log["cycle"]
    assert_latched(cycle, feed, out)
    assert cycle.first_trip.cycle == out.log["cycle"]  # the first trip stays the reason


def test_following_error_of_maestro_a_axis_3_is_joint_3() -> None:
    cycle, feed, outs = holding(CONFIG)
    record = EmcyRecord(NODES["maestro_a"], 0x8611, 0x20, bytes((3, 13, 0x11, 0x86, 0x0B)))
    out = cycle.step(feed.inputs(emcy=(record,)))
    assert [(t.reason, t.joint) for t in out.trips] == [(TripReason.FOLLOWING_ERROR, 3)]
    assert_stopped_from(out, outs[-1])
    assert_latched(cycle, feed, out)


def test_stale_samples_trip_on_the_third_one_not_before() -> None:
    cycle, feed, outs = holding(CONFIG)
    stale = feed.counter  # the sensor stops: the counter repeats
    for _ in range(CONFIG.ft.stale_cycles - 1):
        out = cycle.step(feed.inputs(advance=False, ft_counter=stale))
        assert not out.quick_stop and out.controlwords == (CW_ENABLE_IP,) * 7
        assert out.log["ft"]["quality"] == "stale"
        outs.append(out)
    out = cycle.step(feed.inputs(advance=False, ft_counter=stale))
    assert [t.reason for t in out.trips] == [TripReason.FT_STALE]
    assert_stopped_from(out, outs[-1])
    assert_latched(cycle, feed, out)


def test_joint_step_over_the_limit_in_the_approach_quick_stops_at_once() -> None:
    """Docking sequence: the approach steps at half the joint rate (1.7e-3 rad per cycle
    on joints 2 and 6), limits.joint_step is 1e-4 rad: the first approach cycle trips
    JOINT_LIMIT and the set-point stays the measured start pose."""
    config = configured(limits={"joint_step": (1e-4,) * 7})
    cycle, feed, _ = holding(config, hold=False)
    outs = [cycle.step(feed.inputs())]
    assert outs[0].state == "ready" and not outs[0].quick_stop
    out = cycle.step(feed.inputs())
    assert [tr["to"] for tr in out.transitions] == ["approach", "aborted"]
    assert {(t.reason, t.joint) for t in out.trips} == {
        (TripReason.JOINT_LIMIT, 2), (TripReason.JOINT_LIMIT, 6)}
    assert_stopped_from(out, outs[-1])
    assert np.allclose(out.setpoint, START)
    assert cycle.sequence.abort_reason is not None
    assert cycle.sequence.abort_reason.startswith(TripReason.JOINT_LIMIT.value)
    assert_latched(cycle, feed, out)


def test_an_abort_input_quick_stops_without_a_trip() -> None:
    """What RunLoop feeds on a node reboot with watch.on_reboot = "abort"."""
    cycle, feed, outs = holding(CONFIG)
    out = cycle.step(feed.inputs(abort="node ft_base (node 21) rebooted mid-run"))
    assert out.trips == () and cycle.first_trip is None
    assert_stopped_from(out, outs[-1])
    assert_latched(cycle, feed, out)


def test_no_trip_while_healthy() -> None:
    """The baseline the cases bend: 40 healthy cycles of hold stream 0x001F throughout."""
    cycle, _, outs = holding(CONFIG, settle=20)
    assert cycle.first_trip is None and all(not o.trips for o in outs)
    assert np.allclose(outs[-1].setpoint, START, atol=1e-9)
