"""The paper's two docking runs as data: hil/plant/data/fig8_bench.yaml, fig7_simulink.yaml.

A reference file has a ``docking`` section (exactly the :class:`DockingParameters` fields,
so a bench file can carry the same block) and a ``run`` section with what the environment
does not own but a scenario needs: the start pose, the SYNC period, the controller's
admittance and delay the run assumes, and the SPEC §4 figures it should give.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .docking import DockingParameters

__all__ = ["DATA_DIR", "REFERENCE_RUNS", "Admittance", "ReferenceRun", "load_reference_run"]

DATA_DIR = Path(__file__).with_name("data")
#: Names of the packaged reference runs.
REFERENCE_RUNS: tuple[str, ...] = ("fig8_bench", "fig7_simulink", "stability_bench")


@dataclass(frozen=True)
class Admittance:
    """One axis of the paper's target impedance, in the paper's units (N, mm, s)."""

    mass: float  # N·s²/mm
    damping: float  # N·s/mm
    stiffness: float  # N/mm


@dataclass(frozen=True)
class ReferenceRun:
    """A docking run: environment parameters plus the scenario facts around them."""

    name: str
    source: str
    docking: DockingParameters
    start_joint_angles: tuple[float, ...]  # rad
    start_height: float  # m, effector tip above the seat face at the start
    sync_period_us: int
    comm_delay_s: float  # the paper's delay: the whole loop, sample to motion (not the plant)
    admittance_z: Admittance
    admittance_other: Admittance
    expected: Mapping[str, float]


def load_reference_run(name_or_path: str | Path) -> ReferenceRun:
    """Load a packaged run by name (``fig8_bench``) or any file of the same format."""
    path = Path(name_or_path)
    if not path.suffix:
        if str(name_or_path) not in REFERENCE_RUNS:
            raise ValueError(
                f"unknown reference run {name_or_path!r} (known: {', '.join(REFERENCE_RUNS)})"
            )
        path = DATA_DIR / f"{name_or_path}.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    where = path.name
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a mapping at the top")
    run = _section(data, "run", where)
    docking = DockingParameters.from_mapping(_section(data, "docking", where), f"{where}: docking")
    admittance = _section(run, "admittance", f"{where}: run")
    try:
        angles = tuple(math.radians(float(a)) for a in run["start_joint_angles_deg"])
        return ReferenceRun(
            name=str(data.get("name", path.stem)),
            source=str(data.get("source", "")).strip(),
            docking=docking,
            start_joint_angles=angles,
            start_height=float(run["start_height"]),
            sync_period_us=int(run["sync_period_us"]),
            comm_delay_s=float(run["comm_delay_s"]),
            admittance_z=Admittance(**_section(admittance, "z", f"{where}: run.admittance")),
            admittance_other=Admittance(
                **_section(admittance, "other", f"{where}: run.admittance")
            ),
            expected={str(k): float(v) for k, v in run.get("expected", {}).items()},
        )
    except KeyError as exc:
        raise ValueError(f"{where}: run.{exc.args[0]}: missing") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: run: {exc}") from None


def _section(data: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = data.get(key)
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: {key}: expected a mapping")
    return value
