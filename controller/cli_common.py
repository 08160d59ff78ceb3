"""What every `sra-controller` subcommand shares: exit codes, input errors, JSON output."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

EXIT_OK = 0
EXIT_NO_ANSWER = 1
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input found after argument parsing: printed as `sra-controller: error: …`, exit 2."""


def require_finite(values: list[float], what: str) -> list[float]:
    """Refuse NaN and infinities with the position of the first bad value."""
    for i, value in enumerate(values):
        if not math.isfinite(value):
            raise UsageError(f"{what}[{i}]: expected a finite number, got {value!r}")
    return values


def json_safe(value: Any) -> Any:
    """JSON has no NaN: non-finite floats become null, numpy values plain Python."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(document: dict[str, Any]) -> None:
    json.dump(json_safe(document), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
