"""Errors before work, not after (issue 14, part 4): what used to fail only after a whole
bench run is refused when the scenario is loaded, naming the scenario file and its key.

The scenario parser checks what the harness knows (series columns, the topology's joints
and nodes, the drive's fault codes, the arm-coupling limit); the controller's own
`check-config` judges the controller configuration the scenario derives
(hil/bench/controller_check.py). The command-line tests show that no bench started: the
output directory `hil run -o` would create does not exist afterwards.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.bench.controller_check import check_controller_configs, scenario_key
from hil.plant.arm_data import load_dh_table
from hil.plant.coupling import max_seat_stiffness
from hil.plant.dh_chain import DHChain
from hil.plant.reference import DATA_DIR, load_reference_run
from hil.scenario import columns
from hil.scenario.spec import ScenarioError, builtin_scenarios, load_scenario

HIL = (sys.executable, "-m", "hil.cli")
RUN_S = 60.0  # wall clock for a refusing `hil run` on a busy machine (it waits for nothing)
MINIMAL: dict[str, Any] = {"name": "mini", "bench": {"plant": "fig8_bench", "duration": 10.0}}
FAULT = {"at": {"time": 1.0}, "action": "fault"}


def _scenario(tmp_path: Path, **extra: Any) -> Path:
    data = {**MINIMAL, **extra}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _stiff_seat() -> float:
    """10× the stiffest seat the coupling accepts with fig8_bench's other springs."""
    docking = load_reference_run(DATA_DIR / "fig8_bench.yaml").docking
    from drives.elmo import default_joint_inertia

    chain = DHChain.from_table(*load_dh_table())
    limit = max_seat_stiffness(docking, chain.reaches(docking.effector_length),
                               [default_joint_inertia()] * chain.joint_count)
    return 10.0 * limit


CASES = {
    "unknown column": (
        {"measurements": [{"name": "f", "kind": "max", "signal": "contact_fzz"}]},
        "measurements[0].signal: expected a series column",
        "got 'contact_fzz' (did you mean contact_fz?)"),
    "joint out of range": (
        {"timeline": [{**FAULT, "fault": "drive_fault", "args": {"joint": 9}}]},
        "timeline[0].args.joint: expected a joint 1..7 of topology sra7", "got 9"),
    "controller override": (
        {"controller": {"overrides": {"control": {"law": "magic"}}}},
        "controller.overrides.control.law: expected one of paper, improved", "got 'magic'"),
    "coupling limit": (
        {"bench": {**MINIMAL["bench"], "plant_overrides": {"seat_stiffness": _stiff_seat()}}},
        "bench.plant_overrides.seat_stiffness: ", "beyond what the arm coupling accepts"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hil_run_refuses_at_load_without_starting_a_bench(tmp_path: Path, case: str) -> None:
    extra, key, got = CASES[case]
    scenario = _scenario(tmp_path, **extra)
    out = tmp_path / "out"
    done = subprocess.run([*HIL, "run", str(scenario), "-o", str(out)], capture_output=True,
                          text=True, timeout=RUN_S, check=False)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"hil run: error: {scenario}: {key}"), lines[0]
    assert got in lines[0]
    assert not out.exists()  # no run directory: no bench, no controller run


def test_hil_accept_refuses_a_suite_with_a_bad_override_before_any_run(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, **CASES["controller override"][0])
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "s", "scenarios": [str(scenario)]}),
                     encoding="utf-8")
    out = tmp_path / "out"
    done = subprocess.run([*HIL, "accept", str(suite), "-o", str(out)], capture_output=True,
                          text=True, timeout=RUN_S, check=False)
    assert done.returncode == 2, done.stderr
    assert "controller.overrides.control.law: expected one of paper, improved" in done.stderr
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    ({"joint": 0}, "timeline[0].args.joint: expected an integer ≥ 1, got 0"),
    ({"joint": 3, "code": 0x1234}, "timeline[0].args.code: expected a code the drive can "
                                   "raise (0x8611 following error, "),
])
def test_drive_fault_arguments_are_checked_at_load(tmp_path: Path, args: dict[str, int],
                                                   message: str) -> None:
    path = _scenario(tmp_path, timeline=[{**FAULT, "fault": "drive_fault", "args": args}])
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert message in str(info.value)


@pytest.mark.parametrize("fault", ["lost_heartbeat", "node_reboot"])
def test_a_fault_on_a_node_the_topology_lacks_is_refused(tmp_path: Path, fault: str) -> None:
    path = _scenario(tmp_path, timeline=[{**FAULT, "fault": fault, "args": {"node": "ft_x"}}])
    with pytest.raises(ScenarioError, match=r"timeline\[0\]\.args\.node: expected a node of "
                                            r"topology sra7 \(maestro_a, "):
        load_scenario(path)


def test_every_builtin_scenario_loads_and_its_controller_configs_pass() -> None:
    runs = [child for name in builtin_scenarios() for child in load_scenario(name).expand()]
    check_controller_configs(runs)  # raises on the first refusal


def test_the_columns_are_the_rows_and_one_load_column_per_bus() -> None:
    names = columns.series_columns(7, ["host", "drive_a"])
    assert names[-2:] == ("load_host", "load_drive_a")
    assert len(set(names)) == len(names)
    assert {"q7", "cmd_q7", "sw7", "cw7"} <= set(columns.SIGNALS)
    assert "q8" not in columns.SIGNALS


def test_a_controller_key_is_named_where_the_scenario_set_it(tmp_path: Path) -> None:
    scenario = load_scenario(_scenario(
        tmp_path, controller={"overrides": {"control": {"impedance": {"mass": [1.0] * 6}}}}))
    assert (scenario_key(scenario, "control.impedance.mass[2]")
            == "controller.overrides.control.impedance.mass[2]")
    assert scenario_key(scenario, "docking.tighten_speed").startswith("bench.plant (")
    assert scenario_key(scenario, "ft.bias_samples") == (
        "controller.config (the packaged controller configuration): ft.bias_samples")


def test_the_pytest_plugin_checks_the_controller_config_before_the_bench(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, hil_run_scenario: Any) -> None:
    import hil.bench.session as session
    import hil.pytest_plugin as plugin

    calls: list[object] = []
    monkeypatch.setattr(plugin, "RUNNER", None)
    monkeypatch.setattr(session, "run_scenario", lambda *args, **kw: calls.append(args))
    scenario = _scenario(tmp_path, **CASES["controller override"][0])
    with pytest.raises(ScenarioError, match=r"bad\.yaml: controller\.overrides\.control\.law: "
                                            r"expected one of paper, improved"):
        hil_run_scenario(scenario)
    assert calls == []  # the bench was never asked to run
