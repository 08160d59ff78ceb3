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
* A 100 N/mm seat under the paper law: the first swing after seating passes the
  controller's 800 N force limit and it trips (quick stop of every axis, exit 4). After
  the trip the record must be physics: no force past the 1200 N adapter weight (the trip
  force is ~820 N, and with no input power the stored energy cannot grow), no lift-off.
  With the brakes the joints hold; with every brake removed (0x2F12 = 0, written by SDO)
  the joints coast against the latched seat and the plant's coupling of free joints
  (hil/plant/coupling.py) is what keeps it so. Before it the record showed ±8–9 kN, a
  130–190 mm adapter lift and a lift-off.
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


def _bench(tmp_path: Path, timeline: list[TimedAction], after_exit_s: float = 3.0,
           **plant: float) -> Bench:
    scenario = load_scenario("fig8_paper")
    settings, _ref, _topology = build_settings(scenario, tmp_path)
    docking = dataclasses.replace(settings.docking, **plant)
    settings = dataclasses.replace(settings, timeline=timeline, after_exit_s=after_exit_s,
                                   docking=docking, log_suffix=".asc")
    return Bench(settings, tmp_path)


def _run(tmp_path: Path, timeline: list[TimedAction], after_exit_s: float = 3.0,
         **plant: float) -> BenchResult:
    return _bench(tmp_path, timeline, after_exit_s, **plant).run()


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


def _remove_brakes(bench: Bench) -> None:
    assert bench.arm is not None
    for drive in bench.arm.drives:
        drive.write(0x2F12, 0, (0).to_bytes(4, "little"))  # holding torque 0: no brake


@pytest.mark.parametrize("brakes", [True, False], ids=["braked", "no-brakes"])
def test_a_trip_on_a_stiff_seat_leaves_a_physical_record(tmp_path: Path, brakes: bool) -> None:
    timeline = [] if brakes else [TimedAction("no brakes", _remove_brakes, time_s=0.0)]
    bench = _bench(tmp_path, timeline, seat_stiffness=1.0e5)
    result = bench.run()
    assert not result.errors, result.errors
    safe = _event_time(result, "safe_stop")
    assert safe is not None, "the controller did not trip"
    assert _event_time(result, "lift_off") is None
    after = [r for r in result.rows if r["t"] >= safe]
    assert len(after) >= 40
    assert max(abs(r["contact_fz"]) for r in after) < 1200.0
    assert max(r["adapter_lift"] for r in after) == 0.0
    assert bench.world is not None
    if not brakes:
        assert bench.world.coupled_steps >= 40  # the free joints were stepped coupled
