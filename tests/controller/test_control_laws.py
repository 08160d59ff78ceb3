"""The paper and improved laws: sign convention, pose composition, each improved feature."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import load_config
from controller.control.admittance import AdmittanceFilter
from controller.control.frames import (
    offset_pose,
    pose_offset,
    rotation_from_vector,
    vector_from_rotation,
)
from controller.control.laws import (
    ControlEvents,
    ImprovedLaw,
    PaperLaw,
    crawl_speed_for,
    improved_settings,
    make_law,
)
from controller.kinematics.pose import pose_from_xyz_rpy

CONFIG = load_config()
T = CONFIG.period
REFERENCE = pose_from_xyz_rpy(1.0, 6.0, 0.4, 0.3, -0.8, 1.2)


def _z(force: float) -> np.ndarray:
    return np.array([0.0, 0.0, force, 0.0, 0.0, 0.0])


def test_frames_round_trip_and_rotation_vector() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        u = np.concatenate([rng.normal(0, 0.1, 3), rng.normal(0, 0.8, 3)])
        pose = offset_pose(REFERENCE, u)
        np.testing.assert_allclose(pose_offset(REFERENCE, pose), u, atol=1e-12)
    w = np.array([0.0, 0.0, np.pi - 1e-9])
    np.testing.assert_allclose(vector_from_rotation(rotation_from_vector(w)), w, atol=1e-6)
    tiny = np.array([1e-10, -2e-10, 3e-10])
    np.testing.assert_allclose(vector_from_rotation(rotation_from_vector(tiny)), tiny, rtol=1e-9)


def test_paper_law_is_x_r_minus_delta_x_and_yields_to_the_force() -> None:
    law = make_law(CONFIG, "paper")
    assert isinstance(law, PaperLaw)
    reference_filter = AdmittanceFilter(*CONFIG.control.impedance.arrays(), T)
    rng = np.random.default_rng(3)
    for n in range(40):
        wrench = rng.normal(0, 50, 6)
        out = law.step(n * T, wrench, REFERENCE, ControlEvents())
        delta_x = reference_filter.step(-wrench)  # ΔF = F_ref − F_c, F_ref = 0
        np.testing.assert_allclose(out.offset, -delta_x, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(out.pose, offset_pose(REFERENCE, -delta_x), atol=1e-15)
    # Pulled toward the adapter (+z tool): the command gives way toward +z, in the tool frame.
    law.reset()
    for n in range(20):
        out = law.step(n * T, _z(320.0), REFERENCE)
    offset = pose_offset(REFERENCE, out.pose)
    assert offset[2] > 0
    np.testing.assert_allclose(offset[[0, 1, 3, 4, 5]], 0.0, atol=1e-15)
    assert json.dumps(out.diagnostics)


def test_force_reference_shifts_the_equilibrium() -> None:
    config = dataclasses.replace(
        CONFIG, control=dataclasses.replace(CONFIG.control, force_reference=(0, 0, 50, 0, 0, 0))
    )
    law = make_law(config, "paper")
    out = [law.step(n * T, _z(50.0), REFERENCE).offset[2] for n in range(50)]
    assert out[-1] == pytest.approx(0.0, abs=1e-15)  # F_c = F_ref: nothing to yield


def _improved(**changes: object) -> ImprovedLaw:
    return ImprovedLaw(dataclasses.replace(improved_settings(CONFIG), **changes))


SETTINGS = improved_settings(CONFIG)
NEAR, FAR = SETTINGS.band


def _feeds(law: ImprovedLaw, events: ControlEvents, seconds: float, force: float = 0.0):
    """(t, feed-forward, commanded pull-in, crawling) per cycle."""
    out = []
    for n in range(round(seconds / T)):
        step = law.step(n * T, _z(force), REFERENCE, events)
        out.append((n * T, step.diagnostics["feed_forward"], step.offset[2],
                    step.diagnostics["crawling"]))
    return out


def test_settings_are_the_nominal_set_up_with_its_tolerances() -> None:
    d = CONFIG.docking
    half = d.seat_tolerance + d.latch.travel_tolerance
    near, far = SETTINGS.band
    assert near == pytest.approx(d.seat_travel - half)
    assert far == pytest.approx(d.seat_travel + half)
    assert SETTINGS.longest_delay == pytest.approx(3.0)
    assert SETTINGS.fastest_speed == pytest.approx(0.005)


def test_feed_forward_leads_the_fastest_reel_and_crawls_through_the_band() -> None:
    law = _improved()
    start, tau_max, v_max = 10.0, SETTINGS.longest_delay, SETTINGS.fastest_speed
    rows = _feeds(law, ControlEvents(tighten_start=start), 70.0)
    feed = {round(t / T): f for t, f, _, _ in rows}
    # It starts the longest delay before the reel: the arm moves no later than the reel.
    assert feed[round((start - tau_max) / T)] == 0.0
    assert feed[round((start - tau_max + 1.0) / T)] == pytest.approx(SETTINGS.approach_speed)
    # Crawl speed: the band crossed by the time the fastest reel reaches its far end.
    crawl = law.crawl_speed
    assert crawl == pytest.approx((FAR - NEAR) / (FAR / v_max - NEAR / SETTINGS.approach_speed))
    entered = next(t for t, _, _, crawling in rows if crawling)
    assert entered == pytest.approx(start - tau_max + NEAR / SETTINGS.approach_speed, abs=T)
    mid = round((entered + 10.0) / T)
    assert feed[mid] - feed[mid - 20] == pytest.approx(crawl * 20 * T, rel=1e-9)
    arm_at_far = entered + tau_max + (FAR - NEAR) / crawl  # arm time, longest delay
    assert arm_at_far <= start + FAR / v_max + T
    assert rows[-1][1] == pytest.approx(FAR)
    steps = np.diff([f for _, f, _, _ in rows])
    assert np.all(steps >= 0) and np.max(steps) <= SETTINGS.approach_speed * T * (1 + 1e-9)
    assert np.max(steps[round((entered + T) / T):]) <= crawl * T * (1 + 1e-9)


def test_late_pull_in_start_moves_from_now_without_a_jump() -> None:
    law = _improved()
    rows = _feeds(law, ControlEvents(tighten_start=0.0), 10.0)  # known only now
    steps = np.diff([0.0, *(f for _, f, _, _ in rows)])
    assert np.max(steps) <= SETTINGS.approach_speed * T * (1 + 1e-9)
    # 3 s late for the plan: less time in the band, so a faster (still bounded) crawl.
    late = law.crawl_speed
    early = _improved()
    early._plan(0.0, 3.0)
    assert early.crawl_speed < late <= SETTINGS.fastest_speed


def test_the_command_enters_the_band_at_crawl_speed_whatever_the_admittance_added() -> None:
    """A pull (the capture's pre-tension) makes the admittance add travel; the command still
    stops at the band's near end and crawls on from there (the clip holds the filter)."""
    law = _improved()
    rows = _feeds(law, ControlEvents(tighten_start=3.0), 20.0, force=60.0)
    command = np.array([z for _, _, z, _ in rows])
    entered = next(i for i, (_, _, _, crawling) in enumerate(rows) if crawling)
    assert command[entered] == pytest.approx(NEAR)
    # The crawl plus what 60 N moves the damper (F/B), never the admittance's backlog of
    # several mm: over the first second, and per cycle within the filter's documented
    # period-2 ripple (its pole at −0.6 after the hold: at most twice the mean step).
    speed = law.crawl_speed + 60.0 / 8.0e4
    second = round(1.0 / T)
    backlog = 60.0 / 8.0e4 * (entered * T)  # what the admittance added before: ~2.6 mm
    assert command[entered + second] - command[entered] <= speed * 1.0 + 0.05 * backlog
    assert np.max(np.diff(command[entered:])) <= 2 * speed * T


@settings(max_examples=200, deadline=None)
@given(
    near=st.floats(min_value=0.0, max_value=0.5),
    width=st.floats(min_value=1e-4, max_value=0.1),
    approach=st.floats(min_value=1e-3, max_value=0.2),
    v_max=st.floats(min_value=1e-4, max_value=0.02),
    late=st.floats(min_value=0.0, max_value=10.0),
)
def test_crawl_speed_stays_ahead_of_the_fastest_reel(near, width, approach, v_max, late):
    """Either the crawl reaches the far end no later than the fastest reel (and no slower
    crawl would), or there is no time for it and the crawl is the reel's speed."""
    far = near + width
    crawl = crawl_speed_for((near, far), approach, -late, v_max)
    assert 0.0 < crawl <= v_max * (1 + 1e-12)
    arm = late + near / approach + width / crawl
    if crawl < v_max:
        assert arm == pytest.approx(far / v_max, rel=1e-9)
    else:
        assert arm >= far / v_max * (1 - 1e-9)


def test_seat_limit_clips_at_the_band_far_end_and_does_not_wind_up() -> None:
    law = _improved(feed_forward=False)
    for n in range(400):  # a large pull: the damper wants 1000/8e4 m/s → past FAR in 17 s
        out = law.step(n * T, _z(1000.0), REFERENCE)
    assert out.offset[2] == pytest.approx(FAR)
    assert out.diagnostics["seat_clipped"]
    # Anti-windup: within the filter's two-sample input memory of the reversal, the
    # command leaves the limit (a wound-up integrator would stay clipped for ~16 s).
    for n in range(400, 403):
        out = law.step(n * T, _z(-1000.0), REFERENCE)
    assert out.offset[2] < FAR
    # Without the limit the same pull goes past it.
    free = _improved(feed_forward=False, seat_limit=False)
    for n in range(400):
        out = free.step(n * T, _z(1000.0), REFERENCE)
    assert out.offset[2] > FAR


def test_latch_switch_holds_the_measured_travel() -> None:
    """The commands in the queue would press the seat crawl·τ deeper: the hold is where the
    joints say the arm is, not the last command."""
    law = _improved()
    events = ControlEvents(tighten_start=0.0)
    for n in range(100):
        before = law.step(n * T, _z(0.0), REFERENCE, events)
    measured = before.offset[2] - 0.002
    latched = ControlEvents(tighten_start=0.0, latched=True, measured_travel=measured)
    after = law.step(100 * T, _z(-3.0), REFERENCE, latched)
    assert after.diagnostics["latch_switched"]
    held = pose_offset(REFERENCE, after.pose)
    # (plus the latched spring's answer to the 3 N push: F/K = 3 µm)
    assert held[2] == pytest.approx(measured, abs=1e-5)
    np.testing.assert_allclose(held[:2], before.offset[:2], atol=1e-9)


def test_latch_switch_is_bumpless_and_switches_gains() -> None:
    law = _improved()
    events = ControlEvents(tighten_start=0.0)
    for n in range(100):
        before = law.step(n * T, _z(40.0), REFERENCE, events)
    latched = ControlEvents(tighten_start=0.0, latched=True)
    after = law.step(100 * T, _z(40.0), REFERENCE, latched)
    assert after.diagnostics["latch_switched"] and law.latched
    jump = pose_offset(before.pose, after.pose)
    assert np.max(np.abs(jump[:3])) < 0.004 * T * 3  # no step beyond a few cycles of v
    _, _, stiffness = law.filter.impedance
    np.testing.assert_array_equal(stiffness, CONFIG.control.improved.latched_impedance.stiffness)
    # Held: with the stiff latched spring a steady 40 N moves the tool by ~F/K only.
    for n in range(101, 400):
        last = law.step(n * T, _z(40.0), REFERENCE, latched)
    drift = pose_offset(before.pose, last.pose)[2]  # from the hold pose
    assert drift == pytest.approx(40.0 / 1.0e6, rel=1e-3)


def test_smith_predictor_subtracts_the_predicted_force() -> None:
    law = _improved(feed_forward=False, smith_predictor=True)
    lag = law.delay_cycles
    assert lag == 40
    offsets = []
    for n in range(lag + 5):
        out = law.step(n * T, _z(100.0), REFERENCE)
        offsets.append(out.offset[2])
    # At step n the correction is k̂·(a(n−1) − a(n−D)).
    expected = 1.0e4 * (offsets[-2] - offsets[-1 - lag])
    assert out.diagnostics["smith_correction"][2] == pytest.approx(expected, rel=1e-12)
    assert expected > 0


def test_make_law_refuses_an_unknown_name() -> None:
    assert make_law(CONFIG).name == CONFIG.control.law
    assert make_law(CONFIG, "improved").name == "improved"
    with pytest.raises(ValueError, match="law"):
        make_law(CONFIG, "magic")


def test_wrench_shape_is_checked() -> None:
    with pytest.raises(ValueError, match="shape"):
        make_law(CONFIG, "paper").step(0.0, np.zeros(3), REFERENCE)
