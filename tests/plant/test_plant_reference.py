"""The plant against the SPEC §4 linear model: the paper's admittance (written here as a
reference, plant_rig.run_admittance_loop) over an ideal position arm and a pure delay.

Tolerances, derived (docs/plant.md §Validation):

* Plateau. With K = 0 the Tustin filter's response to a constant force F is an exact ramp
  of F/B per second (ω1 + ω2 + ω3 = 0, −(ω2 + 2ω3) = 4BT), so the steady state is B·v with
  no discretisation error. The loop's transient decays with the rightmost root of
  s + (k/B)e^(−sτ) = 0, s = W₀(−kτ/B)/τ: −0.40 ± 0.39j s⁻¹ for Fig. 8 (k/B = 1/4 s⁻¹,
  τ = 2 s), so 320 N·e^(−0.40·40 s) < 1e-4 N by the 10 s before seating; −0.135 ± 0.28j s⁻¹
  for Fig. 7, 275 N·e^(−0.135·50 s) ≈ 0.3 N at seating. Tolerance 1 N.
* Post-seat swing. Continuous estimate k_seat·v·τ: the arm keeps coming at v for one delay
  after the force vanishes. The latch falls somewhere inside a 50 ms sample, and the force
  the controller acts on changes one sample later, so the travel is uncertain by ±v·T:
  ±k_seat·v·T = ±2 N (Fig. 8), ±2.5 N (Fig. 7).
* Peak (Fig. 7, oscillatory loop, kτ/B = 0.73): a property of the linear loop, ±1 %.
"""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise

import numpy as np
import pytest
from plant_rig import run_admittance_loop, sra7_table

from hil.plant.dh_chain import DHChain
from hil.plant.docking import adapter_below_tool, rpy_matrix
from hil.plant.reference import REFERENCE_RUNS, load_reference_run


def _run(name: str, duration_s: float = 120.0, **overrides: float):
    ref = load_reference_run(name)
    z = ref.admittance_z
    params = replace(ref.docking, **overrides)
    result = run_admittance_loop(
        params,
        ref.start_height,
        z.mass,
        z.damping,
        z.stiffness,
        ref.comm_delay_s,
        ref.sync_period_us,
        duration_s,
    )
    return ref, result


def _settle_s(t: np.ndarray, f: np.ndarray, start: int, band: float) -> float:
    outside = np.nonzero(np.abs(f[start:]) > band)[0]
    return 0.0 if len(outside) == 0 else float(t[start + outside[-1]] - t[start])


@pytest.mark.parametrize("name", REFERENCE_RUNS)
def test_reference_files_load_and_place_the_adapter_below_the_start_pose(name: str) -> None:
    ref = load_reference_run(name)
    assert ref.sync_period_us == 50_000
    chain = DHChain.from_table(sra7_table())
    pose = chain.tool_pose(list(ref.start_joint_angles))
    placed = adapter_below_tool(ref.docking, pose, ref.start_height)
    np.testing.assert_allclose(placed.adapter_position, ref.docking.adapter_position, atol=1e-9)
    np.testing.assert_allclose(
        rpy_matrix(placed.adapter_rpy_deg), rpy_matrix(ref.docking.adapter_rpy_deg), atol=1e-12
    )


def test_unknown_reference_name_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown reference run"):
        load_reference_run("fig9")


def test_fig8_bench_run_gives_the_spec_linear_model() -> None:
    ref, r = _run("fig8_bench")
    b_v = ref.admittance_z.damping * ref.docking.tighten_speed * 1e3  # N·s/mm × mm/s
    assert b_v == ref.expected["plateau_N"] == 320.0
    assert r.latch_index < len(r.t)
    before = r.fz[r.latch_index - 200 : r.latch_index]  # the 10 s before seating
    assert np.all(np.abs(before - b_v) < 1.0)
    # k_cable·τ/B = 0.5: a small overshoot, like the bench's "max 340 N" (reported, not a
    # linear-model figure, hence the loose bound).
    assert b_v < r.fz[: r.latch_index].max() <= ref.expected["peak_N"]
    swing = -r.fz[r.latch_index :].min()
    expected_swing = ref.docking.seat_stiffness * 1e-3 * 4.0 * ref.comm_delay_s
    assert expected_swing == pytest.approx(ref.expected["post_seat_swing_N"])
    assert abs(swing - expected_swing) <= 2.0
    assert r.fz[r.latch_index :].max() < 1.0  # drops to 0 and swings to the seat side only
    settle = _settle_s(r.t, r.fz, r.latch_index, 0.05 * b_v)
    assert settle <= ref.expected["settle_s"]
    # What the recorder sees: cable de-tensioned and reel stopped at the latch; L measured.
    latched = r.samples[r.latch_index :]
    assert all(s.cable_tension == 0.0 for s in latched)
    assert len({s.cable_free_length for s in latched}) == 1
    assert all(s.lever_arm == pytest.approx(0.5 + s.gap, abs=1e-12) for s in r.samples)
    assert not any(s.adapter_airborne for s in r.samples)


def test_fig7_simulink_run_gives_the_spec_linear_model() -> None:
    ref, r = _run("fig7_simulink")
    b_v = ref.admittance_z.damping * ref.docking.tighten_speed * 1e3
    assert b_v == ref.expected["plateau_N"] == 275.0
    assert r.fz[: r.latch_index].max() == pytest.approx(ref.expected["peak_N"], rel=0.01)
    assert abs(r.fz[r.latch_index - 1] - b_v) < 1.0
    swing = -r.fz[r.latch_index :].min()
    assert abs(swing - ref.expected["post_seat_swing_N"]) <= 2.5
    assert _settle_s(r.t, r.fz, r.latch_index, 0.05 * b_v) <= ref.expected["settle_s"]


def _window_peaks(result, seconds: float = 10.0) -> list[float]:
    f = np.abs(result.fz[result.latch_index :])
    n = round(seconds / 0.05)
    return [float(f[i : i + n].max()) for i in range(0, len(f) - n + 1, n)]


def test_fig8_stability_limit_of_the_seat_stiffness() -> None:
    """B_crit ≈ (2/π)·k·τ: with B = 80 N·s/mm and τ = 2 s, k_crit = π·B/(2τ) ≈ 63 N/mm."""
    _, stable = _run("fig8_bench", 180.0, seat_stiffness=55.0e3)
    peaks = _window_peaks(stable)
    assert all(b < a for a, b in pairwise(peaks))  # rings, dies out
    assert peaks[-1] < 5.0
    _, unstable = _run("fig8_bench", 180.0, seat_stiffness=70.0e3)
    peaks = _window_peaks(unstable)
    assert peaks[1] > 1.3 * peaks[0] and peaks[2] > 1.3 * peaks[1]  # grows …
    assert min(peaks[3:]) > 1000.0  # … until lifting the 1200 N adapter bounds it
    assert any(s.lift_off_us is not None for s in unstable.samples)
