"""The arm's DH table for the plant, read as data from the arm model file.

The plant never imports the controller package (DESIGN.md); it reads the same YAML the
controller reads (controller/data/arm_sra7.yaml ships in this distribution), so both halves
use one set of numbers without sharing code.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

DEFAULT_ARM_FILE = Path(__file__).resolve().parents[2] / "controller" / "data" / "arm_sra7.yaml"


def load_dh_table(path: str | Path | None = None) -> tuple[np.ndarray, tuple[float, float, float]]:
    """(7, 4) rows (offset, d, a, alpha) in rad and m, and the base offset (m)."""
    file = DEFAULT_ARM_FILE if path is None else Path(path)
    data = yaml.safe_load(file.read_text(encoding="utf-8"))
    try:
        lengths = data["lengths"]

        def length(value: Any) -> float:
            return float(lengths[value]) if isinstance(value, str) else float(value)

        table = np.array(
            [
                [math.radians(j["offset"]), length(j["d"]), length(j["a"]),
                 math.radians(j["alpha"])]
                for j in data["joints"]
            ]
        )
        base = tuple(float(v) for v in data.get("base_offset", (0.0, 0.0, 0.0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{file}: not an arm model file ({exc!r})") from None
    if len(base) != 3:
        raise ValueError(f"{file}: base_offset: expected three numbers")
    return table, (base[0], base[1], base[2])
