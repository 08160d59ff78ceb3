"""The paper and improved laws: sign convention, pose composition, each improved feature."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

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


def test_feed_forward_starts_one_delay_early_and_stops_at_the_seat() -> None:
    law = _improved()
    start, tau, v, seat = 10.0, CONFIG.delays.communication, 0.004, 0.2
    events = ControlEvents(tighten_start=start)
    travel = {}
    for n in range(round(70 / T)):
        t = n * T
        travel[n] = law.step(t, np.zeros(6), REFERENCE, events).diagnostics["feed_forward"]
    assert travel[round((start - tau - 1.0) / T)] == 0.0
    assert travel[round((start - tau + 1.0) / T)] == pytest.approx(v * 1.0, abs=1e-12)
    assert travel[round((start + 10.0) / T)] == pytest.approx(v * (10.0 + tau), abs=1e-12)
    assert travel[round(69.0 / T)] == pytest.approx(seat)
    steps = np.diff([travel[n] for n in sorted(travel)])
    assert np.all(steps >= 0) and np.max(steps) <= v * T * (1 + 1e-9)


def test_late_feed_forward_catches_up_without_a_jump() -> None:
    law = _improved()
    events = ControlEvents(tighten_start=0.0)  # known only now: profile already at v·τ
    feeds = [
        law.step(n * T, np.zeros(6), REFERENCE, events).diagnostics["feed_forward"]
        for n in range(200)
    ]
    steps = np.diff([0.0, *feeds])
    assert np.max(steps) <= 2 * 0.004 * T * (1 + 1e-9)
    assert feeds[-1] == pytest.approx(0.004 * (199 * T + 2.0))  # caught up with the profile


def test_seat_limit_clips_and_does_not_wind_up() -> None:
    law = _improved(feed_forward=False)
    for n in range(400):  # a large pull: the damper wants 1000/8e4 m/s → S in 16 s
        out = law.step(n * T, _z(1000.0), REFERENCE)
    assert out.offset[2] == pytest.approx(0.2)
    assert out.diagnostics["seat_clipped"]
    # Anti-windup: within the filter's two-sample input memory of the reversal, the
    # command leaves the seat (a wound-up integrator would stay clipped for ~16 s).
    for n in range(400, 403):
        out = law.step(n * T, _z(-1000.0), REFERENCE)
    assert out.offset[2] < 0.2
    # Without the limit the same pull goes past the seat.
    free = _improved(feed_forward=False, seat_limit=False)
    for n in range(400):
        out = free.step(n * T, _z(1000.0), REFERENCE)
    assert out.offset[2] > 0.2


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
