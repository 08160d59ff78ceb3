"""The controller's configuration file for one run: a base YAML plus the scenario's overrides.

The bench never imports the controller; it treats its configuration as data: loads the
base file (default: the packaged controller/data/controller_sra7.yaml, which ships in this
distribution), deep-merges the overrides, turns the file's relative paths (EDS files, the
arm model) into absolute ones so the derived copy works from the run directory, and writes
it there. The controller validates it: hil/bench/controller_check.py runs its
check-config on the same file before any bench (a bad override is bad input, exit 2).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from hil.plant.reference import ReferenceRun, load_reference_run
from hil.scenario import Scenario
from hil.scenario.spec import thaw
from hil.topology import load_topology

DEFAULT_CONTROLLER_CONFIG = (
    Path(__file__).resolve().parents[2] / "controller" / "data" / "controller_sra7.yaml"
)


def deep_merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """`overrides` into a copy of `base`: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _absolute(value: Any, base_dir: Path) -> Any:
    if isinstance(value, str) and not Path(value).is_absolute():
        return str((base_dir / value).resolve())
    return value


def derive_controller_config(
    out: Path, overrides: Mapping[str, Any] | None = None, base: Path | None = None
) -> Path:
    """Write the run's controller YAML to `out` and return it."""
    source = DEFAULT_CONTROLLER_CONFIG if base is None else Path(base)
    try:
        document = yaml.safe_load(source.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{source}: cannot read the controller configuration: {exc}") from exc
    if not isinstance(document, Mapping):
        raise ValueError(f"{source}: expected a mapping at the top")
    merged = deep_merge(document, overrides or {})
    base_dir = source.resolve().parent
    if isinstance(merged.get("eds"), Mapping):
        merged["eds"] = {k: _absolute(v, base_dir) for k, v in merged["eds"].items()}
    if "arm" in merged:
        merged["arm"] = _absolute(merged["arm"], base_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(merged, sort_keys=False), encoding="utf-8")
    return out


def plant_controller_overrides(ref: ReferenceRun, period_s: float) -> dict[str, Any]:
    """The controller settings the plant's NOMINAL set-up implies (hil/bench/session.py).

    Nominal: the reference plant file as written, before the scenario's plant overrides
    and queue depth, which stand for the as-built, off-nominal truth the controller is not
    told (docs/control.md "The improved law off-nominal"): a real controller knows the
    design geometry, speed and delay with their tolerances, not the bench's exact values.
    """
    nominal = ref.docking
    return {
        "sync": {"period": period_s},
        "docking": {
            "pre_dock_joints": [float(a) for a in ref.start_joint_angles],
            "lever_arm_initial": nominal.effector_length + ref.start_height,
            "tighten_speed": nominal.tighten_speed,
            "seat_travel": ref.start_height + nominal.latch_depth,
        },
        "delays": {"communication": ref.comm_delay_s},  # the whole loop, nominal
    }


def nominal_controller_overrides(scenario: Scenario) -> dict[str, Any]:
    """`plant_controller_overrides` of the scenario's plant file and topology period."""
    period_s = load_topology(scenario.topology_path()).sync_period_us * 1e-6
    return plant_controller_overrides(load_reference_run(scenario.plant_path()), period_s)


def run_controller_config(scenario: Scenario, out: Path) -> Path:
    """Write the run's controller YAML to `out`: the base file, the plant's nominal set-up,
    then the scenario's overrides (hil/bench/session.py); hil/bench/controller_check.py has
    the controller validate the same file before any bench starts."""
    overrides = deep_merge(nominal_controller_overrides(scenario),
                           thaw(scenario.controller.overrides))
    return derive_controller_config(out, overrides, scenario.controller_config_path())
