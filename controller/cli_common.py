"""What every `sra-controller` subcommand shares: exit codes, input errors, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

EXIT_OK = 0
EXIT_NO_ANSWER = 1
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input found after argument parsing: printed as `sra-controller: error: …`, exit 2."""


class _FloatLiteral:
    """Matches what `float()` reads. argparse takes an argument starting with "-" for an
    option unless it matches its negative-number pattern, which misses -1e-3, -5., -1_0
    and -inf: then `fk … -1e-3` failed with "arguments are required", and fk's own output
    (repr of a float) could not be fed to ik."""

    @staticmethod
    def match(text: str) -> bool:
        try:
            float(text)
        except ValueError:
            return False
        return True


def accept_negative_numbers(parser: argparse.ArgumentParser) -> None:
    """Make ``parser`` read every float form as a number, never as an option (none of its
    options may look like a number)."""
    parser._negative_number_matcher = _FloatLiteral()  # type: ignore[assignment]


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
