"""SPEC §4's linear-model checks, run through the real control-law classes: the units work.

The plant is deliberately tiny and one-dimensional (the docking axis, tool z; + toward the
adapter): the arm's tool position is the commanded one `delay` seconds earlier (pure delay,
whole cycles), a tension-only cable pulls the end effector in, its winch end moving at v
until the seat travel S is reached, and a seat spring pushes back once the tool passes S.
The force on the end effector, + toward the adapter, is the law's contact force F_z:

    F = k_cable·max(0, s(t) − x) − k_seat·max(0, x − S),  s(t) = min(v·t, S).

SPEC's figures are in N, mm, s; every number here is SI (10 N/mm = 1e4 N/m, 80 N·s/mm =
8e4 N·s/m). With the paper's B misread as 80 N·s/m the plateau would be 0.32 N.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.config import ImpedanceParameters, load_config
from controller.control.frames import pose_offset
from controller.control.laws import ControlEvents, ImprovedLaw, PaperLaw, improved_settings

T = 0.05


def _impedance(mass_z: float, damping_z: float) -> ImpedanceParameters:
    base = load_config().control.impedance
    mass = list(base.mass)
    damping = list(base.damping)
    mass[2], damping[2] = mass_z, damping_z
    return dataclasses.replace(base, mass=tuple(mass), damping=tuple(damping))


@dataclasses.dataclass
class Run:
    t: np.ndarray
    force: np.ndarray
    position: np.ndarray  # the arm's actual tool travel along z
    latch_time: float | None


def simulate(
    law: PaperLaw | ImprovedLaw,
    *,
    delay: float,
    speed: float,
    seat: float,
    k_cable: float,
    k_seat: float,
    duration: float,
    pull_start: float = 0.0,
    known_start: float | None = None,
    latch_tolerance: float = 0.002,
    latch_force: float = 150.0,
    bilateral: bool = False,
) -> Run:
    """Closed loop of law and plant; `bilateral`: a linear spring k_seat about S instead.

    The tool is where the command of `delay` seconds (at least one cycle) ago sent it.
    """
    lag = max(1, round(delay / T))
    cycles = round(duration / T)
    commanded = np.zeros(cycles)
    actual = np.zeros(cycles)
    force = np.zeros(cycles)
    reference = np.eye(4)
    latched, run, latch_time = False, 0, None
    for n in range(cycles):
        t = n * T
        x = commanded[n - lag] if n >= lag else 0.0
        actual[n] = x
        if bilateral:
            f = k_seat * (seat - x)
        else:
            s = min(speed * max(0.0, t - pull_start), seat)
            f = k_cable * max(0.0, s - x) - k_seat * max(0.0, x - seat)
        force[n] = f
        if not latched:
            run = run + 1 if (x >= seat - latch_tolerance and abs(f) <= latch_force) else 0
            if run >= 3:
                latched, latch_time = True, t
        wrench = np.array([0.0, 0.0, f, 0.0, 0.0, 0.0])
        out = law.step(t, wrench, reference, ControlEvents(known_start, latched))
        commanded[n] = pose_offset(reference, out.pose)[2]
    return Run(np.arange(cycles) * T, force, actual, latch_time)


def characteristic_polynomial(k: float, mass: float, damping: float, delay: float) -> np.ndarray:
    """z^D·(ω1 z² + ω2 z + ω3) + k·T²·(z + 1)²: the admittance (K = 0) closed by a spring
    k through D = delay/T cycles of pure delay."""
    lag = max(1, round(delay / T))
    poly = np.zeros(lag + 3)
    poly[:3] = [4 * mass + 2 * damping * T, -8 * mass, 4 * mass - 2 * damping * T]
    poly[-3:] += k * T * T * np.array([1.0, 2.0, 1.0])
    return poly


def spectral_radius(k: float, mass: float, damping: float, delay: float) -> float:
    return float(np.max(np.abs(np.roots(characteristic_polynomial(k, mass, damping, delay)))))


# --- Fig. 8: the bench run --------------------------------------------------------------

FIG8 = dict(delay=2.0, speed=0.004, seat=0.200, k_cable=1.0e4, k_seat=1.0e4)


@pytest.mark.parametrize("delay", [T, 2.0])
def test_fig8_plateau_is_b_times_v(delay: float) -> None:
    """Plateau B·v = 8e4 N·s/m × 4e-3 m/s = 320 N, whatever the delay (SPEC §3, §4); the
    shortest delay is the one cycle any sampled loop has.

    Tolerance: the cable phase is linear (F > 0 throughout), its error Bv − F(n) starts at
    Bv and decays with the closed loop's slowest root ρ (computed here from the
    characteristic polynomial, 0.9911 per cycle for 2 s); allowing modal amplitudes up to
    twice the initial error gives |F(n) − Bv| ≤ 2·Bv·ρⁿ (0.2 N at 45 s).
    """
    law = PaperLaw(_impedance(500.0, 8.0e4), T)
    params = {**FIG8, "delay": delay}
    run = simulate(law, duration=49.0, **params)
    plateau = 8.0e4 * 0.004
    assert plateau == pytest.approx(320.0)
    rho = spectral_radius(1.0e4, 500.0, 8.0e4, delay)
    for t_check in (30.0, 45.0):
        n = round(t_check / T)
        bound = 2 * plateau * rho**n
        assert abs(run.force[n] - plateau) <= bound, (t_check, run.force[n], bound)
    assert np.all(run.force >= 0.0)  # the cable never went slack: the linear model holds
    assert np.max(run.force) <= plateau * (1 + 1e-9)  # kτ/B = 0.25: no overshoot at 10 N/mm


def test_fig8_after_seating_force_returns_to_zero_and_latches() -> None:
    law = PaperLaw(_impedance(500.0, 8.0e4), T)
    run = simulate(law, duration=120.0, **FIG8)
    assert run.latch_time is not None and 50.0 < run.latch_time < 90.0
    tail = run.force[run.t > run.latch_time + 30.0]
    assert np.max(np.abs(tail)) < 1.0


# --- Fig. 7: the Simulink run -----------------------------------------------------------


def test_fig7_peak_and_plateau() -> None:
    """4 s delay, 5 mm/s, 10 N/mm, B 55 N·s/mm: SPEC §4 predicts peak 339 N, plateau 275 N.

    SPEC rounds to 1 N; sampling a smooth peak every 50 ms misses its top by at most
    ½·|F''|·(T/2)² (< 0.01 N here), so ±1 N covers the rounding with room to spare.
    """
    law = PaperLaw(_impedance(500.0, 5.5e4), T)
    run = simulate(
        law, delay=4.0, speed=0.005, seat=0.250, k_cable=1.0e4, k_seat=1.0e4, duration=49.0
    )
    assert np.max(run.force) == pytest.approx(339.0, abs=1.0)
    assert run.force[-1] == pytest.approx(275.0, abs=1.0)  # B·v = 55 × 5 N


# --- the stability limit ----------------------------------------------------------------


def test_critical_stiffness_matches_b_crit_rule() -> None:
    """B_crit ≈ 0.64·k·delay (SPEC §4): the damper closed through a delay τ loses its
    phase margin where ωτ = π/2 at the crossover ω = k/B, so k_crit = (π/2)·B/τ; the
    mass adds a lag φ = atan(M·ω/B) (0.005 rad here), giving k_crit = B·(π/2 − φ)/τ.
    The discrete loop's spectral radius must cross 1 there (within 0.1 %)."""
    mass, damping, delay = 500.0, 8.0e4, 2.0
    low, high = 1.0e4, 1.0e5
    assert (
        spectral_radius(low, mass, damping, delay) < 1 < spectral_radius(high, mass, damping, delay)
    )
    for _ in range(50):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if spectral_radius(mid, mass, damping, delay) < 1 else (low, mid)
    omega = math.pi / (2 * delay)
    predicted = damping * (math.pi / 2 - math.atan(mass * omega / damping)) / delay
    assert low == pytest.approx(predicted, rel=1e-3)
    assert 62.0e3 < low < 63.5e3  # "tolerates below ~63 N/mm"
    assert damping / (low * delay) == pytest.approx(0.64, abs=0.005)


@pytest.mark.parametrize(("k_seat", "stable"), [(55.0e3, True), (70.0e3, False)])
def test_seat_stiffness_stability_in_the_time_domain(k_seat: float, stable: bool) -> None:
    """The same loop through the real PaperLaw: 55 N/mm rings down, 70 N/mm diverges."""
    law = PaperLaw(_impedance(500.0, 8.0e4), T)
    run = simulate(
        law,
        delay=2.0,
        speed=0.0,
        seat=0.01,
        k_cable=0.0,
        k_seat=k_seat,
        duration=150.0,
        bilateral=True,
    )
    early = np.max(np.abs(run.force[(run.t > 10) & (run.t < 30)]))
    late = np.max(np.abs(run.force[run.t > 130]))
    assert bool(late < 0.5 * early) is stable, (early, late)


# --- the improved law on the same plant ---------------------------------------------------


def test_improved_law_beats_the_paper_on_fig8() -> None:
    """Feed-forward one delay early (pull-in known to start 3 s after capture), seat limit
    and latch switch: force stays far below the paper's 320 N and settles without ringing."""
    settings = improved_settings(load_config())
    law = ImprovedLaw(settings)
    run = simulate(law, duration=90.0, pull_start=3.0, known_start=3.0, **FIG8)
    assert np.max(np.abs(run.force)) < 50.0
    assert run.latch_time is not None
    after = run.force[run.t > run.latch_time]
    assert np.max(np.abs(after)) < 10.0
    assert np.max(run.position) <= 0.200 + 1e-12  # never commanded past the seat


def test_improved_law_with_a_late_start_and_a_wrong_delay_estimate() -> None:
    """Pull-in detected only as it starts, plant delay 2.3 s against the 2.0 s estimate:
    the feed-forward catches up at 2v; the peak stays near k·v·τ and the plateau falls."""
    settings = dataclasses.replace(improved_settings(load_config()), smith_predictor=True)
    law = ImprovedLaw(settings)
    run = simulate(law, duration=90.0, known_start=0.0, **{**FIG8, "delay": 2.3})
    peak = 1.0e4 * 0.004 * 2.3  # k·v·τ = 92 N: the cable runs a delay ahead of the arm
    assert np.max(run.force) <= peak + 1.0
    assert abs(run.force[round(40.0 / T)]) < 5.0
    assert run.latch_time is not None
    assert np.max(np.abs(run.force[run.t > run.latch_time])) < 10.0
