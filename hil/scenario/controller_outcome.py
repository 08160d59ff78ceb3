"""The controller's outcome as part of the verdict: what a scenario expects the program
under test to do at its end, what it did, and the judgement of one against the other.

The harness learns the outcome only from what the controller leaves behind, never from
its code: the process's exit code, who ended it (the bench's SIGTERM at the end of the run,
or the controller itself), and its cycle log (docs/cli.md ``--cycle-log``): the last line
``{"event": "end", "exit_code", "reason", "state"}`` and, per cycle, ``trips`` with each
trip's ``reason`` name (the supervisor's reasons of docs/control.md, lower case).

``expect:`` in a scenario file (all keys but ``exit`` optional)::

    expect:
      exit: 4                # 0 done | 1 aborted | 4 safety trip | running
      trip: [ft_stale]       # exit 4: the controller's first trip is one of these
      reason: rebooted       # text its end reason must contain
      docking: done          # exit 0: the sequence reached `done` (end line state)

``running``: the controller is still running when the bench ends the run (``bench.duration``
or the stop event) and stops cleanly on the bench's SIGTERM (exit 130, or −15 for a program
that leaves SIGTERM to its default action). Default: ``{exit: 0, docking: done}`` when the
run stops on the controller's exit, ``{exit: running}`` when it stops on duration or event.

:func:`judge` gives the ``controller_outcome`` result: PASS, FAIL (another outcome: the
note names expected and seen), or ERROR when the controller died — killed by a signal the
bench did not send, crashed (an exit code it does not document, or no end line in its
cycle log), lost its bus (exit 5), interrupted by someone else (130), did not stop on the
bench's SIGTERM — or never reached the control phase (its boot exits are the bench's
problem to report, not a docking outcome). :func:`cut_windows` marks the measurements
whose window the death cut (``CUT``: neither PASS nor FAIL); :func:`judge_run` is both
together. A bench killed while the controller ran (a record rebuilt from its stream,
hil/scenario/rebuild.py) cannot say how the controller ended: :func:`bench_killed` gives
the outcome CUT, and the windows the kill cut are CUT too.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from . import _check as c
from ._check import FieldError
from .events import EventLog
from .measurements import MeasurementResult, MeasurementSpec, evaluate_all
from .series import Series

__all__ = [
    "EXIT_NAMES",
    "OUTCOME",
    "TRIP_REASONS",
    "Expectation",
    "SeenOutcome",
    "bench_killed",
    "cut_windows",
    "judge",
    "judge_run",
    "read_cycle_log",
    "seen_outcome",
]

#: The name of the outcome's row among the measurement results.
OUTCOME = "controller_outcome"
#: sra-controller's exit codes (docs/cli.md), by the names its ExitCode gives them.
EXIT_NAMES: dict[int, str] = {0: "done", 1: "aborted", 2: "usage", 3: "boot_failed",
                              4: "safety_trip", 5: "bus_error", 130: "interrupted"}
#: The exits a scenario may expect (the others always mean the run could not be judged).
EXPECTABLE: dict[int | str, str] = {0: "done", 1: "aborted", 4: "safety_trip",
                                    "running": "running"}
#: The safety supervisor's trip reasons as the cycle log names them (docs/control.md "The
#: safety supervisor", lower case); tests/scenario/test_controller_outcome.py keeps them
#: in step with the controller's.
TRIP_REASONS: tuple[str, ...] = (
    "contact_force", "contact_torque", "emcy", "heartbeat_lost", "sync_lost", "ft_status",
    "ft_stale", "following_error", "ik_failure", "joint_limit",
)
CLEAN_STOP = (130, -signal.SIGTERM)  # the exits of a clean stop on the bench's SIGTERM


# ====================================================================== expectation


@dataclass(frozen=True)
class Expectation:
    """The outcome a scenario expects (the module docstring gives the keys)."""

    exit: int | str = 0
    trip: tuple[str, ...] = ()
    reason: str | None = None
    docking: str | None = None

    @classmethod
    def default(cls, stop_on: str) -> Expectation:
        """Docking done when the controller ends the run, still running when the bench does."""
        if stop_on == "controller_exit":
            return cls(exit=0, docking="done")
        return cls(exit="running")

    @classmethod
    def from_mapping(cls, value: Any, path: str = "expect") -> Expectation:
        """Parse ``expect:``; FieldError names the dotted key."""
        data = c.mapping(value, path)
        c.known_keys(data, path, ("exit", "trip", "reason", "docking"), ("exit",))
        code = data["exit"]
        where = c.join(path, "exit")
        if isinstance(code, bool) or not isinstance(code, int | str) or code not in EXPECTABLE:
            raise FieldError(where, "expected 0 (done), 1 (aborted), 4 (safety_trip) or "
                                    f"running, got {c.show(code)}; the controller's other "
                                    "exits (2, 3, 5, 130, signals) make a run ERROR")
        trip: tuple[str, ...] = ()
        if "trip" in data:
            where = c.join(path, "trip")
            if code != 4:
                raise FieldError(where, f"a trip is expected only with exit 4, got exit "
                                        f"{c.show(code)}")
            items = c.sequence(data["trip"], where)
            if not items:
                raise FieldError(where, "expected a non-empty list of trip reasons, got []")
            trip = tuple(c.string(v, c.join(where, i), choices=TRIP_REASONS)
                         for i, v in enumerate(items))
        reason = None
        if "reason" in data:
            reason = c.string(data["reason"], c.join(path, "reason"))
        docking = None
        if "docking" in data:
            where = c.join(path, "docking")
            docking = c.string(data["docking"], where, choices=("done",))
            if code != 0:
                raise FieldError(where, f"docking done goes with exit 0, got exit "
                                        f"{c.show(code)}")
        return cls(exit=code, trip=trip, reason=reason, docking=docking)

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form (what :meth:`from_mapping` reads back to an equal expectation)."""
        out: dict[str, Any] = {"exit": self.exit}
        if self.trip:
            out["trip"] = list(self.trip)
        if self.reason is not None:
            out["reason"] = self.reason
        if self.docking is not None:
            out["docking"] = self.docking
        return out

    def describe(self) -> str:
        """``exit 4 (safety_trip: ft_stale)``, ``exit 0 with the docking done``, ..."""
        if self.exit == "running":
            text = "still running when the bench ends the run, then a clean stop (exit 130)"
        else:
            text = f"exit {self.exit} ({EXIT_NAMES[int(self.exit)]}"
            text += f": {' or '.join(self.trip)})" if self.trip else ")"
        if self.docking == "done":
            text += " with the docking done"
        if self.reason is not None:
            text += f", reason containing {self.reason!r}"
        return text


# ====================================================================== what was seen


@dataclass(frozen=True)
class SeenOutcome:
    """How the controller ended, from its exit code, the bench's events and its cycle log.

    ``t``: bench time of the exit (the bench's ``controller_exit`` event, or the end of
    the run when the bench stopped it); ``trips``: the reasons of the first cycle that
    tripped; ``died``: why the controller counts as dead ("" when it does not).
    """

    exit_code: int | None
    started: bool
    stopped_by_bench: bool
    t: float | None
    end: Mapping[str, Any] | None
    trips: tuple[str, ...] = ()
    trip_detail: str = ""
    cycle_log: bool = False
    died: str = ""

    @property
    def died_mid_run(self) -> bool:
        """Dead before the bench ended the run: the measurement windows after it are cut."""
        return bool(self.died) and self.started and not self.stopped_by_bench

    def describe(self) -> str:
        """``exit 4 (safety_trip: ft_stale: 3 consecutive ...) at 36.25 s`` and the like."""
        code = self.exit_code
        if code is None:
            return "no exit code (the controller did not run)"
        if code < 0:
            text = f"exit {code} (killed by {_signal_name(-code)})"
        else:
            text = f"exit {code} ({EXIT_NAMES.get(code, 'undocumented')}"
            if self.trips:
                text += f": {', '.join(self.trips)}"
            reason = self.trip_detail or (str(self.end.get("reason", "")) if self.end else "")
            text += f": {reason})" if reason and code != 0 else ")"
            if code == 0 and self.end is not None:
                text += f", sequence state {self.end.get('state')}"
        if self.stopped_by_bench:
            text = f"still running when the bench ended the run; {text} on its SIGTERM"
        if not self.started:
            return f"{text} during its boot"
        return text + ("" if self.t is None else f" at t = {self.t:g} s")

    def to_dict(self) -> dict[str, Any]:
        """The JSON form for record.json's ``controller.outcome``."""
        return {"exit_code": self.exit_code, "started": self.started,
                "stopped_by_bench": self.stopped_by_bench, "t": self.t,
                "end": None if self.end is None else dict(self.end),
                "trips": list(self.trips), "trip_detail": self.trip_detail,
                "cycle_log": self.cycle_log, "died": self.died}


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def read_cycle_log(path: Path) -> tuple[Mapping[str, Any] | None, list[Mapping[str, Any]]]:
    """The end line and the trips of the first cycle that tripped (both may be missing).

    A line cut short by a kill, or anything that is not a JSON object, is skipped.
    """
    end: Mapping[str, Any] | None = None
    trips: list[Mapping[str, Any]] = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if '"trips":[]' in line and '"event"' not in line:
                continue  # the common cycle line: nothing to learn, no need to parse it
            try:
                item = json.loads(line)
            except ValueError:
                continue
            if not isinstance(item, dict):
                continue
            if item.get("event") == "end":
                end = item
            elif not trips and isinstance(item.get("trips"), list) and item["trips"]:
                trips = [t for t in item["trips"] if isinstance(t, dict)]
    return end, trips


def seen_outcome(exit_code: int | None, *, stopped_by_bench: bool, events: EventLog,
                 end_t: float | None, cycle_log: Path | None) -> SeenOutcome:
    """What the controller did (class docstring); ``end_t``: bench time the run ended."""
    started = events.first("control_start") is not None
    exit_event = events.first("controller_exit")
    t = exit_event.t if exit_event is not None else (end_t if started else None)
    end, trips = None, []
    has_log = cycle_log is not None and cycle_log.is_file()
    if has_log:
        assert cycle_log is not None
        end, trips = read_cycle_log(cycle_log)
    names = tuple(dict.fromkeys(str(trip.get("reason", "?")) for trip in trips))
    detail = str(trips[0].get("detail", "")) if trips else ""
    seen = SeenOutcome(exit_code, started, stopped_by_bench, t, end, names, detail, has_log)
    return replace(seen, died=_death(seen))


def _death(seen: SeenOutcome) -> str:
    """Why the controller counts as dead, or "" (the module docstring lists the cases)."""
    code = seen.exit_code
    if code is None or not seen.started:
        return ""  # no control phase: judged as such, not as a death
    if seen.stopped_by_bench:
        if code in CLEAN_STOP:
            return ""
        if code < 0:
            return f"it did not stop on the bench's SIGTERM and was killed by {_signal_name(-code)}"
        return ""  # an exit code of its own choosing on SIGTERM: a wrong outcome, not a death
    if code < 0:
        return f"killed by {_signal_name(-code)}, a signal the bench did not send"
    if code == 130:
        return "interrupted by a signal the bench did not send (exit 130)"
    if code == 5:
        return "it lost its bus (exit 5, bus_error)"
    if code not in EXIT_NAMES:
        return f"it crashed (exit {code}, not one of its documented exit codes)"
    if seen.cycle_log and seen.end is None:
        return f"it crashed (exit {code} with no end line in its cycle log)"
    return ""


# ====================================================================== judging


def judge(expect: Expectation, seen: SeenOutcome) -> MeasurementResult:
    """The ``controller_outcome`` result (module docstring)."""
    expected = 130 if expect.exit == "running" else int(expect.exit)
    value = None if seen.exit_code is None else float(seen.exit_code)
    window = None if seen.t is None else (seen.t, seen.t)

    def result(verdict: str, note: str) -> MeasurementResult:
        return MeasurementResult(OUTCOME, value, "exit code", float(expected), float(expected),
                                 verdict, note, window)  # type: ignore[arg-type]

    said = f"expected {expect.describe()}; seen {seen.describe()}"
    if not seen.started:
        return result("ERROR", f"the controller never reached its control phase: {said}")
    if seen.died:
        at = "" if seen.t is None else f" at t = {seen.t:g} s (bench time)"
        return result("ERROR", f"the controller died{at}: {seen.died} (exit "
                               f"{seen.exit_code}); expected {expect.describe()}")
    wrong = _mismatch(expect, seen)
    if wrong:
        return result("FAIL", f"{said} ({wrong})")
    return result("PASS", f"seen {seen.describe()}, as expected")


def _mismatch(expect: Expectation, seen: SeenOutcome) -> str:
    """What differs from the expectation ("" when nothing does)."""
    code = seen.exit_code
    if expect.exit == "running":
        if not seen.stopped_by_bench:
            return "it exited before the bench ended the run"
        if code not in CLEAN_STOP:
            return f"exit {code} on the bench's SIGTERM instead of a clean stop"
    else:
        if seen.stopped_by_bench:
            return "it had not ended when the bench ended the run"
        if code != expect.exit:
            return f"exit {code} instead of {expect.exit}"
    if expect.trip and not (seen.trips and seen.trips[0] in expect.trip):
        first = seen.trips[0] if seen.trips else ("none in its cycle log" if seen.cycle_log
                                                  else "unknown: no cycle log")
        return f"first trip {first}, not {' or '.join(expect.trip)}"
    if expect.docking == "done":
        state = None if seen.end is None else seen.end.get("state")
        if state != "done":
            return (f"sequence state {state}, not done" if seen.end is not None
                    else "no end line in a cycle log to say the docking is done")
    if expect.reason is not None:
        reason = "" if seen.end is None else str(seen.end.get("reason", ""))
        if expect.reason not in reason:
            return f"end reason {reason!r} does not contain {expect.reason!r}"
    return ""


def cut_windows(specs: Iterable[MeasurementSpec], results: Sequence[MeasurementResult],
                died_at: float, cause: str = "the controller's death") -> list[MeasurementResult]:
    """Each result whose window reaches ``died_at`` (or could not be placed: an anchor event
    that never came, a ``time_between`` without its end) marked ``CUT``, with its value kept
    and a note naming ``cause``; the windows wholly before it stay judged, and a result
    already CUT stays as it is."""
    out = []
    for spec, result in zip(specs, results, strict=True):
        if result.verdict == "CUT":
            out.append(result)
            continue
        unplaced = result.window is None or (spec.kind == "time_between"
                                             and result.verdict == "ERROR")
        if unplaced or result.window[1] >= died_at - 1e-9:  # type: ignore[index]
            where = ("its window could not be placed" if unplaced else
                     f"its window [{result.window[0]:g}, {result.window[1]:g}] s "  # type: ignore[index]
                     "reaches it")
            note = f"cut by {cause} at t = {died_at:g} s: {where}"
            result = replace(result, verdict="CUT",
                             note=f"{note}; {result.note}" if result.note else note)
        out.append(result)
    return out


def judge_run(expect: Expectation, specs: Sequence[MeasurementSpec], series: Series,
              events: EventLog, seen: SeenOutcome) -> list[MeasurementResult]:
    """The run's results: the controller's outcome first, then every measurement, the
    windows the controller's death cut marked CUT (what run_scenario and a rebuilt record
    both judge by)."""
    measured = evaluate_all(specs, series, events)
    if seen.died_mid_run and seen.t is not None:
        measured = cut_windows(specs, measured, seen.t)
    return [judge(expect, seen), *measured]


def bench_killed(expect: Expectation, seen: SeenOutcome, last_t: float | None
                 ) -> MeasurementResult:
    """The ``controller_outcome`` result of a run whose bench was killed while the
    controller still ran: CUT, its outcome unknown (what its cycle log says is noted)."""
    expected = 130 if expect.exit == "running" else int(expect.exit)
    at = "before the control phase" if last_t is None else f"at t = {last_t:g} s"
    note = (f"cut by the bench's death {at} (bench time): the controller was still running; "
            f"expected {expect.describe()}")
    if seen.end is not None:
        note += (f"; its cycle log ends with exit {seen.end.get('exit_code')}: "
                 f"{seen.end.get('reason', '')}")
    window = None if last_t is None else (last_t, last_t)
    return MeasurementResult(OUTCOME, None, "exit code", float(expected), float(expected),
                             "CUT", note, window)
