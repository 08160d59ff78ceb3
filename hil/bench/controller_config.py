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
