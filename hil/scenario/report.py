"""Suite outputs of ``hil accept``: one HTML page, a JUnit XML file, a summary JSON.

``runs`` is a list of ``(RunRecord, png path or None)``. The HTML file is self-contained
(inline CSS, the plots as base64 data URIs) so it can be mailed or archived alone; the
records, series and bus logs it names are linked by paths relative to the HTML file.
The JUnit file is what CI shows: one testcase per scenario in testsuite ``hil.accept``,
a ``<failure>`` for any verdict but PASS (its ``type`` is the verdict) listing the failing
measurements, and a ``<property>`` per measurement (``value unit [low, high] verdict``).
The controller's outcome is the ``controller_outcome`` row of every one of them
(hil/scenario/controller_outcome.py), its note naming the expected and the seen exit.
"""

from __future__ import annotations

import base64
import html
import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

from .measurements import MeasurementResult, format_limits
from .record import RECORD_FILE, RunRecord

__all__ = ["SUITE_NAME", "suite_outcome", "write_html", "write_junit", "write_summary_json"]

SUITE_NAME = "hil.accept"
Run = tuple[RunRecord, str | os.PathLike[str] | None]
_COLOURS = {"PASS": "#1a7f37", "FAIL": "#cf222e", "ERROR": "#bc4c00", "ABORTED": "#6e7781",
            "CUT": "#6e7781"}


def suite_outcome(records: Sequence[RunRecord]) -> str:
    """Any FAIL → FAIL, else any ERROR or ABORTED → ERROR, else PASS."""
    verdicts = {r.verdict for r in records}
    if "FAIL" in verdicts:
        return "FAIL"
    if verdicts & {"ERROR", "ABORTED"}:
        return "ERROR"
    return "PASS"


def _relative(target: Path | None, base: Path) -> str | None:
    """``target`` relative to ``base`` as a POSIX path, or None if unknown."""
    if target is None:
        return None
    return Path(os.path.relpath(Path(target).resolve(), base.resolve())).as_posix()


def _failing(record: RunRecord) -> list[MeasurementResult]:
    return [m for m in record.measurements if m.verdict != "PASS"]


def _value(m: MeasurementResult) -> str:
    return "—" if m.value is None else f"{m.value:.6g}"


# ====================================================================== JUnit


def write_junit(path: str | os.PathLike[str], runs: Sequence[Run]) -> Path:
    """JUnit XML: testsuite hil.accept, one testcase per scenario (module docstring)."""
    out = Path(path)
    records = [record for record, _ in runs]
    not_passed = sum(1 for r in records if r.verdict != "PASS")
    total_time = sum(r.timing.wall_s or 0.0 for r in records)
    root = ET.Element("testsuites", name=SUITE_NAME, tests=str(len(records)),
                      failures=str(not_passed), errors="0", time=f"{total_time:.3f}")
    suite = ET.SubElement(root, "testsuite", name=SUITE_NAME, tests=str(len(records)),
                          failures=str(not_passed), errors="0", skipped="0",
                          time=f"{total_time:.3f}")
    for record in records:
        case = ET.SubElement(suite, "testcase", classname=SUITE_NAME, name=record.name,
                             time=f"{record.timing.wall_s or 0.0:.3f}")
        properties = ET.SubElement(case, "properties")
        ET.SubElement(properties, "property", name="verdict", value=record.verdict)
        for m in record.measurements:
            ET.SubElement(properties, "property", name=m.name, value=m.describe())
        if record.verdict != "PASS":
            failing = _failing(record)
            lines = [f"{m.name} = {m.describe()}" + (f" ({m.note})" if m.note else "")
                     for m in failing]
            lines += [f"note: {n}" for n in record.notes]
            summary = "; ".join(f"{m.name}: {m.verdict}" for m in failing) or "; ".join(
                record.notes) or "no measurement failed"
            failure = ET.SubElement(case, "failure", type=record.verdict,
                                    message=f"{record.verdict}: {summary}")
            failure.text = "\n".join(lines)
        where = _relative(record.location and record.location / RECORD_FILE, out.parent)
        if where is not None or record.notes:
            system_out = ET.SubElement(case, "system-out")
            system_out.text = "\n".join(([f"record: {where}"] if where else [])
                                        + record.notes)
    ET.indent(root)
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)
    return out


# ====================================================================== summary JSON


def write_summary_json(path: str | os.PathLike[str], runs: Sequence[Run]) -> Path:
    """One JSON object: the suite outcome, counts, and per run its verdict and results."""
    out = Path(path)
    records = [record for record, _ in runs]
    counts = {v: sum(1 for r in records if r.verdict == v)
              for v in ("PASS", "FAIL", "ERROR", "ABORTED")}
    items: list[dict[str, Any]] = []
    for record, png in runs:
        items.append({
            "scenario": record.name,
            "verdict": record.verdict,
            "measurements": [m.to_dict() for m in record.measurements],
            "notes": list(record.notes),
            "controller": {"exit_code": record.controller.exit_code,
                           "outcome": record.controller.outcome},
            "record": _relative(record.location and record.location / RECORD_FILE,
                                out.parent),
            "plot": _relative(Path(png) if png is not None else None, out.parent),
            "bench_s": record.timing.bench_s,
            "wall_s": record.timing.wall_s,
        })
    data = {"suite": SUITE_NAME, "outcome": suite_outcome(records), "counts": counts,
            "runs": items}
    out.write_text(json.dumps(data, indent=2, sort_keys=True, ensure_ascii=False) + "\n",
                   encoding="utf-8")
    return out


# ====================================================================== HTML

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #1f2328; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #d0d7de; padding: 0.25em 0.6em; text-align: left;
         vertical-align: top; font-size: 0.9em; }
th { background: #f6f8fa; }
.v { font-weight: bold; }
.m { white-space: nowrap; }
img { max-width: 100%; border: 1px solid #d0d7de; }
section { margin-top: 2em; }
code { font-size: 0.9em; }
"""


def _verdict(verdict: str) -> str:
    colour = _COLOURS.get(verdict, "#1f2328")
    return f'<span class="v" style="color:{colour}">{html.escape(verdict)}</span>'


def _link(target: str | None, text: str) -> str:
    if target is None:
        return html.escape(text)
    return f'<a href="{html.escape(quote(target), quote=True)}">{html.escape(text)}</a>'


def _measurement_line(m: MeasurementResult) -> str:
    unit = f" {m.unit}" if m.unit else ""
    return (f'<div class="m">{html.escape(m.name)}: {html.escape(_value(m) + unit)} '
            f'{html.escape(format_limits(m.low, m.high))} {_verdict(m.verdict)}</div>')


def _anchor(index: int) -> str:
    return f"run-{index}"


def write_html(path: str | os.PathLike[str], runs: Sequence[Run]) -> Path:
    """One self-contained HTML page: summary table, then each run with its plot."""
    out = Path(path)
    base = out.parent
    records = [record for record, _ in runs]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{SUITE_NAME}: {html.escape(suite_outcome(records))}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{SUITE_NAME}: {_verdict(suite_outcome(records))}</h1>",
        f"<p>{len(records)} scenario(s).</p>",
        "<table><tr><th>scenario</th><th>verdict</th><th>measurements</th></tr>",
    ]
    for index, record in enumerate(records):
        lines = "".join(_measurement_line(m) for m in record.measurements) or "—"
        parts.append(f'<tr><td><a href="#{_anchor(index)}">{html.escape(record.name)}</a>'
                     f"</td><td>{_verdict(record.verdict)}</td><td>{lines}</td></tr>")
    parts.append("</table>")
    for index, (record, png) in enumerate(runs):
        parts.extend(_run_section(index, record, png, base))
    parts.append("</body></html>")
    out.write_text("\n".join(parts) + "\n", encoding="utf-8")
    return out


def _run_section(index: int, record: RunRecord, png: str | os.PathLike[str] | None,
                 base: Path) -> list[str]:
    parts = [f'<section id="{_anchor(index)}">',
             f"<h2>{html.escape(record.name)}: {_verdict(record.verdict)}</h2>"]
    description = record.scenario.get("description")
    if description:
        parts.append(f"<p>{html.escape(str(description))}</p>")
    parts.append("<table><tr><th>measurement</th><th>value</th><th>unit</th><th>limits</th>"
                 "<th>verdict</th><th>window [s]</th><th>note</th></tr>")
    for m in record.measurements:
        window = "—" if m.window is None else f"{m.window[0]:g} – {m.window[1]:g}"
        parts.append(
            f"<tr><td>{html.escape(m.name)}</td><td>{html.escape(_value(m))}</td>"
            f"<td>{html.escape(m.unit)}</td><td>{html.escape(format_limits(m.low, m.high))}"
            f"</td><td>{_verdict(m.verdict)}</td><td>{html.escape(window)}</td>"
            f"<td>{html.escape(m.note)}</td></tr>")
    parts.append("</table>")
    if png is not None and Path(png).is_file():
        data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
        parts.append(f'<img alt="{html.escape(record.name, quote=True)}" '
                     f'src="data:image/png;base64,{data}">')
    links = []
    if record.location is not None:
        links.append(_link(_relative(record.location / RECORD_FILE, base), "record.json"))
        if record.series_path:
            links.append(_link(_relative(record.location / record.series_path, base),
                               record.series_path))
        for bus, log in sorted(record.bus_logs.items()):
            links.append(_link(_relative(record.location / log, base), f"bus {bus}: {log}"))
    else:
        links += [html.escape(f"bus {bus}: {log}") for bus, log in sorted(record.bus_logs.items())]
    if links:
        parts.append("<p>" + " · ".join(links) + "</p>")
    timing = record.timing
    facts = [f"bench {timing.bench_s:g} s" if timing.bench_s is not None else "",
             f"wall {timing.wall_s:.3g} s" if timing.wall_s is not None else "",
             f"lockstep timeouts {timing.lockstep_timeouts}",
             f"controller exit {record.controller.exit_code}"]
    parts.append("<p>" + html.escape(", ".join(f for f in facts if f)) + "</p>")
    if record.notes:
        parts.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in record.notes)
                     + "</ul>")
    if record.controller.stderr_tail:
        parts.append("<details><summary>controller stderr (tail)</summary><pre>"
                     + html.escape(record.controller.stderr_tail) + "</pre></details>")
    parts.append("</section>")
    return parts
