"""The docs' table of built-in scenarios and their figures, made from an accept run.

``hil accept -o DIR`` writes DIR/summary.json; :func:`markdown_table` turns it into one
Markdown table (a row per measurement: value, limits, the scenario's reference figure,
verdict) and :func:`replace_block` puts it between the ``<!-- scenario-table -->`` and
``<!-- /scenario-table -->`` lines of a document, so the figures in docs/harness.md are
always the ones a run printed (``python scripts/scenario_table.py DIR/summary.json
docs/harness.md``), never typed in by hand.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

from .measurements import format_limits
from .spec import ScenarioError, load_scenario

__all__ = ["BEGIN", "END", "markdown_table", "replace_block"]

BEGIN = "<!-- scenario-table -->"
END = "<!-- /scenario-table -->"
_BASE = re.compile(r"^([a-z0-9_]+)")


def _references(name: str) -> dict[str, float]:
    """Reference figures of the built-in a run (or sweep child) comes from, by measurement."""
    match = _BASE.match(name)
    try:
        scenario = load_scenario(match.group(1) if match else name)
    except ScenarioError:
        return {}
    refs = {m.name: m.reference for m in scenario.measurements if m.reference is not None}
    if scenario.sweep is not None:
        refs.update({f.name: f.reference for f in scenario.sweep.figures
                     if f.reference is not None})
    return refs  # type: ignore[return-value]


def _number(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, str):  # non-finite floats come back as strings
        return value
    return f"{float(value):.4g}"


def markdown_table(summary: Mapping[str, Any]) -> str:
    """The table for a summary.json mapping (``runs`` in suite order)."""
    lines = ["| run | measurement | value | limits | reference | verdict |",
             "|---|---|---|---|---|---|"]
    for run in summary.get("runs", []):
        name = str(run["scenario"])
        refs = _references(name)
        shown = f"`{name}`"
        measurements = run.get("measurements") or [{}]
        for m in measurements:
            if not m:
                lines.append(f"| {shown} | – | – | – | – | {run['verdict']} |")
                continue
            unit = f" {m['unit']}" if m.get("unit") else ""
            low = None if m.get("low") in (None, "-inf") else float(m["low"])
            high = None if m.get("high") in (None, "inf") else float(m["high"])
            lines.append(f"| {shown} | {m['name']} | {_number(m.get('value'))}{unit} | "
                         f"{format_limits(low, high)} | {_number(refs.get(m['name']))} | "
                         f"{m['verdict']} |")
            shown = ""
        if len(measurements) > 1 or run["verdict"] != measurements[0].get("verdict"):
            lines.append(f"| | *run* | | | | **{run['verdict']}** |")
    return "\n".join(lines)


def replace_block(text: str, table: str) -> str:
    """``text`` with the lines between the markers replaced by ``table``."""
    begin, end = text.find(BEGIN), text.find(END)
    if begin < 0 or end < begin:
        raise ValueError(f"no {BEGIN} … {END} block to replace")
    return text[:begin + len(BEGIN)] + "\n" + table + "\n" + text[end:]
