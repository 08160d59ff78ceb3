"""The run record: everything a run produced, in one directory that outlives the run.

``record.json`` holds the scenario as run (its complete mapping), the verdict, every
measurement result, every event, the seeds, the versions of everything that ran, the
controller's argv / exit code / stderr tail / outcome as seen (controller_outcome.py),
timing and notes; the bulky data sits next to
it (``series.csv``, one log per bus) and is referenced by relative path, so the directory
can be moved or archived whole.

The bench writes a partial record when it starts (verdict ``ABORTED``: what is left if the
process dies) and the final one in a ``finally``; :meth:`RecordWriter.write` replaces the
file atomically, so a reader never sees half a record. Output is deterministic (sorted
keys, floats in ``repr`` form, non-finite floats as the strings ``nan``/``inf``/``-inf``),
so two equal runs diff clean apart from what :func:`comparable` drops.
"""

from __future__ import annotations

import copy
import datetime as _dt
import json
import math
import os
import platform
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .events import Event, EventLog
from .measurements import MeasurementResult
from .series import Series

__all__ = [
    "RECORD_FILE",
    "RUN_VERDICTS",
    "SERIES_FILE",
    "ControllerInfo",
    "RecordWriter",
    "RunRecord",
    "Timing",
    "collect_versions",
    "comparable",
    "load_record",
    "now_iso",
]

RECORD_FILE = "record.json"
SERIES_FILE = "series.csv"
RECORD_FORMAT = 1
#: A run's verdict: the measurements' outcome, or ABORTED when the run did not finish.
RUN_VERDICTS: tuple[str, ...] = ("PASS", "FAIL", "ERROR", "ABORTED")
#: Packages whose versions every record carries.
_PACKAGES = ("numpy", "python-can", "canopen", "sra-hil")
#: Fields that differ between equal runs (wall clock, host): dropped by comparable().
_WALL_CLOCK_TOP = ("started", "finished", "versions")
_WALL_CLOCK_TIMING = ("wall_s", "realtime_factor", "emulator_lateness")


def now_iso() -> str:
    """The current UTC time, ISO 8601 with milliseconds."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def collect_versions() -> dict[str, str]:
    """Python, the key packages (importlib.metadata) and the platform."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass
class ControllerInfo:
    """The program under test as it ran; ``outcome``: how it ended (SeenOutcome.to_dict)."""

    argv: list[str] = field(default_factory=list)
    exit_code: int | None = None
    stderr_tail: str = ""
    outcome: dict[str, Any] = field(default_factory=dict)


@dataclass
class Timing:
    """Bench and wall time of the run; ``lockstep_timeouts``: cycles that fell back;
    ``emulator_lateness``: a real-time run's own lateness (hil/canopen/lateness.py
    ``LatenessSummary.as_dict``), None in lockstep."""

    wall_s: float | None = None
    bench_s: float | None = None
    realtime_factor: float | None = None
    lockstep_timeouts: int = 0
    emulator_lateness: dict[str, Any] | None = None


@dataclass
class RunRecord:
    """One run (see the module docstring); ``location`` is where it was written/read."""

    scenario: dict[str, Any]
    verdict: str = "ABORTED"
    measurements: list[MeasurementResult] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    series_path: str | None = None
    bus_logs: dict[str, str] = field(default_factory=dict)
    seeds: dict[str, int] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=collect_versions)
    controller: ControllerInfo = field(default_factory=ControllerInfo)
    timing: Timing = field(default_factory=Timing)
    notes: list[str] = field(default_factory=list)
    started: str = field(default_factory=now_iso)
    finished: str | None = None
    location: Path | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.events, EventLog):
            self.events = list(self.events)
        if self.verdict not in RUN_VERDICTS:
            raise ValueError(f"verdict: expected one of {', '.join(RUN_VERDICTS)}, "
                             f"got {self.verdict!r}")

    @property
    def name(self) -> str:
        """The scenario's name."""
        return str(self.scenario.get("name", "?"))

    def path(self, relative: str | None) -> Path | None:
        """A path the record names (series, bus log), resolved against its directory."""
        if relative is None or self.location is None:
            return None
        return self.location / relative

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (deterministic; see the module docstring)."""
        return _jsonable({
            "format": RECORD_FORMAT,
            "scenario": self.scenario,
            "verdict": self.verdict,
            "measurements": [m.to_dict() for m in self.measurements],
            "events": [e.to_dict() for e in self.events],
            "series_path": self.series_path,
            "bus_logs": self.bus_logs,
            "seeds": self.seeds,
            "versions": self.versions,
            "controller": {"argv": list(self.controller.argv),
                           "exit_code": self.controller.exit_code,
                           "stderr_tail": self.controller.stderr_tail,
                           "outcome": self.controller.outcome},
            "timing": {"wall_s": self.timing.wall_s, "bench_s": self.timing.bench_s,
                       "realtime_factor": self.timing.realtime_factor,
                       "lockstep_timeouts": self.timing.lockstep_timeouts,
                       "emulator_lateness": self.timing.emulator_lateness},
            "notes": list(self.notes),
            "started": self.started,
            "finished": self.finished,
        })

    def to_json(self) -> str:
        """The text of record.json."""
        return json.dumps(self.to_dict(), sort_keys=True, indent=2, ensure_ascii=False,
                          allow_nan=False) + "\n"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], location: Path | None = None) -> RunRecord:
        """The inverse of :meth:`to_dict`."""
        fmt = data.get("format")
        if fmt != RECORD_FORMAT:
            raise ValueError(f"run record format {fmt!r}: expected {RECORD_FORMAT}")
        ctl = data.get("controller") or {}
        tim = data.get("timing") or {}
        return cls(
            scenario=dict(data["scenario"]),
            verdict=data["verdict"],
            measurements=[MeasurementResult.from_dict(m) for m in data.get("measurements", [])],
            events=[Event.from_dict(e) for e in data.get("events", [])],
            series_path=data.get("series_path"),
            bus_logs=dict(data.get("bus_logs", {})),
            seeds=dict(data.get("seeds", {})),
            versions=dict(data.get("versions", {})),
            controller=ControllerInfo(list(ctl.get("argv", [])), ctl.get("exit_code"),
                                      str(ctl.get("stderr_tail", "")),
                                      dict(ctl.get("outcome") or {})),
            timing=Timing(_float(tim.get("wall_s")), _float(tim.get("bench_s")),
                          _float(tim.get("realtime_factor")),
                          int(tim.get("lockstep_timeouts", 0)),
                          tim.get("emulator_lateness")),
            notes=list(data.get("notes", [])),
            started=str(data.get("started", "")),
            finished=data.get("finished"),
            location=location,
        )


def _float(value: Any) -> float | None:
    return None if value is None else float(value)


def _jsonable(value: Any) -> Any:
    """Plain JSON types; non-finite floats as strings (float() reads them back)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    raise TypeError(f"run record: cannot store {type(value).__name__} {value!r} as JSON")


def comparable(record_dict: Mapping[str, Any]) -> dict[str, Any]:
    """A record dict without its wall-clock and host fields, for determinism checks."""
    out = copy.deepcopy(dict(record_dict))
    for key in _WALL_CLOCK_TOP:
        out.pop(key, None)
    timing = out.get("timing")
    if isinstance(timing, dict):
        for key in _WALL_CLOCK_TIMING:
            timing.pop(key, None)
    controller = out.get("controller")
    if isinstance(controller, dict):
        # the run directory and the bridge's ephemeral port are in the argv and messages
        controller.pop("argv", None)
        controller.pop("stderr_tail", None)
    return out


def _atomic_write(path: Path, write: Any) -> None:
    """Call ``write(temp_path)`` then move the result over ``path`` in one step."""
    fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(temp))
        with open(temp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.chmod(temp, 0o644)  # mkstemp makes it 0600; a record is for everyone to read
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


class RecordWriter:
    """Writes one run's directory: record.json (atomically, again and again), series.csv."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    @property
    def record_path(self) -> Path:
        """``<directory>/record.json``."""
        return self.directory / RECORD_FILE

    def file(self, name: str) -> Path:
        """A file of the run's directory (a bus log, a plot)."""
        return self.directory / name

    def write(self, record: RunRecord) -> Path:
        """Replace record.json with ``record`` (safe to call repeatedly)."""
        text = record.to_json()
        _atomic_write(self.record_path, lambda p: p.write_text(text, encoding="utf-8"))
        record.location = self.directory
        return self.record_path

    def write_series(self, series: Series) -> str:
        """Write series.csv (atomically); returns its path relative to the directory."""
        _atomic_write(self.directory / SERIES_FILE, series.to_csv)
        return SERIES_FILE


def load_record(path: str | os.PathLike[str]) -> RunRecord:
    """Read a record.json (or the run directory holding one)."""
    file = Path(path)
    if file.is_dir():
        file = file / RECORD_FILE
    data = json.loads(file.read_text(encoding="utf-8"))
    return RunRecord.from_dict(data, location=file.parent)
