"""The controller's outcome is part of the verdict, on the real bench (issue 13, part 3).

Two Fig. 8 runs that the measurements alone judged wrongly before: an F/T dropout 25 s
after seating makes the controller trip (exit 4) while every force figure is already in
its limits — a FAIL now, not a PASS; a controller killed by SIGKILL mid-run — an ERROR
that names the signal and the bench time, with the windows it cut marked CUT, not FAIL.
The built-in scenarios' own outcomes are checked in test_docking_limits.py.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest

from hil.pytest_plugin import verdict_summary
from hil.scenario import MeasurementSpec, Scenario, load_scenario
from hil.scenario.controller_outcome import OUTCOME
from hil.scenario.measurements import Anchor, Window, results_by_name
from hil.scenario.spec import TimelineEntry, Trigger

pytestmark = pytest.mark.xdist_group("bench")

KILLER = Path(__file__).with_name("killed_controller.py")
KILL_AT_S = 20.0  # s of SYNC time: 17 s after the capture is enabled, long before seating
PERIOD_S = 0.05


def _dropout_after_seating() -> Scenario:
    """fig8_paper with the tool sensor silent for 100 cycles from 25 s after seating."""
    scenario = load_scenario("fig8_paper")
    entry = TimelineEntry(at=Trigger("event", event="seated", offset=25.0), action="fault",
                          fault="ft_dropout", args={"cycles": 100})
    return dataclasses.replace(scenario, name="fig8_dropout_after_seat", timeline=(entry,))


def test_a_trip_after_seating_fails_the_run_naming_expected_and_seen_exit(
        hil_run_scenario) -> None:
    record = hil_run_scenario(_dropout_after_seating(), plot=False)
    results = results_by_name(record.measurements)
    assert record.verdict == "FAIL", verdict_summary(record)
    outcome = results[OUTCOME]
    assert outcome.verdict == "FAIL"
    assert "expected exit 0 (done) with the docking done" in outcome.note
    assert "seen exit 4 (safety_trip: ft_stale" in outcome.note
    # the trip is the only thing wrong: every force figure of the Fig. 8 run is in limits
    assert all(m.verdict == "PASS" for m in record.measurements if m.name != OUTCOME)
    assert record.controller.exit_code == 4
    assert record.controller.outcome["trips"] == ["ft_stale"]
    assert record.location is not None
    stored = json.loads((record.location / "record.json").read_text())
    (row,) = [m for m in stored["measurements"] if m["name"] == OUTCOME]
    assert row["verdict"] == "FAIL" and "seen exit 4" in row["note"]


def _killed_mid_run() -> Scenario:
    """fig8_paper whose controller is SIGKILLed at 20 s, plus a window wholly before it."""
    scenario = load_scenario("fig8_paper")
    argv = (sys.executable, str(KILLER), f"{KILL_AT_S:g}", "run", "--config", "{config}",
            "--cycle-log", "{cycle_log}", "{bus_args}")
    early = MeasurementSpec(name="early_peak", kind="max", signal="contact_fz", unit="N",
                            window=Window(Anchor("start"), Anchor("time", time=10.0)),
                            high=1200.0)
    return dataclasses.replace(
        scenario, name="fig8_killed",
        controller=dataclasses.replace(scenario.controller, argv=argv),
        measurements=(early, *scenario.measurements))


def test_a_killed_controller_is_an_error_naming_signal_and_time_and_cuts_its_windows(
        hil_run_scenario) -> None:
    record = hil_run_scenario(_killed_mid_run(), plot=False)
    results = results_by_name(record.measurements)
    assert record.verdict == "ERROR", verdict_summary(record)
    outcome = results[OUTCOME]
    assert outcome.verdict == "ERROR"
    assert record.controller.exit_code == -9
    assert "the controller died at t = " in outcome.note and "SIGKILL" in outcome.note
    # The kill falls on the cycle of t = 20 s; the bench sees the process gone while it
    # waits for that cycle's set-points, at the next SYNC at the latest.
    assert outcome.window is not None
    died = outcome.window[0]
    assert KILL_AT_S <= died <= KILL_AT_S + 2 * PERIOD_S
    assert f"t = {died:g} s" in outcome.note
    assert results["early_peak"].verdict == "PASS"  # 0-10 s: wholly before the death
    fig8 = [m.name for m in load_scenario("fig8_paper").measurements]
    assert {results[name].verdict for name in fig8} == {"CUT"}, verdict_summary(record)
    assert all("cut by the controller's death" in results[name].note for name in fig8)
    assert record.controller.outcome["died"].startswith("killed by SIGKILL")
