"""A scenario's controller configuration, validated by the controller before any bench runs.

Why: hil never imports the controller (DESIGN.md), so the scenario parser cannot judge
`controller.overrides`; a bad value (`law: magic`) used to surface as a run ERROR after a
whole bench run, naming the derived controller.yaml. Here each run's controller YAML is
derived exactly as the bench derives it (`run_controller_config`) and handed to
`sra-controller check-config --json`: the controller's own validation, in its own
process. Its dotted key is mapped back onto the scenario: a key the scenario's overrides
set is `controller.overrides.KEY`, one the plant file implies is `bench.plant`'s, anything
else the controller file's (`controller.config`).

Cost: one check-config process per distinct configuration (python start-up, PyYAML,
numpy, canopen's EDS import; no numba), ~0.2 s on an idle machine; the processes of a
batch run side by side (four at a time) and a configuration already checked in this process is not
checked again (a sweep's children over bench keys share one). Scenarios with their own
`controller.argv` are not checked: that program need not be sra-controller.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.bench.controller_config import nominal_controller_overrides, run_controller_config
from hil.scenario import Scenario, ScenarioError
from hil.scenario.spec import thaw

__all__ = ["CHECK_ARGV", "check_controller_configs"]

#: The controller's own validation (controller/cli_run.py `check-config`).
CHECK_ARGV = (sys.executable, "-m", "controller.cli", "check-config", "--json")
CHECK_TIMEOUT_S = 60.0  # a refusal, never a hang: generous for a loaded machine
MAX_PARALLEL = 4  # check-config processes at once (~50 MB each; 2 cores are plenty)

_validated: set[str] = set()  # derived YAML texts the controller accepted (this process)
_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def check_controller_configs(scenarios: Sequence[Scenario]) -> None:
    """Raise ScenarioError (the scenario file and its dotted key) for the first run whose
    controller configuration the controller refuses; `scenarios` are runs (expanded)."""
    checked = [s for s in scenarios if s.controller.argv is None]
    with tempfile.TemporaryDirectory(prefix="hil-check-") as tmp:
        pending: dict[str, tuple[Scenario, Path]] = {}
        for index, scenario in enumerate(checked):
            try:
                path = run_controller_config(scenario, Path(tmp) / f"controller_{index}.yaml")
            except ValueError:  # the base file is unreadable: the controller says why
                base = scenario.controller_config_path()
                pending[f"base:{base}"] = (scenario, base or Path())
                continue
            text = path.read_text(encoding="utf-8")
            if text not in _validated and text not in pending:
                pending[text] = (scenario, path)
        problems: list[str] = []
        items = list(pending.items())
        for start in range(0, len(items), MAX_PARALLEL):
            if not problems:
                problems += _check_batch(items[start:start + MAX_PARALLEL])
    if problems:
        raise ScenarioError(problems[0])


def _check_batch(items: Sequence[tuple[str, tuple[Scenario, Path]]]) -> list[str]:
    """Run check-config on each file side by side; the problems, in order."""
    processes = [(text, scenario, subprocess.Popen(
        [*CHECK_ARGV, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)) for text, (scenario, path) in items]
    problems = []
    for text, scenario, process in processes:
        try:
            stdout, stderr = process.communicate(timeout=CHECK_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()
            problems.append(f"{scenario.label}: controller: check-config did not answer "
                            f"within {CHECK_TIMEOUT_S:g} s")
            continue
        if process.returncode == 0:
            _validated.add(text)
        else:
            problems.append(_problem(scenario, stdout, stderr))
    return problems


def _problem(scenario: Scenario, stdout: str, stderr: str) -> str:
    try:
        report = json.loads(stdout.strip().splitlines()[-1])
        key, problem = str(report["key"]), str(report["problem"])
    except (IndexError, ValueError, KeyError, TypeError):
        tail = stderr.strip().splitlines()[-1:] or ["no output"]
        return f"{scenario.label}: controller: check-config failed: {tail[0]}"
    run = f" (run {scenario.name})" if "[" in scenario.name else ""
    return f"{scenario.label}: {scenario_key(scenario, key)}: {problem}{run}"


def scenario_key(scenario: Scenario, key: str) -> str:
    """Where in the scenario the controller's dotted `key` came from (module docstring)."""
    if key and _holds(thaw(scenario.controller.overrides), key):
        return f"controller.overrides.{key}"
    if key and _holds(nominal_controller_overrides(scenario), key):
        return f"bench.plant ({scenario.bench.plant}, as the controller's {key})"
    config = scenario.controller_config_path()
    file = "the packaged controller configuration" if config is None else str(config)
    return f"controller.config ({file}){': ' + key if key else ''}"


def _holds(overrides: Mapping[str, Any], key: str) -> bool:
    """Whether `overrides` set `key` (or a mapping or list above it, which replaces it)."""
    node: Any = overrides
    for name, _index in _PART.findall(key):
        if not isinstance(node, Mapping):
            return True  # a value or list set above the key replaces the base's whole
        if name not in node:
            return False
        node = node[name]
    return True
