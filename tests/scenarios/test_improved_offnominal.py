"""The improved law off-nominal (issue 13): the unmodified controller process, told only the
nominal set-up with its tolerances, against a bench whose seat, delay or cable is off.

Three representative extremes of the built-in improved_* sweeps (the full table of every
variant and both laws is scripts/offnominal_table.py, quoted in docs/control.md):

* the controller believes the seat 10 mm nearer than it is (0.19 m for the true 0.20 m):
  the case where the old position clamp held the arm short while the cable pulled (> 500 N);
* a 3 s loop against the assumed 2 s: the largest post-seat force, since the
  seat is pressed crawl·τ deep before the push is heard;
* the stiffest cable (30 N/mm): the largest capture pre-tension, the peak.

Each runs with both laws on the same scenario. Asserted: the scenario's own limits (the
issue's 100 N peak and 20 N after seating), the figure its description derives (within
20 %: the derivation is in docs/control.md), never worse than the paper law, and the
controller's "latched" never before the mechanism's latch (its cycle log against the
record's `latch` event, both SYNC time).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from hil.pytest_plugin import verdict_summary
from hil.scenario import RunRecord, Scenario
from hil.scenario.measurements import results_by_name
from hil.scenario.spec import load_scenario, parse_scenario

pytestmark = pytest.mark.xdist_group("bench")

K_SEAT = 10.0  # N/mm, fig8_bench
PUSH, CYCLES, T = 2.0, 3, 0.05  # docking.latch.push_force, .cycles, the SYNC period
LATENCY_CYCLES = 3  # sensor sample, controller cycle, queue/servo: cycles between push and hold


def _crawl(seat: float, v_max: float = 5.0, approach: float = 100.0) -> float:
    """mm/s: crawl_speed_for with the seat band seat ± 10.5 mm (laws.py, control.md)."""
    near, far = seat - 10.5, seat + 10.5
    return (far - near) / (far / v_max - near / approach)


def _post_seat(tau: float, seat: float = 200.0) -> float:
    """N: the seat pressed crawl·(τ + δ) deep, δ the time to hear the push (control.md);
    τ is the Maestro queue's delay (the loop less the cycle from the RPDO to the SYNC,
    which LATENCY_CYCLES counts)."""
    crawl = _crawl(seat)
    hear = PUSH / (K_SEAT * crawl) + (CYCLES + LATENCY_CYCLES) * T
    return K_SEAT * crawl * (tau + hear)


def _variant(name: str, value: object) -> Scenario:
    return next(s for s in load_scenario(name).expand() if s.name.endswith(f"={value}]"))


def _with_law(scenario: Scenario, law: str) -> Scenario:
    data = scenario.to_mapping()
    data["controller"]["overrides"]["control"]["law"] = law
    data["name"] = scenario.name.split("[", 1)[0]  # a sweep child's name is not a file's
    child = parse_scenario(data, source=scenario.source, label=scenario.label)
    return dataclasses.replace(child, name=f"{scenario.name}[{law}]")


def _value(record: RunRecord, name: str) -> float:
    result = results_by_name(record.measurements)[name]
    assert result.value is not None, f"{name}: {result.note}"
    return float(result.value)


def _controller_latch(directory: Path) -> float:
    with (directory / "controller.cycles.jsonl").open() as lines:
        for line in lines:
            entry = json.loads(line)
            if entry.get("state") == "latched":
                return float(entry["t"])
    raise AssertionError("the controller never reported latched")


def _both_laws(hil_run_scenario, scenario: Scenario) -> RunRecord:
    """The improved law's record, after checking it against the paper law's."""
    improved = hil_run_scenario(_with_law(scenario, "improved"))
    directory = hil_run_scenario.runs[-1].directory
    assert improved.verdict == "PASS", verdict_summary(improved)
    plant = next(e.t for e in improved.events if e.name == "latch")
    assert _controller_latch(directory) >= plant, "latched before the mechanism latched"
    paper = hil_run_scenario(_with_law(scenario, "paper"))
    for name in ("peak_force", "post_seat_force"):
        assert _value(improved, name) <= _value(paper, name), name
    return improved


@pytest.mark.hil_slow
def test_seat_believed_nearer_than_it_is(hil_run_scenario) -> None:
    improved = _both_laws(hil_run_scenario, _variant("improved_seat_error", 0.19))
    assert _value(improved, "peak_force") == pytest.approx(50.0, rel=0.05)  # the pre-tension
    # The band ends 0.5 mm past the true seat: the command stops there, ≤ k_seat·0.5 mm.
    assert _value(improved, "post_seat_force") <= K_SEAT * 0.5 * 1.2


@pytest.mark.hil_slow
def test_longest_queue_delay(hil_run_scenario) -> None:
    improved = _both_laws(hil_run_scenario, _variant("improved_delay", 59))  # a 3 s loop
    assert _value(improved, "post_seat_force") == pytest.approx(_post_seat(2.95), rel=0.2)
    # The arm cannot move before capture + 3 s, when the reel starts: the pre-tension plus
    # k_cable·v over the capture's latency (2-4 cycles), under the 100 N target.
    assert 50.0 <= _value(improved, "peak_force") <= 50.0 + 20.0 * 4.0 * 4 * T * 1.2


@pytest.mark.hil_slow
def test_stiffest_cable(hil_run_scenario) -> None:
    improved = _both_laws(hil_run_scenario, _variant("improved_cable", 30000.0))
    assert _value(improved, "peak_force") == pytest.approx(30.0 * 2.5, rel=0.05)
    assert _value(improved, "post_seat_force") == pytest.approx(_post_seat(1.95), rel=0.2)
