"""One real bench run through the plugin's fixture: the wiring the fake-runner tests skip.

fig8_paper cut to 8 s of bench time and without measurements (~7 s of wall clock): the
controller boots, the control phase runs (the controller still docking when the bench ends
the run: the outcome expected is ``running``), and the record, series and bus logs appear
in the test's directory. And the bench fixture serving the arm to a test's own controller.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import can
import pytest

from hil.canopen.busconfig import close_bus
from hil.pytest_plugin import ScenarioRunner, verdict_summary
from hil.scenario import Series, load_scenario


@pytest.mark.hil
def test_short_fig8_run_through_the_fixture(hil_run_scenario: ScenarioRunner,
                                            tmp_path: Path) -> None:
    scenario = load_scenario("fig8_paper")
    scenario = dataclasses.replace(
        scenario, bench=dataclasses.replace(scenario.bench, duration=8.0), measurements=())
    record = hil_run_scenario(scenario, expect={"exit": "running"})
    # run_scenario: no bench errors, some rows, the controller stopped cleanly by the bench.
    assert record.verdict == "PASS", verdict_summary(record)
    assert [m.name for m in record.measurements] == ["controller_outcome"]
    assert record.controller.exit_code == 130  # its clean stop on the bench's SIGTERM
    assert record.location == tmp_path / "fig8_paper"
    series = Series.from_csv(record.path(record.series_path))  # type: ignore[arg-type]
    assert len(series) > 100  # one row per 50 ms SYNC of the 8 s control phase
    assert set(record.bus_logs) == {"host", "drive_a", "drive_b"}
    for name, log in record.bus_logs.items():
        path = record.path(log)
        assert path is not None and path.stat().st_size > 0, name
    assert (tmp_path / "fig8_paper" / "plot.png").is_file()


def test_hil_bench_serves_the_emulated_arm_to_a_controller_of_the_test(hil_bench) -> None:
    """The bench fixture: a client on its bridge hears the Maestros' heartbeats."""
    assert hil_bench.arm is not None and hil_bench.arm.bridge is not None
    client = can.Bus(interface="remote", channel=hil_bench.arm.bridge.url)
    try:
        seen: set[int] = set()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not {0x701, 0x702} <= seen:
            msg = client.recv(0.2)
            if msg is not None:
                seen.add(msg.arbitration_id)
        assert {0x701, 0x702} <= seen
    finally:
        close_bus(client)
