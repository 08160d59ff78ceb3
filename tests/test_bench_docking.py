"""bench/docking.py without a bench: its command line, and its table from fake figures."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import docking
from bench.arm import SpeedRun
from hil.scenario import RunRecord, Timing

PERIOD_S = 0.05
MS = 1_000_000  # ns


def _record(factor: float | None, verdict: str = "PASS") -> RunRecord:
    bench_s = 100.0 if factor is not None else None
    wall = 100.0 / factor + 3.0 if factor else 3.0
    return RunRecord(scenario={"name": "fig8_paper"}, verdict=verdict,
                     timing=Timing(wall_s=wall, bench_s=bench_s, realtime_factor=factor,
                                   lockstep_timeouts=0))


def _baseline() -> SpeedRun:
    return SpeedRun(cycles=400, wall_s=0.25, cpu_s=0.26, timeouts=0, frames={})


def test_arguments_default_and_flags() -> None:
    args = docking.parse_args([])
    assert (args.quick, args.skip_accept, args.out) == (False, False, None)
    args = docking.parse_args(["--quick", "--skip-accept", "--out", "runs"])
    assert (args.quick, args.skip_accept, args.out) == (True, True, Path("runs"))
    with pytest.raises(SystemExit):
        docking.parse_args(["--cycles", "3"])


@pytest.mark.parametrize(("factor", "verdict"), [(9.5, False), (25.0, True)])
def test_lockstep_row_against_the_target(factor: float, verdict: bool) -> None:
    rows = docking.lockstep_rows(_record(factor), PERIOD_S, _baseline(),
                                 docking.CpuSplit(bench_s=10.0, controller_s=8.0))
    assert rows[0].verdict is verdict
    assert f"{factor:.1f}× real time" in rows[0].figure
    assert "80.0× real time" in rows[0].baseline  # 1,600 cycles/s at 50 ms
    assert rows[1].verdict is None  # the per-cycle split is informative
    table = docking.format_table(rows)
    assert ("PASS" if verdict else "FAIL") in table
    assert "baseline: idle arm" in table


def test_lockstep_row_of_a_run_that_errored() -> None:
    rows = docking.lockstep_rows(_record(None, "ERROR"), PERIOD_S, None)
    assert len(rows) == 1 and rows[0].verdict is False
    assert "no control phase" in rows[0].figure


def test_accept_row_is_informative() -> None:
    run = docking.AcceptRun(["python", "-m", "hil.cli", "accept"], 1, 120.0, "FAIL",
                            ["PASS", "FAIL", "PASS"], [60.0, 60.0, 120.0], [40.0, 40.0, 40.0])
    row = docking.accept_row(run)
    assert row.verdict is None
    assert "3 runs (40.0 s per run); suite FAIL (2 PASS, 1 FAIL)" in row.figure
    assert "sums to 240 s" in row.baseline
    missing = docking.accept_row(docking.AcceptRun(["hil", "accept"], 3, 5.0))
    assert missing.verdict is False


def test_sync_figures_leave_out_the_period_with_a_reset() -> None:
    # 50 ms SYNCs, one restarted 20 ms late by an NMT reset; one 0.5 ms late otherwise.
    times = [0, 50 * MS, 120 * MS, 170 * MS, 220 * MS + MS // 2, 270 * MS]
    figures = docking.SyncFigures.of(times, 50_000, resets_ns=[100 * MS])
    assert figures.spanning_reset == 1 and figures.count == 6
    assert figures.period.max == pytest.approx(0.5)
    assert figures.drift_ms == pytest.approx(0.0)  # from the first SYNC after the reset
    plain = docking.SyncFigures.of(times, 50_000)
    assert plain.period.max == pytest.approx(20.0) and plain.drift_ms == pytest.approx(20.0)


def test_realtime_row_judges_the_control_phase() -> None:
    good = docking.SyncFigures.of([i * 50 * MS for i in range(100)], 50_000)
    bad = docking.SyncFigures.of([0, 50 * MS, 103 * MS, 150 * MS], 50_000)
    row = docking.realtime_row(good, bad, good, 50_000)
    assert row.verdict is True and "100 SYNCs of the control phase" in row.figure
    assert docking.realtime_row(bad, good, good, 50_000).verdict is False
    assert docking.realtime_row(None, good, None, 50_000).verdict is False
    text = docking.format_table([row])
    assert text.splitlines()[0].split() == ["measurement", "result", "verdict", "target"]
    assert "PASS" in text and "baseline: idle arm, no controller, 100 SYNCs" in text


def test_the_row_is_the_median_run_and_names_every_run() -> None:
    cpu = docking.CpuSplit(bench_s=10.0, controller_s=8.0)
    runs = [(_record(f), cpu) for f in (24.0, 18.0, 21.0)]
    record, _ = docking.median_run(runs)
    assert record.timing.realtime_factor == 21.0
    rows = docking.lockstep_rows(record, PERIOD_S, _baseline(), cpu, [r for r, _ in runs])
    assert rows[0].verdict is True
    assert rows[0].figure.startswith("median of 3 runs (24.0×, 18.0×, 21.0×): 21.0× real time")


def test_a_run_that_errored_fails_the_row_and_counts_as_slowest() -> None:
    cpu = docking.CpuSplit(bench_s=10.0, controller_s=8.0)
    runs = [(_record(24.0), cpu), (_record(None, "ERROR"), cpu), (_record(26.0), cpu)]
    record, _ = docking.median_run(runs)
    assert record.timing.realtime_factor == 24.0
    rows = docking.lockstep_rows(record, PERIOD_S, None, cpu, [r for r, _ in runs])
    assert rows[0].verdict is False  # 24× is above the target, but one run did not run
    assert "ERROR" in rows[0].figure
