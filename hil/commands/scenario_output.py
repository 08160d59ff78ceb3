"""What `hil run` and `hil accept` share: the run plan, the run loop, progress and tables.

Both commands turn scenarios into a list of :class:`PlannedRun` (a sweep expands to one run
per value, each in its own sub-directory), hand it to :func:`execute` and print what came
back; so the two cannot drift apart in how they name directories, treat Ctrl-C, show
progress or fold verdicts into an exit code.

`execute` calls ``session.run_scenario`` through the module attribute (imported on first
use: the bench pulls in python-can and canopen, which ``hil --help`` need not pay for), so
tests can monkeypatch ``hil.bench.session.run_scenario`` with a fake bench.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import re
import shutil
import signal
import sys
import textwrap
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from hil import exit_codes
from hil.canopen.lateness import LatenessSummary
from hil.scenario import MeasurementResult, RunRecord, Scenario, load_record
from hil.scenario.controller_outcome import OUTCOME
from hil.scenario.measurements import format_limits
from hil.scenario.record import RECORD_FILE

EXIT_PASS = 0
EXIT_FAIL = 1
EXIT_USAGE = exit_codes.EXIT_USAGE  # shared by every command (hil/exit_codes.py)
EXIT_ERROR = 3  # 0, 1, 3, 4: the verdict codes of hil run / hil accept
EXIT_ABORTED = 4
EXIT_INTERRUPTED = 130  # the shell's code for "ended by SIGINT"

#: A run's (or a batch's folded) verdict → the process exit code.
VERDICT_EXIT = {"PASS": EXIT_PASS, "FAIL": EXIT_FAIL, "ERROR": EXIT_ERROR,
                "ABORTED": EXIT_ABORTED}

MODES = ("lockstep", "realtime")
PLOT_FILE = "plot.png"  # what run_scenario draws into the run directory

EXIT_CODES_EPILOG = """\
exit codes:
  0    PASS: every measurement within its limits, the controller's outcome the expected
  1    FAIL: a measurement outside its limits, or another controller outcome (expect:)
  2    usage error, or a bad scenario/suite file (the message names file and key)
  3    ERROR: the bench could not judge (a run error, a measurement it could not compute,
       a controller that died: its cut windows are CUT)
  4    ABORTED: the bench was interrupted while it ran; later runs are not started
  130  interrupted (Ctrl-C) outside the bench; what ran is still written
several runs fold as FAIL over ABORTED over ERROR over PASS."""

_SAFE = re.compile(r"[^A-Za-z0-9._=+-]+")
_VERDICT_PHASE = re.compile(r": (PASS|FAIL|ERROR|ABORTED)$")


def wrapped(text: str) -> str:
    """A help description filled to 79 columns (the epilog's formatter keeps it raw)."""
    return textwrap.fill(text, 79)


def utc_stamp() -> str:
    """A UTC timestamp for default directory names (sortable, no characters to quote)."""
    return _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")


# ====================================================================== plan


@dataclass(frozen=True)
class PlannedRun:
    """One bench run: an expanded scenario and the directory its record goes to."""

    scenario: Scenario
    directory: Path
    sweep: Scenario | None = None  # the sweep this run is a value of, if it has figures

    @property
    def name(self) -> str:
        """The run's name (``NAME[key=value]`` for a sweep child)."""
        return self.scenario.name


def unique_name(name: str, taken: set[str]) -> str:
    """``name``, or ``name-2``, ``name-3``...: two runs must never share a directory."""
    candidate, n = name, 1
    while candidate in taken:
        n += 1
        candidate = f"{name}-{n}"
    taken.add(candidate)
    return candidate


def plan_runs(scenario: Scenario, directory: Path) -> list[PlannedRun]:
    """The scenario's runs: itself in ``directory``, or one sub-directory per sweep value."""
    children = scenario.expand()
    if scenario.sweep is None:
        return [PlannedRun(children[0], directory)]
    leaf = scenario.sweep.key.rsplit(".", 1)[-1]
    taken: set[str] = set()
    runs = []
    parent = scenario if scenario.sweep.figures else None
    for child, value in zip(children, scenario.sweep.values, strict=True):
        part = _SAFE.sub("_", f"{leaf}={value}").strip("._")[:80] or "value"
        runs.append(PlannedRun(child, directory / unique_name(part, taken), parent))
    return runs


def with_sweep_figures(runs: Sequence[PlannedRun], records: list[RunRecord]) -> list[RunRecord]:
    """``records`` (of ``runs``, in order) with each sweep's own record after its last run.

    A sweep with figures (hil/scenario/sweep_figures.py) is judged as a whole too: its
    record goes to the directory above its runs' and is folded into the batch's verdict
    like any run's. A sweep none of whose runs started gets none, nor does a selection of
    its runs (``hil accept -k``); one interrupted part-way gets an ERROR record.
    """
    from hil.scenario.record import RecordWriter
    from hil.scenario.sweep_figures import sweep_record

    out: list[RunRecord] = []
    for index, record in enumerate(records):
        out.append(record)
        parent = runs[index].sweep
        last = index + 1 == len(records) or runs[index + 1].sweep is not parent
        if parent is None or not last:
            continue
        children = [r for r, run in zip(records, runs, strict=False) if run.sweep is parent]
        planned = sum(1 for run in runs if run.sweep is parent)
        assert parent.sweep is not None
        if planned < len(parent.sweep.values):
            continue  # a selection (-k) of the sweep's runs: no figure of the whole
        root = runs[index].directory.parent
        sweep = sweep_record(parent, children)
        try:
            RecordWriter(root).write(sweep)
        except OSError as exc:
            sweep.notes.append(f"record not written: {exc}")
        sweep.location = root
        out.append(sweep)
    return out


def select(runs: Sequence[PlannedRun], pattern: str | None) -> list[PlannedRun]:
    """The runs whose name contains ``pattern`` (all without one)."""
    return [r for r in runs if pattern is None or pattern in r.name]


def prepare_directory(path: Path) -> str | None:
    """Create the output directory up front; an error message if that is impossible."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"{path}: cannot create the output directory: {exc.strerror or exc}"
    return None


# ====================================================================== running


@dataclass
class Batch:
    """What a run loop produced; ``interrupted``: Ctrl-C reached us (exit 130)."""

    records: list[RunRecord] = field(default_factory=list)
    interrupted: bool = False
    not_started: int = 0

    @property
    def verdict(self) -> str:
        """The folded verdict (see :func:`overall_verdict`)."""
        return overall_verdict(self.records)

    def exit_code(self) -> int:
        """130 if interrupted, else the folded verdict's code."""
        return EXIT_INTERRUPTED if self.interrupted else VERDICT_EXIT[self.verdict]


def overall_verdict(records: Sequence[RunRecord]) -> str:
    """The suite's outcome, with ABORTED kept apart from ERROR (its own exit code)."""
    from hil.scenario.report import suite_outcome

    verdict = suite_outcome(records)
    if verdict == "ERROR" and any(r.verdict == "ABORTED" for r in records):
        return "ABORTED"
    return verdict


def execute(runs: Sequence[PlannedRun], progress: Progress, *, mode: str | None = None,
            plot: bool = True, log_suffix: str = ".blf") -> Batch:
    """Run each planned run in turn; stops at the first ABORTED run or at Ctrl-C.

    An ABORTED record means the bench caught a Ctrl-C itself: the user wants everything
    to stop, not just this run. A KeyboardInterrupt that reaches us leaves the run's
    record on disk (run_scenario writes it before re-raising): it is read back so the
    reports still show the interrupted run.
    """
    from hil.bench import session

    batch = Batch()
    current: PlannedRun | None = None
    try:
        for index, run in enumerate(runs):
            current = run
            progress.start(index, len(runs), run.name)
            record = session.run_scenario(run.scenario, run.directory, mode=mode,
                                          progress=progress.phase, plot=plot,
                                          log_suffix=log_suffix)
            batch.records.append(record)
            current = None
            progress.finish(record)
            if record.verdict == "ABORTED":
                break
    except KeyboardInterrupt:
        batch.interrupted = True
        if current is not None:
            record = partial_record(current)
            batch.records.append(record)
            progress.finish(record)
    batch.not_started = len(runs) - len(batch.records)
    batch.records = with_sweep_figures(runs, batch.records)
    return batch


def partial_record(run: PlannedRun) -> RunRecord:
    """The record an interrupted run left behind, or a stand-in if it left none."""
    try:
        return load_record(run.directory)
    except (OSError, ValueError, KeyError):
        return RunRecord(scenario=run.scenario.to_mapping(), verdict="ABORTED",
                         notes=["interrupted (Ctrl-C) before the record was written"])


def plot_path(record: RunRecord) -> Path | None:
    """The run's plot, if it drew one."""
    path = record.path(PLOT_FILE)
    return path if path is not None and path.is_file() else None


def record_path(record: RunRecord) -> Path | None:
    """Where the run's record.json is (None for a run that never wrote one)."""
    return record.path(RECORD_FILE)


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Ignore Ctrl-C while reports are written: a second Ctrl-C must not lose them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# ====================================================================== progress


class Progress:
    """Progress on stderr: a redrawn status line on a terminal, plain lines otherwise.

    run_scenario reports only at phases (bench up, verdict), and a run takes seconds to
    minutes in between, so on a terminal a thread redraws a spinner with the elapsed time
    to show the bench is alive. Elsewhere (CI logs, pipes) each phase is one plain line:
    no carriage returns in a log file.
    """

    SPINNER = "|/-\\"

    def __init__(self, prog: str, stream: TextIO | None = None, *, enabled: bool = True,
                 interval: float = 0.1) -> None:
        self.prog = prog
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = enabled and _isatty(self.stream)
        self.interval = interval
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._index, self._total, self._text = 0, 0, ""
        self._t0 = time.monotonic()
        self._tick = 0
        self._drawn = False
        self._active = False  # a run is going: the thread may draw

    def __enter__(self) -> Progress:
        if self.tty:
            self._thread = threading.Thread(target=self._redraw, name="hil-progress",
                                            daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the redraw thread and clear the status line."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            self._clear()

    # -- called by the run loop (main thread) -----------------------------------------------

    def start(self, index: int, total: int, name: str) -> None:
        """A run begins."""
        with self._lock:
            self._index, self._total = index, total
            self._text = f"{name}: preparing"
            self._t0 = time.monotonic()
            self._active = True
            self._draw()

    def phase(self, text: str) -> None:
        """run_scenario's ``progress`` callback."""
        with self._lock:
            self._text = text
            if self.tty:
                self._draw()
            elif self.enabled and not _VERDICT_PHASE.search(text):  # finish() says it
                self._write(f"{self._prefix()} {text}\n")

    def finish(self, record: RunRecord) -> None:
        """A run ended: one permanent line with its verdict and wall time."""
        wall = time.monotonic() - self._t0
        with self._lock:
            self._active = False
            self._clear()
            if self.enabled:
                self._write(f"{self._prefix()} {record.name}: {record.verdict} "
                            f"({wall:.1f} s)\n")
            warning = lateness_warning(record)
            if warning:  # also with --quiet: the run's figures are not the bench's best
                self._write(f"{self.prog}: {record.name}: {warning}\n")

    # -- drawing (under the lock) -------------------------------------------------------------

    def _prefix(self) -> str:
        return f"{self.prog}: [{self._index + 1}/{self._total}]"

    def _redraw(self) -> None:
        while not self._stop.wait(self.interval):
            with self._lock:
                self._tick += 1
                self._draw()

    def _draw(self) -> None:
        if not self.tty or not self._active:
            return
        spin = self.SPINNER[self._tick % len(self.SPINNER)]
        bar = ""
        if self._total > 1:
            done = round(10 * self._index / self._total)
            bar = "[" + "#" * done + "-" * (10 - done) + "] "
        elapsed = time.monotonic() - self._t0
        line = f"{spin} {bar}{self._index + 1}/{self._total} {self._text}  {elapsed:.1f} s"
        width = shutil.get_terminal_size((80, 24)).columns - 1
        self._write("\r" + line[:max(width, 10)] + "\x1b[K")
        self._drawn = True

    def _clear(self) -> None:
        if self._drawn:
            self._write("\r\x1b[K")
            self._drawn = False

    def _write(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):  # a closed stderr must not end a run
            self.stream.write(text)
            self.stream.flush()


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


# ====================================================================== tables


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "") -> str:
    """Left-aligned columns two spaces apart (no trailing blanks)."""
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]
    lines = []
    for row in (headers, *rows):
        cells = [cell.ljust(width) for cell, width in zip(row, widths, strict=True)]
        lines.append((indent + "  ".join(cells)).rstrip())
    return "\n".join(lines)


def _number(value: float | None, fmt: str = ".6g") -> str:
    return "-" if value is None else format(value, fmt)


def run_summary(record: RunRecord) -> str:
    """One run: its measurements, verdict, files and timing (what `hil run` prints)."""
    lines = [f"{record.name}: {record.verdict}"]
    if record.measurements:
        rows = [(m.name, _number(m.value), m.unit or "-", format_limits(m.low, m.high),
                 m.verdict) for m in record.measurements]
        lines.append(table(("measurement", "value", "unit", "limits", "verdict"), rows,
                           indent="  "))
        lines += [f"  {m.name}: {m.note}" for m in record.measurements
                  if m.note and (m.verdict != "PASS" or m.name == OUTCOME)]
    else:
        lines.append("  no measurements")
    lines.append(f"  verdict:  {record.verdict}")
    where = record_path(record)
    lines.append(f"  record:   {where if where is not None else 'not written'}")
    plot = plot_path(record)
    lines.append(f"  plot:     {plot if plot is not None else 'none'}")
    for bus, log in sorted(record.bus_logs.items()):
        lines.append(f"  bus log:  {bus}: {record.path(log) or log}")
    timing = record.timing
    if timing.bench_s is not None or timing.wall_s is not None:  # a sweep's record has none
        lines.append(f"  timing:   wall {_number(timing.wall_s, '.1f')} s, bench "
                     f"{_number(timing.bench_s, '.1f')} s, real-time factor "
                     f"{_number(timing.realtime_factor, '.2f')}"
                     + (f", {timing.lockstep_timeouts} lockstep timeouts"
                        if timing.lockstep_timeouts else ""))
    lines += [f"  note:     {note}" for note in record.notes]
    return "\n".join(lines)


def lateness_warning(record: RunRecord) -> str:
    """The one-line warning of a real-time run the emulator's own stalls affected."""
    figures = record.timing.emulator_lateness
    return LatenessSummary.from_dict(figures).warning() if figures else ""


def _outcome_cell(record: RunRecord, m: MeasurementResult) -> str:
    """``controller_outcome: exit 4 ft_stale, expected 0``: seen against expected, short."""
    seen = "none" if m.value is None else f"{m.value:g}"
    trips = record.controller.outcome.get("trips") or []
    if trips:
        seen += f" {trips[0]}"
    expect = record.scenario.get("expect") or {}
    expected = "running" if expect.get("exit") == "running" else (
        "?" if m.low is None else f"{m.low:g}")
    text = f"{m.name}: exit {seen}, expected {expected}"
    return text if m.verdict == "FAIL" else f"{text} ({m.verdict})"


def failing_summary(record: RunRecord) -> str:
    """The measurements that did not pass (or the first note when none is to blame); the
    controller's outcome as seen against expected."""
    names = [_outcome_cell(record, m) if m.name == OUTCOME
             else m.name if m.verdict == "FAIL" else f"{m.name} ({m.verdict})"
             for m in record.measurements if m.verdict != "PASS"]
    if names:
        return ", ".join(names)
    if record.verdict != "PASS" and record.notes:
        note = record.notes[-1]
        return note if len(note) <= 60 else note[:57] + "..."
    return "-"


def suite_table(records: Sequence[RunRecord]) -> str:
    """One line per run: scenario, verdict, failing measurements, wall s."""
    rows = [(r.name, r.verdict, failing_summary(r), _number(r.timing.wall_s, ".1f"))
            for r in records]
    return table(("scenario", "verdict", "failing", "wall s"), rows)


def counts(records: Sequence[RunRecord]) -> str:
    """``2 PASS, 1 FAIL``: how many runs had each verdict."""
    found = [(v, sum(1 for r in records if r.verdict == v))
             for v in ("PASS", "FAIL", "ERROR", "ABORTED")]
    return ", ".join(f"{n} {v}" for v, n in found if n) or "no runs"
