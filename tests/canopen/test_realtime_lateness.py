"""Issue 19: in real time the emulator's own stalls are held, measured and reported.

Why: before, a stall of the loop thread made ``advance_to`` run every missed timer in one
burst (SYNCs, drive cycles, heartbeat checks back to back), so devices saw the emulator's
gap as lost set-points or lost heartbeats. Now bench time is held (hil/canopen/loop.py
``start_realtime``): a stall is one record in ``loop.lateness``, and the timers resume at
their period in wall time.
"""

from __future__ import annotations

import io
import itertools
import math
import time

import can
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.lateness import BUCKET_US, LatenessMeter, LatenessSummary, _Histogram
from hil.canopen.loop import HOLD_AFTER_US, EmulationLoop
from hil.commands.scenario_output import Progress, lateness_warning
from hil.scenario.record import RunRecord, Timing

PERIOD_US = 50_000
STALL_S = 0.3  # six periods: the old loop fired six SYNCs back to back after it


def test_a_stall_is_held_not_caught_up_in_a_burst() -> None:
    loop = EmulationLoop()
    hub = loop.add_hub("host", can.Bus(interface="virtual",
                                       channel=unique_virtual_channel("late")), own_bus=True)
    fired_wall: list[float] = []

    def sync() -> None:
        fired_wall.append(time.perf_counter())
        hub.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""), "p")

    try:
        loop.call(lambda: loop.clock.call_every(PERIOD_US, sync))
        t0 = time.perf_counter()
        loop.start_realtime(tick_us=100)
        time.sleep(0.3)
        loop.call(lambda: time.sleep(STALL_S))  # the emulation loop stalls
        time.sleep(0.3)
        wall_s = time.perf_counter() - t0
        bench_s = loop.call(lambda: loop.clock.now_us) / 1e6
    finally:
        loop.close()
    assert not loop.errors
    meter = loop.lateness
    assert meter is not None
    summary = meter.summary()
    # The stall is recorded, at least as long as the loop slept beyond the next SYNC.
    assert summary.stalls >= 1 and summary.stall_max_ms >= (STALL_S * 1e6 - PERIOD_US) / 1e3
    assert summary.affected and "hold-and-resume" in summary.warning()
    # Bench time was held: it lags the wall clock by about the stall. The held time is the
    # lateness of the first timer due after the stall began (the stall less the wait for
    # that timer, at most a period), less up to the tolerance the loop allows before it
    # holds; the lag cannot be shorter than that (a busy machine only makes it longer).
    assert wall_s - bench_s >= STALL_S - (PERIOD_US + HOLD_AFTER_US) / 1e6
    # No burst: two SYNCs are never closer in wall time than a period less the tolerance
    # (a held timer fires once, the next one a period later; 15 ms of margin for the
    # callback reading the clock late on a busy machine).
    gaps = [b - a for a, b in itertools.pairwise(fired_wall)]
    assert min(gaps) > (PERIOD_US - HOLD_AFTER_US) / 1e6 - 0.015, gaps
    # Every SYNC frame was measured on its bus, and none was sent as late as the stall
    # (a caught-up burst would send them up to STALL_S late; a hold only leaves jitter,
    # which on a busy machine can exceed the tolerance: the loop may be preempted between
    # its check and the send).
    host = summary.buses["host"]
    assert host["frames"] == len(fired_wall)
    assert host["max_ms"] < STALL_S * 1000 / 2


def test_a_quiet_run_is_not_affected() -> None:
    meter = LatenessMeter(HOLD_AFTER_US)
    summary = meter.summary()
    assert not summary.affected and summary.warning() == ""
    assert LatenessSummary.from_dict(summary.as_dict()) == summary


@given(st.lists(st.integers(0, 2_000_000), min_size=1, max_size=200))
def test_histogram_quantiles_bound_the_true_ones(values: list[int]) -> None:
    hist = _Histogram()
    for v in values:
        hist.add(v)
    ordered = sorted(values)
    assert hist.max_us == ordered[-1]
    for q in (0.5, 0.99):
        true = ordered[max(1, math.ceil(q * len(ordered))) - 1]
        assert true <= hist.quantile_us(q) <= true + BUCKET_US


def test_an_affected_run_prints_one_warning_line_naming_the_policy() -> None:
    meter = LatenessMeter(HOLD_AFTER_US)
    meter.stall(1_000_000, 480_000)
    figures = meter.summary().as_dict()
    record = RunRecord(scenario={"name": "fig8"}, verdict="PASS",
                       timing=Timing(bench_s=8.0, emulator_lateness=figures))
    back = RunRecord.from_dict(record.to_dict())
    assert back.timing.emulator_lateness == figures
    line = lateness_warning(back)
    assert "1 time(s)" in line and "longest 480.0 ms" in line and "hold-and-resume" in line
    quiet = RunRecord(scenario={"name": "fig8"}, verdict="PASS",
                      timing=Timing(emulator_lateness=LatenessMeter(HOLD_AFTER_US)
                                    .summary().as_dict()))
    assert lateness_warning(quiet) == ""
    stream = io.StringIO()
    progress = Progress("hil run", stream, enabled=False)  # -q: the warning still shows
    progress.start(0, 1, "fig8")
    progress.finish(back)
    progress.finish(quiet)
    assert stream.getvalue().count("\n") == 1 and "hold-and-resume" in stream.getvalue()
