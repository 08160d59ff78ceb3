"""The controller's outcome (hil/scenario/controller_outcome.py): ``expect:`` parsing and
its errors, what the harness reads from the exit code and the cycle log, the judgement,
the windows a death cuts, and the outcome row in every output (no bench: the runs are in
tests/scenarios/test_controller_outcome_runs.py)."""

from __future__ import annotations

import dataclasses
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.control.safety import TripReason
from controller.runtime.run import ExitCode
from hil.commands.scenario_output import run_summary, suite_table
from hil.scenario import (
    EventLog,
    MeasurementResult,
    MeasurementSpec,
    RunRecord,
    ScenarioError,
    controller_outcome,
    load_scenario,
    outcome,
)
from hil.scenario.controller_outcome import (
    EXIT_NAMES,
    OUTCOME,
    TRIP_REASONS,
    Expectation,
    SeenOutcome,
    cut_windows,
    judge,
    read_cycle_log,
    seen_outcome,
)
from hil.scenario.measurements import Anchor, Window
from hil.scenario.report import write_html, write_junit, write_summary_json

BASE = "name: tiny\nbench: {plant: fig8_bench, duration: 6.0}\n"
DOCKED = Expectation.default("controller_exit")  # exit 0 with the docking done


# ====================================================================== the controller's words


def test_the_trip_reasons_and_exit_names_are_the_controllers() -> None:
    """hil cannot import the controller; this test can, and keeps the two lists equal."""
    assert set(TRIP_REASONS) == {reason.name.lower() for reason in TripReason}
    assert {int(code): code.name.lower() for code in ExitCode} == EXIT_NAMES


# ====================================================================== expect: in a file


def _load(tmp_path: Path, extra: str) -> object:
    path = tmp_path / "tiny.yaml"
    path.write_text(BASE + extra, encoding="utf-8")
    return load_scenario(path)


@pytest.mark.parametrize(("extra", "message"), [
    ("expect: [0]\n", "expect: expected a mapping, got list"),
    ("expect: {trip: [emcy]}\n", "expect.exit: required key is missing"),
    ("expect: {exit: 3}\n", "expect.exit: expected 0 (done), 1 (aborted), 4 (safety_trip) or "
                            "running, got 3"),
    ("expect: {exit: true}\n", "expect.exit: expected 0 (done)"),
    ("expect: {exit: '0'}\n", "expect.exit: expected 0 (done)"),
    ("expect: {exit: 4.0}\n", "expect.exit: expected 0 (done)"),
    ("expect: {exit: [4]}\n", "expect.exit: expected 0 (done)"),
    ("expect: {exit: Running}\n", "expect.exit: expected 0 (done)"),
    ("expect: {exit: 0, trips: [emcy]}\n", "expect.trips: unknown key; expected one of exit, "
                                           "trip, reason, docking"),
    ("expect: {exit: 4, trip: [ft_stal]}\n", "expect.trip[0]: expected one of contact_force"),
    ("expect: {exit: 4, trip: ft_stale}\n", "expect.trip: expected a list, got str"),
    ("expect: {exit: 4, trip: []}\n", "expect.trip: expected a non-empty list"),
    ("expect: {exit: 0, trip: [emcy]}\n", "expect.trip: a trip is expected only with exit 4"),
    ("expect: {exit: 4, docking: done}\n", "expect.docking: docking done goes with exit 0"),
    ("expect: {exit: 0, docking: finished}\n", "expect.docking: expected one of done"),
    ("expect: {exit: 1, reason: ''}\n", "expect.reason: expected a non-empty string"),
])
def test_a_bad_expect_names_file_and_dotted_key(tmp_path: Path, extra: str,
                                                message: str) -> None:
    with pytest.raises(ScenarioError) as caught:
        _load(tmp_path, extra)
    text = str(caught.value)
    assert text.startswith(f"{tmp_path / 'tiny.yaml'}: ") and message in text
    assert "\n" not in text


def test_the_default_follows_how_the_run_stops(tmp_path: Path) -> None:
    docking = _load(tmp_path, "")
    assert docking.expect is None  # type: ignore[attr-defined]
    assert docking.expectation == Expectation(exit=0, docking="done")  # type: ignore[attr-defined]
    for stop in ("stop: {on: duration}\n", "stop: {on: event, event: latch}\n"):
        assert _load(tmp_path, stop).expectation == Expectation(  # type: ignore[attr-defined]
            exit="running", docking=None)


def test_the_built_in_scenarios_state_their_outcomes() -> None:
    faults = {"fault_drive": ("emcy",), "fault_ft_dropout": ("ft_stale",),
              "fault_heartbeat": ("heartbeat_lost",), "fault_sync": ("sync_lost",),
              "fault_frame_loss": ("emcy", "ft_stale")}
    for name, trips in faults.items():
        assert load_scenario(name).expectation == Expectation(exit=4, trip=trips,
                                                               docking=None), name
    reboot = load_scenario("fault_reboot").expectation
    assert (reboot.exit, reboot.reason) == (1, "rebooted")
    for name in ("fig8_paper", "fig7_paper", "fig8_improved", "misalignment"):
        assert load_scenario(name).expectation == Expectation(exit=0, docking="done"), name
    for child in load_scenario("seat_sweep").expand():
        assert child.expectation == Expectation(exit=0, docking="done")
    assert load_scenario("bus_budget").expectation.exit == "running"


def test_the_record_form_reads_back_to_the_same_expectation(tmp_path: Path) -> None:
    scenario = _load(tmp_path, "expect: {exit: 4, trip: [emcy, ft_stale], reason: EMCY}\n")
    mapping = scenario.to_mapping()  # type: ignore[attr-defined]
    assert mapping["expect"] == {"exit": 4, "trip": ["emcy", "ft_stale"], "reason": "EMCY"}
    assert Expectation.from_mapping(mapping["expect"]) == scenario.expect  # type: ignore[attr-defined]


# ====================================================================== what was seen


def _cycle_log(tmp_path: Path, *lines: dict | str) -> Path:
    path = tmp_path / "controller.cycles.jsonl"
    path.write_text("".join((line if isinstance(line, str) else json.dumps(line)) + "\n"
                            for line in lines), encoding="utf-8")
    return path


CYCLE = {"cycle": 1, "t": 0.05, "state": "tighten", "trips": []}
STALE = {"cycle": 700, "t": 35.0, "state": "tighten",
         "trips": [{"reason": "ft_stale", "detail": "3 consecutive unusable F/T samples"},
                   {"reason": "emcy", "detail": "EMCY 0xFF02"}]}
END_TRIP = {"event": "end", "exit_code": 4, "reason": "stale F/T samples: 3 consecutive",
            "cycle": 701, "state": "aborted"}
END_DONE = {"event": "end", "exit_code": 0, "reason": "docking done", "cycle": 1900,
            "state": "done"}


def _events(exit_at: float | None = None, started: bool = True) -> EventLog:
    log = EventLog()
    if started:
        log.record("control_start", 0.0, 0)
    if exit_at is not None:
        log.record("controller_exit", exit_at, round(exit_at / 0.05))
    return log


def test_the_cycle_log_gives_the_end_line_and_the_first_tripping_cycle(tmp_path: Path) -> None:
    path = _cycle_log(tmp_path, CYCLE, STALE, {**STALE, "trips": [{"reason": "emcy"}]},
                      END_TRIP)
    end, trips = read_cycle_log(path)
    assert end == END_TRIP
    assert [t["reason"] for t in trips] == ["ft_stale", "emcy"]
    cut_short = _cycle_log(tmp_path, CYCLE, STALE, '{"cycle": 702, "t": 35.1, "sta')
    assert read_cycle_log(cut_short) == (None, STALE["trips"])  # a line a kill cut: skipped


def test_a_trip_where_docking_was_expected_fails_naming_both(tmp_path: Path) -> None:
    seen = seen_outcome(4, stopped_by_bench=False, events=_events(35.05), end_t=36.0,
                        cycle_log=_cycle_log(tmp_path, CYCLE, STALE, END_TRIP))
    result = judge(DOCKED, seen)
    assert result.name == OUTCOME and result.verdict == "FAIL"
    assert (result.value, result.low, result.high) == (4.0, 0.0, 0.0)
    assert result.note.startswith("expected exit 0 (done) with the docking done; seen exit 4 "
                                  "(safety_trip: ft_stale, emcy: 3 consecutive unusable F/T "
                                  "samples) at t = 35.05 s")
    assert judge(Expectation(exit=4, trip=("ft_stale",)), seen).verdict == "PASS"
    other = judge(Expectation(exit=4, trip=("emcy", "heartbeat_lost")), seen)
    assert other.verdict == "FAIL" and "first trip ft_stale, not emcy or heartbeat_lost" in (
        other.note)


def test_docking_done_is_the_end_line_state_done(tmp_path: Path) -> None:
    done = seen_outcome(0, stopped_by_bench=False, events=_events(95.0), end_t=96.0,
                        cycle_log=_cycle_log(tmp_path, CYCLE, END_DONE))
    assert judge(DOCKED, done).verdict == "PASS"
    max_time = seen_outcome(0, stopped_by_bench=False, events=_events(95.0), end_t=96.0,
                            cycle_log=_cycle_log(tmp_path, CYCLE, {**END_DONE,
                                                                   "state": "tighten"}))
    result = judge(DOCKED, max_time)
    assert result.verdict == "FAIL" and "sequence state tighten, not done" in result.note
    assert judge(Expectation(exit=0, docking=None), max_time).verdict == "PASS"
    no_log = seen_outcome(0, stopped_by_bench=False, events=_events(95.0), end_t=96.0,
                          cycle_log=tmp_path / "absent.jsonl")
    assert judge(DOCKED, no_log).verdict == "FAIL"


def test_the_reason_text_is_matched_in_the_end_line(tmp_path: Path) -> None:
    end = {"event": "end", "exit_code": 1, "reason": "node maestro_b (node 2) rebooted mid-run",
           "state": "aborted"}
    seen = seen_outcome(1, stopped_by_bench=False, events=_events(24.0), end_t=25.0,
                        cycle_log=_cycle_log(tmp_path, CYCLE, end))
    assert judge(Expectation(exit=1, reason="rebooted", docking=None), seen).verdict == "PASS"
    wrong = judge(Expectation(exit=1, reason="capture", docking=None), seen)
    assert wrong.verdict == "FAIL" and "does not contain 'capture'" in wrong.note


def test_a_run_the_bench_ended_is_running_not_done(tmp_path: Path) -> None:
    end = {"event": "end", "exit_code": 130, "reason": "interrupted by SIGTERM",
           "state": "tighten"}
    seen = seen_outcome(130, stopped_by_bench=True, events=_events(), end_t=8.0,
                        cycle_log=_cycle_log(tmp_path, CYCLE, end))
    assert seen.t == 8.0 and not seen.died
    assert judge(Expectation.default("duration"), seen).verdict == "PASS"
    cut = judge(DOCKED, seen)
    assert cut.verdict == "FAIL" and "had not ended when the bench ended the run" in cut.note
    early = seen_outcome(4, stopped_by_bench=False, events=_events(5.0), end_t=6.0,
                         cycle_log=_cycle_log(tmp_path, CYCLE, STALE, END_TRIP))
    result = judge(Expectation.default("duration"), early)
    assert result.verdict == "FAIL" and "exited before the bench ended the run" in result.note


@pytest.mark.parametrize(("code", "stopped", "lines", "died"), [
    (-9, False, (CYCLE,), "killed by SIGKILL, a signal the bench did not send"),
    (-11, False, (CYCLE,), "killed by SIGSEGV"),
    (1, False, (CYCLE,), "it crashed (exit 1 with no end line in its cycle log)"),
    (5, False, (CYCLE,), "it lost its bus (exit 5, bus_error)"),
    (77, False, (CYCLE, END_DONE), "it crashed (exit 77, not one of its documented"),
    (130, False, (CYCLE,), "interrupted by a signal the bench did not send"),
    (-9, True, (CYCLE,), "it did not stop on the bench's SIGTERM and was killed by SIGKILL"),
])
def test_a_dead_controller_is_an_error_naming_how_and_when(
        tmp_path: Path, code: int, stopped: bool, lines: tuple, died: str) -> None:
    seen = seen_outcome(code, stopped_by_bench=stopped, events=_events(None if stopped else
                                                                        12.35),
                        end_t=13.35, cycle_log=_cycle_log(tmp_path, *lines))
    result = judge(DOCKED, seen)
    assert result.verdict == "ERROR"
    at = 13.35 if stopped else 12.35
    assert result.note.startswith(f"the controller died at t = {at:g} s (bench time): {died}")
    assert seen.died_mid_run is not stopped  # the bench's own stop cuts no window


def test_an_exit_during_the_boot_is_an_error_not_a_docking_outcome(tmp_path: Path) -> None:
    seen = seen_outcome(3, stopped_by_bench=False, events=_events(started=False), end_t=0.0,
                        cycle_log=tmp_path / "absent.jsonl")
    result = judge(DOCKED, seen)
    assert result.verdict == "ERROR" and result.window is None
    assert "never reached its control phase" in result.note
    assert "exit 3 (boot_failed) during its boot" in result.note


# ====================================================================== cut windows


def _result(name: str, verdict: str, window: tuple[float, float] | None) -> MeasurementResult:
    return MeasurementResult(name, 1.0, "N", None, 10.0, verdict, "", window)  # type: ignore[arg-type]


def test_the_windows_a_death_reaches_are_cut_the_earlier_ones_judged() -> None:
    specs = [MeasurementSpec("before", "max", signal="f",
                             window=Window(Anchor("start"), Anchor("time", time=10.0))),
             MeasurementSpec("across", "max", signal="f"),
             MeasurementSpec("unplaced", "mean", signal="f",
                             window=Window(Anchor("event", event="seated"), Anchor("end"))),
             MeasurementSpec("span", "time_between", from_event="fault", to_event="safe_stop"),
             MeasurementSpec("span_done", "time_between", from_event="fault",
                             to_event="safe_stop")]
    results = [_result("before", "FAIL", (0.0, 10.0)), _result("across", "PASS", (0.0, 21.0)),
               _result("unplaced", "ERROR", None), _result("span", "ERROR", (5.0, 5.0)),
               _result("span_done", "PASS", (5.0, 5.1))]
    cut = cut_windows(specs, results, 20.0)
    assert [r.verdict for r in cut] == ["FAIL", "CUT", "CUT", "CUT", "PASS"]
    assert cut[1].value == 1.0  # the value stays, only the judgement is withheld
    assert cut[1].note == ("cut by the controller's death at t = 20 s: its window [0, 21] s "
                           "reaches it")
    assert outcome(cut) == "FAIL"  # a window wholly before the death still fails the run
    assert outcome(cut[1:]) == "ERROR"  # CUT is never a PASS


# ====================================================================== every output


def test_the_outcome_row_is_in_the_table_record_summary_junit_and_html(tmp_path: Path) -> None:
    note = ("expected exit 0 (done) with the docking done; seen exit 4 (safety_trip: ft_stale: "
            "3 consecutive unusable F/T samples) at t = 82.2 s (exit 4 instead of 0)")
    row = MeasurementResult(OUTCOME, 4.0, "exit code", 0.0, 0.0, "FAIL", note, (82.2, 82.2))
    record = RunRecord(scenario={"name": "fig8_dropout"}, verdict="FAIL",
                       measurements=[row, _result("peak_force", "PASS", (0.0, 80.0))])
    record.controller.exit_code = 4
    record.controller.outcome = {"exit_code": 4, "trips": ["ft_stale"]}
    record.location = tmp_path
    (tmp_path / "record.json").write_text(record.to_json(), encoding="utf-8")
    stored = json.loads((tmp_path / "record.json").read_text())
    assert stored["measurements"][0]["note"] == note
    assert stored["controller"]["outcome"]["trips"] == ["ft_stale"]
    assert RunRecord.from_dict(stored).controller.outcome == record.controller.outcome

    record.scenario["expect"] = {"exit": 0, "docking": "done"}
    assert "  controller_outcome: exit 4 ft_stale, expected 0  " in suite_table([record])
    table = run_summary(record)
    assert re.search(r"\n  controller_outcome +4 +exit code +\[0, 0\] +FAIL\n", table)
    assert f"  controller_outcome: {note}" in table

    runs = [(record, None)]
    summary = json.loads(write_summary_json(tmp_path / "summary.json", runs).read_text())
    (run,) = summary["runs"]
    assert run["measurements"][0]["note"] == note and run["controller"]["exit_code"] == 4
    junit = ET.parse(write_junit(tmp_path / "junit.xml", runs)).getroot()
    failure = junit.find(".//failure")
    assert failure is not None and "controller_outcome: FAIL" in failure.get("message", "")
    assert note in (failure.text or "")
    page = write_html(tmp_path / "report.html", runs).read_text()
    assert "controller_outcome" in page and "seen exit 4 (safety_trip: ft_stale" in page


# ====================================================================== properties

_EXPECTATIONS = st.sampled_from([0, 1, 4, "running"]).flatmap(lambda code: st.builds(
    Expectation,
    exit=st.just(code),
    trip=st.lists(st.sampled_from(TRIP_REASONS), min_size=1, max_size=3).map(tuple)
    if code == 4 else st.just(()),
    reason=st.none() | st.sampled_from(["rebooted", "docking done", "SIGTERM"]),
    docking=st.sampled_from([None, "done"]) if code == 0 else st.just(None),
))


@st.composite
def _seen(draw: st.DrawFn) -> SeenOutcome:
    code = draw(st.sampled_from([-15, -9, 0, 1, 2, 3, 4, 5, 77, 130]))
    end = draw(st.none() | st.fixed_dictionaries({
        "event": st.just("end"), "exit_code": st.just(code),
        "reason": st.sampled_from(["docking done", "node x rebooted", "interrupted by SIGTERM"]),
        "state": st.sampled_from(["done", "aborted", "tighten"])}))
    trips = tuple(draw(st.lists(st.sampled_from(TRIP_REASONS), max_size=2, unique=True)))
    seen = SeenOutcome(code, draw(st.booleans()), draw(st.booleans()), 12.5, end, trips,
                       "", draw(st.booleans()))
    return dataclasses.replace(seen, died=controller_outcome._death(seen))


@given(_EXPECTATIONS)
def test_an_expectation_reads_back_from_its_record_form(expect: Expectation) -> None:
    assert Expectation.from_mapping(expect.to_mapping()) == expect


@given(_EXPECTATIONS, _seen())
def test_only_the_expected_exit_of_a_live_controller_passes(expect: Expectation,
                                                            seen: SeenOutcome) -> None:
    verdict = judge(expect, seen).verdict
    assert (verdict == "ERROR") == (not seen.started or bool(seen.died))
    if verdict == "PASS":
        if expect.exit == "running":
            assert seen.stopped_by_bench and seen.exit_code in (130, -15)
        else:
            assert not seen.stopped_by_bench and seen.exit_code == expect.exit
        assert not expect.trip or seen.trips[0] in expect.trip
        assert expect.docking is None or (seen.end is not None and seen.end["state"] == "done")
