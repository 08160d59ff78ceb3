"""After a safe stop the arm holds within its brakes' physics (issue 13, part 1), and the
post-trip part of a record is physics (part 2): the unmodified controller process against
the emulated arm, in lockstep, on variants of the built-in fig8_paper scenario made here
(the scenario files are not changed).

* Controller killed 39 s into fig8_paper (mid-tightening): the Maestros see the master's
  heartbeat stop and quick-stop every axis (0x6007 → quick stop option 2 → switch on
  disabled), each drive's brake engages (0x2F10 after the stop), the reel interlock stops
  the cable. With the cable's free length held the contact force stays the tension of the
  moment (≈ B·v = 320 N ≈ 2.5 kN·m at the joints), under the 4 kN·m holding torque: the
  joints stick, so the tool tip does not move once every brake holds, and the effector
  never reaches the seat (it was ~70 mm above it) — no ``seated`` / ``latch`` event.
  Before the fix the joints coasted: the tip fell 120 mm and the record showed a seat.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hil.bench.runner import Bench, BenchResult, TimedAction
from hil.bench.session import build_settings
from hil.scenario.spec import load_scenario

pytestmark = [pytest.mark.xdist_group("bench"), pytest.mark.hil_slow]

KILL_AT_S = 39.0
ENGAGE_S = 0.040  # 0x2F10 default


def _kill_controller(bench: Bench) -> None:
    assert bench.controller is not None and bench.controller.process is not None
    bench.controller.process.kill()


def _run(tmp_path: Path, timeline: list[TimedAction], after_exit_s: float = 3.0,
         **plant: float) -> BenchResult:
    scenario = load_scenario("fig8_paper")
    settings, _ref, _topology = build_settings(scenario, tmp_path)
    docking = dataclasses.replace(settings.docking, **plant)
    settings = dataclasses.replace(settings, timeline=timeline, after_exit_s=after_exit_s,
                                   docking=docking, log_suffix=".asc")
    return Bench(settings, tmp_path).run()


def _event_time(result: BenchResult, name: str) -> float | None:
    event = result.first(name)
    return None if event is None else event.t


def test_a_killed_controller_leaves_the_arm_held_by_its_brakes(tmp_path: Path) -> None:
    result = _run(tmp_path, [TimedAction("kill", _kill_controller, time_s=KILL_AT_S)])
    assert not result.errors, result.errors
    safe = _event_time(result, "safe_stop")
    assert safe is not None and KILL_AT_S <= safe <= KILL_AT_S + 1.0
    for name in ("seated", "latch", "lift_off"):
        assert _event_time(result, name) is None, f"{name} after the safe stop"
    t = np.array([r["t"] for r in result.rows])
    tip = np.array([[r["tool_x"], r["tool_y"], r["tool_z"]] for r in result.rows])
    held = t >= safe + ENGAGE_S + 0.05  # every brake closed (one SYNC of margin)
    assert held.sum() >= 40  # ≥ 2 s of record with the arm on its brakes
    drift = np.linalg.norm(tip[held] - tip[held][0], axis=1).max()
    assert drift <= 1e-9  # stuck brakes: no motion at all
    after_kill = np.linalg.norm(tip[t >= KILL_AT_S] - tip[t >= KILL_AT_S][0], axis=1).max()
    assert after_kill <= 0.005  # the quick-stop ramp's few millimetres, not 120 mm
    seat = max(r["seat_force"] for r in result.rows if r["t"] >= KILL_AT_S)
    assert seat == 0.0
