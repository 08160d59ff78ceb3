"""Scenarios, measurements, run records and reports: the harness's judging layer.

A scenario file (spec.py) says what a bench run is and how it is judged; the bench records
a :class:`Series` (one row per host SYNC) and an :class:`EventLog` while it runs;
measurements.py turns those into results with units, limits and verdicts; record.py keeps
everything in a run directory; plots.py and report.py make what people and CI read.
Nothing here imports the controller (it is started as a process, never imported).

plots.py and report.py need matplotlib: their names (``plot_run``, ``write_html``, ...) are
re-exported lazily, so loading a scenario does not pay for importing it.
"""

from __future__ import annotations

import importlib
from typing import Any

from .events import EVENT_NAMES, Event, EventLog
from .measurements import (
    KINDS,
    Anchor,
    MeasurementResult,
    MeasurementSpec,
    Window,
    evaluate,
    evaluate_all,
    outcome,
)
from .record import (
    ControllerInfo,
    RecordWriter,
    RunRecord,
    Timing,
    collect_versions,
    comparable,
    load_record,
)
from .series import Series
from .spec import (
    ACTIONS,
    FAULTS,
    Scenario,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
)

#: Names re-exported on first use (module __getattr__), by module.
_LAZY = {
    "plot_run": "plots",
    "plot_sweep": "plots",
    "write_html": "report",
    "write_junit": "report",
    "write_summary_json": "report",
}


def __getattr__(name: str) -> Any:
    """Import plots/report on first use of one of their names (matplotlib is slow)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hil.scenario' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "ACTIONS",
    "EVENT_NAMES",
    "FAULTS",
    "KINDS",
    "Anchor",
    "ControllerInfo",
    "Event",
    "EventLog",
    "MeasurementResult",
    "MeasurementSpec",
    "RecordWriter",
    "RunRecord",
    "Scenario",
    "ScenarioError",
    "Series",
    "Timing",
    "Window",
    "builtin_scenarios",
    "collect_versions",
    "comparable",
    "evaluate",
    "evaluate_all",
    "load_record",
    "load_scenario",
    "outcome",
    "parse_scenario",
    "plot_run",  # lazy from here on (see __getattr__)
    "plot_sweep",
    "write_html",
    "write_junit",
    "write_summary_json",
]
