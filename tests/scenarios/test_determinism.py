"""Determinism (issue 6): two lockstep runs of one scenario give identical records; a short
real-time run agrees with lockstep within a stated tolerance.

Why the lockstep runs can be identical although the controller is another process with
its own start-up time: bench time stands still until the controller's first frame, the
boot advances one SYNC each time the controller is quiet, the control phase waits for
the controller's set-points after every SYNC, and the sensors' noise, random walk and drift
restart at the control start (hil/bench/runner.py). `comparable` drops only wall-clock
fields, run paths and the bridge's port. One thing stays on the wall clock by design: when
no SYNC-driven beat came for 0.1 s the controller's heartbeat beats on the wall clock (a
real bus whose SYNC stops still needs it, controller/master/boot.py), so a machine that
stalls both processes that long adds (or moves) heartbeat frames in one run. So the test
compares the records and the series' values exactly, and the bus-load columns within the
extra heartbeats the two host-bus logs hold, at least two (a beat added in one run and one
moved in the other; ≤ 65 bits each in a 100 ms window).

Real time vs lockstep: in real time the controller answers well inside the 50 ms period,
so the same frames reach the devices at the same SYNCs and the runs agree; what can
differ is a set-point that misses its SYNC under load, which shifts one joint command by
one cycle. At the 4 mm/s pull-in that is v·T = 0.2 mm of effector travel, i.e. k·v·T =
20 N/mm · 0.2 mm = 4 N on the cable. The tolerance is 10 N (two such misses) on every
sample of the contact force, and 2 % on its peak. A real-time run on a shared machine can
miss a deadline outright (a 50 ms stall): the IP stream then has a hole, the drives report
an empty buffer and the controller stops the arm — correct, but not comparable, so that
run is skipped with the reason.
"""

from __future__ import annotations

import dataclasses
import json

import can
import numpy as np
import pytest

from hil.scenario import RunRecord, Scenario, Series, comparable, load_scenario

# One bench at a time across xdist workers (tox: --dist loadgroup): real-time runs need
# the CPU a second bench and its controller would take on a 2-core machine.
pytestmark = pytest.mark.xdist_group("bench")

# A heartbeat frame (1 data byte: at most 65 bits with stuffing) in a 100 ms window at
# 1 Mbit/s, in % of the bus.
ONE_HEARTBEAT_PERCENT = 100.0 * 65 / (0.1 * 1_000_000) + 1e-9
CONTROLLER_HEARTBEAT = 0x77F
SHORT_S = 12.0  # s of bench time: capture at 3 s, 9 s of tightening and force build-up
FORCE_TOLERANCE_N = 10.0


# The two ways a stalled process shows on the bus: IP buffer empty, consumer heartbeat lost.
DEADLINE_EMCY = ("EMCY 0xFF02", "EMCY 0x8130")


def _short(hil_run_scenario, scenario: str | Scenario = "fig8_paper", **overrides) -> RunRecord:
    return hil_run_scenario(scenario, duration=SHORT_S, plot=False, **overrides)


def _shared_host_scenario() -> Scenario:
    """fig8_paper with the time-outs a bench on a shared, non-real-time host needs: 1 s of
    heartbeat consumer time (0.3 s packaged) and 40 ms for a cycle's TPDOs (20 ms)."""
    scenario = load_scenario("fig8_paper")
    overrides = {**scenario.controller.overrides, "timeouts": {"heartbeat": 1.0, "pdo": 0.04}}
    return dataclasses.replace(
        scenario, controller=dataclasses.replace(scenario.controller, overrides=overrides)
    )


def _document(record: RunRecord) -> dict:
    assert record.location is not None
    return comparable(json.loads((record.location / "record.json").read_text()))


def _beats(record: RunRecord) -> int:
    """How many controller heartbeats (0x77F) the host bus log holds."""
    assert record.location is not None
    log = can.LogReader(str(record.location / record.bus_logs["host"]))
    return sum(1 for msg in log if msg.arbitration_id == CONTROLLER_HEARTBEAT)


def _series(record: RunRecord) -> Series:
    assert record.location is not None and record.series_path is not None
    return Series.from_csv(record.location / record.series_path)


def test_two_lockstep_runs_give_identical_records(hil_run_scenario) -> None:
    first = _short(hil_run_scenario, mode="lockstep")
    second = _short(hil_run_scenario, mode="lockstep")
    assert _document(first) == _document(second)
    a, b = _series(first), _series(second)
    assert a.names == b.names and len(a) == len(b) == round(SHORT_S / 0.05)
    # The controller's wall-clock heartbeats (module docstring) are the one difference the
    # bus-load columns may show: one more or one moved per window, in either run.
    extra = max(abs(_beats(first) - _beats(second)), 2)
    for name in a.names:
        x, y = a.column(name), b.column(name)
        if name.startswith("load_"):  # those beats, and nothing else, may differ
            assert np.max(np.abs(x - y)) <= extra * ONE_HEARTBEAT_PERCENT, name
        else:
            assert np.array_equal(x, y, equal_nan=True), name


@pytest.mark.hil_slow
def test_real_time_agrees_with_lockstep(hil_run_scenario) -> None:
    scenario = _shared_host_scenario()
    lockstep = _series(_short(hil_run_scenario, mode="lockstep", scenario=scenario))
    record = _short(hil_run_scenario, mode="realtime", scenario=scenario)
    missed = [code for code in DEADLINE_EMCY if code in record.controller.stderr_tail]
    if missed:
        pytest.skip(f"this machine missed a real-time deadline ({missed[0]}: a set-point "
                    "after its SYNC empties the drives' IP buffers, a stalled controller "
                    "misses its heartbeat) and the controller stopped the arm, as it must; "
                    "agreement cannot be judged on this run")
    realtime = _series(record)
    n = min(len(lockstep), len(realtime))
    assert n >= round(SHORT_S / 0.05) - 2
    a = lockstep.column("contact_fz")[:n]
    b = realtime.column("contact_fz")[:n]
    assert np.array_equal(np.isnan(a), np.isnan(b))  # no plant before the capture: NaN
    assert np.nanmax(np.abs(a - b)) <= FORCE_TOLERANCE_N
    assert np.nanmax(b) == pytest.approx(np.nanmax(a), rel=0.02)
