"""The docs' scenario table is made from an accept run's summary.json, not typed by hand."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.scenario.scenario_table import BEGIN, END, markdown_table, replace_block

ROOT = Path(__file__).resolve().parents[2]
SUMMARY = {"runs": [
    {"scenario": "fig8_paper", "verdict": "PASS", "measurements": [
        {"name": "peak_force", "value": 336.477, "unit": "N", "low": None, "high": 391.0,
         "verdict": "PASS"},
        {"name": "plateau_force", "value": 319.588, "unit": "N", "low": 288.0, "high": 352.0,
         "verdict": "PASS"}]},
    {"scenario": "stability_paper[sweep]", "verdict": "FAIL", "measurements": [
        {"name": "ringing_onset", "value": 41000.0, "unit": "N/m", "low": 53380.0,
         "high": 72220.0, "verdict": "FAIL"}]},
]}


def test_each_measurement_is_a_row_with_the_scenarios_reference() -> None:
    table = markdown_table(SUMMARY).splitlines()
    assert table[2] == "| `fig8_paper` | peak_force | 336.5 N | [-inf, 391] | 340 | PASS |"
    assert table[3] == "|  | plateau_force | 319.6 N | [288, 352] | 320 | PASS |"
    assert table[4] == "| | *run* | | | | **PASS** |"
    assert table[5] == ("| `stability_paper[sweep]` | ringing_onset | 4.1e+04 N/m | "
                        "[53380, 72220] | 6.283e+04 | FAIL |")


def test_the_block_between_the_markers_is_replaced_and_nothing_else() -> None:
    text = f"intro\n{BEGIN}\nold table\n{END}\noutro\n"
    out = replace_block(text, "new")
    assert out == f"intro\n{BEGIN}\nnew\n{END}\noutro\n"
    with pytest.raises(ValueError, match="block"):
        replace_block("no markers", "new")


def test_the_script_writes_the_docs_block(tmp_path: Path) -> None:
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(SUMMARY), encoding="utf-8")
    doc = tmp_path / "doc.md"
    doc.write_text(f"a\n{BEGIN}\n{END}\n", encoding="utf-8")
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "scenario_table.py"),
                           str(summary), str(doc)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "| `fig8_paper` | peak_force |" in doc.read_text(encoding="utf-8")
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "scenario_table.py"),
                          str(tmp_path / "missing.json"), str(doc)], capture_output=True,
                         text=True, check=False)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_the_harness_doc_has_the_generated_block() -> None:
    text = (ROOT / "docs" / "harness.md").read_text(encoding="utf-8")
    assert BEGIN in text and END in text
    assert "| run | measurement | value | limits | reference | verdict |" in text
