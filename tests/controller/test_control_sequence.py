"""The docking sequence: the full happy path, every abort, what each event is made of."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import load_config
from controller.control.frames import offset_pose
from controller.control.sequence import DockingSequence, SequenceInputs, State

CONFIG = load_config()
DOCKING = CONFIG.docking
T = CONFIG.period
CAPTURE_POSE = np.eye(4)


class Driver:
    """Steps a sequence through cycles with a default set of inputs."""

    def __init__(self, docking=DOCKING) -> None:
        self.seq = DockingSequence(docking)
        self.cycle = 0

    @property
    def t(self) -> float:
        return self.cycle * T

    def step(self, **facts):
        self.cycle += 1
        return self.seq.step(SequenceInputs(cycle=self.cycle, t=self.t, **facts))


def _pose(travel: float) -> np.ndarray:
    return offset_pose(CAPTURE_POSE, np.array([0, 0, travel, 0, 0, 0]))


def test_happy_path_through_every_state() -> None:
    d = Driver()
    d.seq.start(0, 0.0)
    assert d.seq.state is State.BOOT
    assert d.step().state is State.BOOT
    assert d.step(boot_complete=True).state is State.READY
    assert d.step().state is State.APPROACH
    assert d.step(approach_done=False).state is State.APPROACH
    out = d.step(approach_done=True)
    assert out.state is State.CAPTURE and out.start_bias_capture
    assert not out.impedance_active
    # Forces before the bias is ready do not count as a capture.
    for _ in range(5):
        out = d.step(bias_ready=False, contact_force_z=500.0)
        assert out.state is State.CAPTURE and not out.start_bias_capture
    d.step(bias_ready=True, contact_force_z=10.0, measured_pose=_pose(0.0))
    first = d.t + T
    for _ in range(DOCKING.capture.cycles - 1):
        out = d.step(bias_ready=True, contact_force_z=-35.0, measured_pose=_pose(0.0))
        assert out.state is State.CAPTURE
    out = d.step(bias_ready=True, contact_force_z=40.0, measured_pose=_pose(0.0))
    assert out.state is State.TIGHTEN and out.impedance_active
    assert d.seq.capture_time == pytest.approx(first)
    assert out.events.tighten_start == pytest.approx(first + DOCKING.tighten_delay)
    assert not out.events.latched
    # Pull-in measured from the tool pose; at the seat, pulled or slack: no latch (a cable
    # that pulls or a slack one cannot tell approaching from seated).
    out = d.step(contact_force_z=300.0, measured_pose=_pose(0.199))
    assert out.state is State.TIGHTEN and out.pull_in == pytest.approx(0.199)
    assert out.events.measured_travel == pytest.approx(0.199)
    for _ in range(10):
        assert d.step(contact_force_z=0.0, measured_pose=_pose(0.1995)).state is State.TIGHTEN
    # The seat pushing back for latch.cycles cycles is the latch.
    push = -DOCKING.latch.push_force - 0.5
    for _ in range(DOCKING.latch.cycles - 1):
        assert d.step(contact_force_z=push, measured_pose=_pose(0.1995)).state is State.TIGHTEN
    out = d.step(contact_force_z=push, measured_pose=_pose(0.1995))
    assert out.state is State.LATCHED and out.events.latched and out.impedance_active
    latch_cycle = d.cycle
    for _ in range(round(DOCKING.settle_time / T) - 1):
        assert d.step().state is State.LATCHED
    out = d.step()
    assert out.state is State.DONE and d.seq.finished and out.events.latched
    states = [(tr.source, tr.target) for tr in d.seq.log]
    assert states == [
        (State.IDLE, State.BOOT),
        (State.BOOT, State.READY),
        (State.READY, State.APPROACH),
        (State.APPROACH, State.CAPTURE),
        (State.CAPTURE, State.TIGHTEN),
        (State.TIGHTEN, State.LATCHED),
        (State.LATCHED, State.DONE),
    ]
    cycles = [tr.cycle for tr in d.seq.log]
    assert cycles == sorted(cycles) and d.seq.log[5].cycle == latch_cycle
    assert d.seq.log[5].as_dict()["to"] == "latched"


def _to_tighten(d: Driver, pose: np.ndarray | None = None) -> None:
    d.seq.start(0, 0.0)
    d.step(boot_complete=True)
    d.step()
    d.step(approach_done=True)
    for _ in range(DOCKING.capture.cycles):
        out = d.step(bias_ready=True, contact_force_z=100.0, measured_pose=pose)
    assert out.state is State.TIGHTEN


def test_latch_from_a_measured_gap() -> None:
    d = Driver()
    _to_tighten(d)
    for _ in range(DOCKING.latch.cycles):
        out = d.step(contact_force_z=-5.0, gap=0.001)
    assert out.state is State.LATCHED and out.pull_in == pytest.approx(0.199)


def test_latch_from_the_time_estimate_without_measurements() -> None:
    d = Driver()
    _to_tighten(d)
    start = d.seq.tighten_start
    band_at = start + DOCKING.seat_band[0] / DOCKING.tighten_speed
    while d.t + T < band_at - 1e-9:  # pushed, but short of the seat band: not the seat
        assert d.step(contact_force_z=-50.0).state is State.TIGHTEN
    for _ in range(DOCKING.latch.cycles + 1):
        out = d.step(contact_force_z=-50.0)
    assert out.state is State.LATCHED


@settings(max_examples=60, deadline=None)
@given(
    forces=st.lists(
        st.floats(min_value=-DOCKING.latch.push_force + 1e-6, max_value=900.0),
        min_size=1,
        max_size=200,
    ),
    travel=st.floats(min_value=0.0, max_value=0.3),
)
def test_no_latch_without_the_seat_pushing(forces: list[float], travel: float) -> None:
    """Whatever the pull (slack, taut, noisy) and wherever the arm is, no push, no latch."""
    d = Driver()
    _to_tighten(d, CAPTURE_POSE)
    for f in forces:
        assert d.step(contact_force_z=f, measured_pose=_pose(travel)).state is State.TIGHTEN
    assert d.seq.latch_time is None


@settings(max_examples=60, deadline=None)
@given(
    run=st.integers(min_value=0, max_value=2 * DOCKING.latch.cycles),
    travel=st.floats(min_value=0.0, max_value=0.3),
)
def test_latch_needs_the_band_and_consecutive_pushes(run: int, travel: float) -> None:
    d = Driver()
    _to_tighten(d, CAPTURE_POSE)
    push = -DOCKING.latch.push_force - 1.0
    outs = [d.step(contact_force_z=push, measured_pose=_pose(travel)) for _ in range(run)]
    expected = run >= DOCKING.latch.cycles and travel >= DOCKING.seat_band[0]
    assert (d.seq.latch_time is not None) == expected
    if expected:
        at_latch = outs[DOCKING.latch.cycles - 1]
        assert at_latch.events.latched
        assert at_latch.events.measured_travel == pytest.approx(travel)


def test_boot_failure_aborts() -> None:
    d = Driver()
    d.seq.start(0, 0.0)
    out = d.step(boot_failure="node 20: no boot-up within 5 s")
    assert out.state is State.ABORTED and "node 20" in d.seq.abort_reason
    assert d.seq.finished and not out.impedance_active


def test_capture_and_latch_time_outs_abort() -> None:
    short = dataclasses.replace(
        DOCKING,
        capture=dataclasses.replace(DOCKING.capture, timeout=1.0),
        latch=dataclasses.replace(DOCKING.latch, timeout=1.0),
    )
    d = Driver(short)
    d.seq.start(0, 0.0)
    d.step(boot_complete=True)
    d.step()
    d.step(approach_done=True)
    for _ in range(25):
        out = d.step(bias_ready=False)
    assert out.state is State.ABORTED and "F/T bias" in d.seq.abort_reason

    d = Driver(short)
    _to_tighten(d)
    for _ in range(25):
        out = d.step(contact_force_z=300.0)
    assert out.state is State.ABORTED and "no latch" in d.seq.abort_reason


@pytest.mark.parametrize("state_steps", [0, 1, 2, 3, 5, 8])
def test_abort_from_any_state_keeps_the_first_reason(state_steps: int) -> None:
    d = Driver()
    d.seq.start(0, 0.0)
    script = [
        dict(boot_complete=True),
        {},
        dict(approach_done=True),
        *[dict(bias_ready=True, contact_force_z=100.0)] * DOCKING.capture.cycles,
        dict(gap=0.0),
        dict(gap=0.0),
        dict(gap=0.0),
    ]
    for facts in script[:state_steps]:
        d.step(**facts)
    before = d.seq.state
    out = d.step(abort="contact force above limit")
    assert out.state is State.ABORTED
    assert out.transitions[-1].source is before
    assert out.transitions[-1].reason == "contact force above limit"
    d.seq.abort(d.cycle, d.t, "a second reason")
    assert d.seq.abort_reason == "contact force above limit"
    assert d.step(boot_complete=True).state is State.ABORTED


def test_start_twice_is_a_programming_error() -> None:
    d = Driver()
    d.seq.start(0, 0.0)
    with pytest.raises(RuntimeError):
        d.seq.start(1, T)


@settings()
@given(st.lists(st.tuples(st.booleans(), st.floats(-0.1, 0.3)), min_size=60, max_size=60))
def test_step_ignores_the_inputs_it_does_not_read_in_its_state(noise) -> None:
    """reads_measured_pose and reads_approach_done are exact: leaving those inputs out
    where they are False (as ControlCycle does, to skip an FK) changes nothing."""
    full, lean = Driver(), Driver()
    full.seq.start(0, 0.0)
    lean.seq.start(0, 0.0)
    for k, (done, travel) in enumerate(noise):
        facts = {"boot_complete": k >= 2, "approach_done": done, "bias_ready": k >= 6,
                 "contact_force_z": 40.0 if 8 <= k < 14 else 20.0,
                 "measured_pose": _pose(travel)}  # fmt: skip
        fewer = dict(facts)
        if not lean.seq.reads_measured_pose:
            fewer["measured_pose"] = None
        if not lean.seq.reads_approach_done:
            fewer["approach_done"] = False
        assert full.step(**facts) == lean.step(**fewer)
    assert full.seq.log == lean.seq.log
