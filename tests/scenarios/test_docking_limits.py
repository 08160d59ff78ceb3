"""The timed docking scenarios with their force limits (issue 6, "the mission's docking force
limits"): the unmodified controller process against the emulated arm and its physics,
over the bridge, in lockstep.

Each test runs a built-in scenario (hil/scenario/data/) through the pytest plugin and
checks both the record's verdict and, by name, the measurements the issue lists, so a
scenario file whose limits drifted from the issue would fail here too. The limits are the
issue's and SPEC section 4's figures; none was tuned to the result:

* Fig. 8, paper law: plateau = B·v = 80 N·s/mm · 4 mm/s = 320 N ± 10 %; post-seat swing
  ≤ 100 N; back within ±10 N of zero within 25 s of seating; peak under the 1200 N weight.
* Fig. 7, paper law: peak 339 N, plateau 275 N, post-seat swing ~200 N, each ± 15 %.
* Improved law on Fig. 8: peak ≤ 100 N, post-seat |F| ≤ 20 N, no ringing.
* Faults during tightening: every axis stopped within the bound the scenario states
  (derived in its description from the controller's cycle and time-outs), the contact
  force under the controller's 800 N limit afterwards, no lift-off.
"""

from __future__ import annotations

import numpy as np
import pytest

from hil.pytest_plugin import verdict_summary
from hil.scenario import RunRecord, load_scenario
from hil.scenario.measurements import results_by_name
from hil.scenario.series import Series

# One bench at a time across xdist workers (tox: --dist loadgroup): real-time runs need
# the CPU a second bench and its controller would take on a 2-core machine.
pytestmark = pytest.mark.xdist_group("bench")

B_V = 80.0e3 * 0.004  # N: the pure damper's steady force on the Fig. 8 pull-in


def _value(record: RunRecord, name: str) -> float:
    result = results_by_name(record.measurements)[name]
    assert result.value is not None, f"{name}: {result.note}"
    return float(result.value)


@pytest.mark.hil_slow
@pytest.mark.hil_scenario("fig8_paper")
def test_fig8_paper_law_meets_the_force_limits(hil_record: RunRecord) -> None:
    assert hil_record.verdict == "PASS", verdict_summary(hil_record)
    assert _value(hil_record, "plateau_force") == pytest.approx(B_V, rel=0.10)
    assert _value(hil_record, "post_seat_swing") <= 100.0
    assert _value(hil_record, "post_seat_settling") <= 25.0
    assert _value(hil_record, "peak_force") < 1200.0
    assert hil_record.controller.exit_code == 0  # docking done
    outcome = results_by_name(hil_record.measurements)["controller_outcome"]
    assert outcome.verdict == "PASS" and "sequence state done" in outcome.note


@pytest.mark.hil_slow
@pytest.mark.hil_scenario("fig7_paper")
def test_fig7_paper_law_matches_the_spec_figures(hil_record: RunRecord) -> None:
    assert hil_record.verdict == "PASS", verdict_summary(hil_record)
    assert _value(hil_record, "peak_force") == pytest.approx(339.0, rel=0.15)
    assert _value(hil_record, "plateau_force") == pytest.approx(275.0, rel=0.15)
    assert _value(hil_record, "post_seat_swing") == pytest.approx(200.0, rel=0.15)


@pytest.mark.hil_slow
@pytest.mark.hil_scenario("fig8_improved")
def test_improved_law_keeps_the_force_low(hil_record: RunRecord) -> None:
    assert hil_record.verdict == "PASS", verdict_summary(hil_record)
    assert _value(hil_record, "peak_force") <= 100.0
    assert _value(hil_record, "post_seat_force") <= 20.0
    assert _value(hil_record, "ringing") <= 2


# Node reboot: the controller's reaction "abort" is a sequence abort (exit 1), the others
# are safety trips (exit 4): controller/runtime/run.py ExitCode.
FAULTS = {
    "fault_drive": 4,
    "fault_ft_dropout": 4,
    "fault_heartbeat": 4,
    "fault_sync": 4,
    "fault_frame_loss": 4,
    "fault_reboot": 1,
}


@pytest.mark.parametrize("scenario", sorted(FAULTS))
def test_every_fault_ends_in_a_safe_stop_within_its_bound(hil_run_scenario, scenario: str) -> None:
    record = hil_run_scenario(scenario)
    assert record.verdict == "PASS", verdict_summary(record)
    events = [e.name for e in record.events]
    assert events.index("fault") < events.index("safe_stop")
    result = results_by_name(record.measurements)["fault_to_safe_stop"]
    assert result.value is not None and result.high is not None
    assert result.value <= result.high
    assert _value(record, "force_after_stop") < 800.0
    assert record.controller.exit_code == FAULTS[scenario]
    # the trip (or abort) is what the scenario expects, so it is judged, and passes
    expected = load_scenario(scenario).expectation
    assert expected.exit == FAULTS[scenario]
    outcome = results_by_name(record.measurements)["controller_outcome"]
    assert outcome.verdict == "PASS", outcome.note
    if expected.trip:
        assert record.controller.outcome["trips"][0] in expected.trip
    _held_after_the_safe_stop(record)


def _held_after_the_safe_stop(record: RunRecord) -> None:
    """Issue 13: once every axis is stopped and its brake holds (0x2F10 = 40 ms, plus one
    SYNC), the tool tip does not move, and the record has no docking event (seated, latch,
    lift-off) after the safe stop. Stuck brakes leave only rounding: the bound is a tenth of
    one encoder count at the tip (2π/(4096·16000) rad × the 7.9 m arm = 0.76 µm)."""
    safe = next(e.t for e in record.events if e.name == "safe_stop")
    assert not [e.name for e in record.events
                if e.t > safe and e.name in ("seated", "latch", "lift_off")]
    path = record.path(record.series_path)
    assert path is not None
    series = Series.from_csv(path)
    t = series.column("t")
    tip = np.column_stack([series.column(k) for k in ("tool_x", "tool_y", "tool_z")])
    held = tip[t >= safe + 0.040 + 0.05]
    assert len(held) >= 10
    assert float(np.abs(held - held[0]).max()) <= 0.1 * 2 * np.pi / (4096 * 16000) * 7.914
