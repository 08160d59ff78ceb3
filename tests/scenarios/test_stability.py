"""The paper law's stability limit, measured by the stability_paper sweep (issue 13 part 4).

SPEC §4: after the latch the docking axis is a pure damper B behind the loop delay τ
against the seat spring k, F' = −(k/B)·F(t − τ), stable while k·τ/B < π/2: the onset of
ringing lies at k_crit = B·π/(2τ). The sweep measures each run's envelope growth rate and
interpolates where it crosses 0. Checked here: the onset lies in the scenario's band
(62.8 N/mm ± 15 %, τ = 2 s), and the delay it implies, τ_eff = B·π/(2·k_onset), lies
between the loop's 2.0 s transport (39 queue cycles + 1 from the RPDO to the next SYNC) and
that plus three cycles (the drive's interpolation over one IP period and the bilinear
admittance add about half a cycle each; three leave room for the grid's interpolation).
A 3 s loop moves the onset to B·π/(2·3.05 s) ≈ 41 N/mm: out of the band, the sweep FAILs.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.commands import scenario_output as out
from hil.scenario import RunRecord
from hil.scenario.measurements import results_by_name
from hil.scenario.spec import load_scenario, parse_scenario, thaw
from hil.scenario.sweep_figures import SWEEP_SUFFIX

pytestmark = pytest.mark.xdist_group("bench")

B = 80.0e3  # N·s/m: the paper law's Z damping
PERIOD = 0.05


def _sweep(scenario, directory: Path) -> tuple[list[RunRecord], RunRecord]:  # type: ignore[no-untyped-def]
    runs = out.plan_runs(scenario, directory)
    batch = out.execute(runs, out.Progress("test", enabled=False), plot=False)
    *children, sweep = batch.records
    assert sweep.name == scenario.name + SWEEP_SUFFIX
    assert (directory / "record.json").is_file()  # the sweep's own record, above its runs
    return children, sweep


@pytest.mark.hil_slow
def test_the_paper_law_starts_ringing_where_the_linear_model_says(tmp_path: Path) -> None:
    children, sweep = _sweep(load_scenario("stability_paper"), tmp_path)
    assert [r.verdict for r in children] == ["PASS"] * 5
    onset = sweep.measurements[0]
    assert onset.name == "ringing_onset" and sweep.verdict == "PASS", onset.note
    assert onset.value == pytest.approx(62.83e3, rel=0.15)
    tau_eff = B * math.pi / (2.0 * onset.value)
    assert 2.0 <= tau_eff <= 2.0 + 3 * PERIOD, tau_eff
    growth = [results_by_name(r.measurements)["swing_growth"].value for r in children]
    assert growth[0] < 0.0 < growth[-1]  # 50 N/mm dies out, 70 N/mm grows


@pytest.mark.hil_slow
def test_a_longer_delay_moves_the_onset_out_of_the_band(tmp_path: Path) -> None:
    data = thaw(load_scenario("stability_paper").to_mapping())
    data["bench"]["queue_depth"] = 59  # 3 s loop: 59 queue cycles + 1
    data["bench"]["duration"] = 120.0
    data["controller"]["overrides"]["docking"]["settle_time"] = 60.0  # 12 s periods now
    data["sweep"]["values"] = [35.0e3, 40.0e3, 45.0e3, 50.0e3]
    scenario = parse_scenario(data, source=load_scenario("stability_paper").source)
    _, sweep = _sweep(scenario, tmp_path)
    onset = sweep.measurements[0]
    assert sweep.verdict == "FAIL" and onset.verdict == "FAIL", onset.note
    assert onset.value == pytest.approx(B * math.pi / (2.0 * 3.05), rel=0.05)
