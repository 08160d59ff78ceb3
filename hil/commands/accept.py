"""`hil accept [SUITE]`: the acceptance suite, run whole, reported for people and for CI.

What it is for: the one command a release (or a CI job) runs. Every scenario of the suite
(default: every built-in except ``example``, which demonstrates the file format and is not
a requirement) runs into DIR/<name>/, then DIR/report.html (self-contained, plots inline),
DIR/junit.xml and DIR/summary.json are written, also after Ctrl-C, so nothing that ran is
lost. The exit code is the suite verdict.

A suite file is YAML::

    name: nightly                     # required, a non-empty string
    scenarios: [fig8_paper, my.yaml]  # required: built-in names or paths (relative to it)
    mode: realtime                    # optional: lockstep | realtime, for every scenario
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.scenario import RunRecord, Scenario, ScenarioError, builtin_scenarios, load_scenario
from hil.scenario import _check as check
from hil.scenario._check import FieldError
from hil.yaml_file import read_yaml_file

from . import scenario_output as out

PROG = "hil accept"
#: Built-ins that are not acceptance criteria.
NOT_IN_SUITE = frozenset({"example"})
SUITE_KEYS = ("name", "scenarios", "mode")
REPORT_FILES = ("report.html", "junit.xml", "summary.json")


class SuiteError(ValueError):
    """A suite file that cannot be used; the message names file, key and expectation."""


@dataclass(frozen=True)
class Suite:
    """What to run: scenario references as written, resolved against ``base_dir``."""

    name: str
    scenarios: tuple[str, ...]
    mode: str | None = None
    base_dir: Path | None = None
    label: str = "<built-in suite>"


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "accept",
        help="run the acceptance suite; HTML, JUnit and JSON reports (exit code = verdict)",
        description=out.wrapped(
            "Run every scenario of SUITE (default: every built-in scenario except "
            f"{', '.join(sorted(NOT_IN_SUITE))}) into DIR/<name>/, then write DIR/report.html, "
            "DIR/junit.xml and DIR/summary.json (also after Ctrl-C) and print a summary. "
            "SUITE is a YAML file: name: STR, scenarios: [names or paths], optional "
            "mode: lockstep|realtime."
        ),
        epilog=out.EXIT_CODES_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("suite", nargs="?", metavar="SUITE", default=None,
                        help="a suite file (default: the built-in scenarios)")
    parser.add_argument("-o", "--out", metavar="DIR", default=None,
                        help="output directory (default hil-accept-<UTC timestamp>)")
    parser.add_argument("--mode", choices=out.MODES, default=None,
                        help="bench time mode, overriding the suite's and the scenarios'")
    parser.add_argument("-k", metavar="PATTERN", dest="pattern", default=None,
                        help="only runs whose name contains PATTERN (sweep runs are "
                        "named NAME[key=value])")
    parser.add_argument("--list", action="store_true",
                        help="print what would run and exit")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Load the suite, run it, write the reports, print the table; exit code = verdict."""
    out_dir = Path(args.out) if args.out else Path(f"hil-accept-{out.utc_stamp()}")
    try:
        suite = default_suite() if args.suite is None else load_suite(args.suite)
        runs = out.select(plan_suite(suite, out_dir), args.pattern)
    except (SuiteError, ScenarioError) as exc:
        return _error(str(exc))
    if not runs:
        return _error(f"-k {args.pattern}: no run of suite {suite.name!r} matches")
    if args.list:
        _print_list(suite, runs, args.mode or suite.mode)
        return out.EXIT_PASS
    from hil.bench.controller_check import check_controller_configs  # imports the bench

    try:
        check_controller_configs([r.scenario for r in runs])
    except ScenarioError as exc:
        return _error(str(exc))
    problem = out.prepare_directory(out_dir)
    if problem is not None:
        return _error(problem)
    with out.Progress(PROG, enabled=not args.quiet) as progress:
        batch = out.execute(runs, progress, mode=args.mode or suite.mode)
    try:
        with out.sigint_deferred():
            paths = write_reports(out_dir, batch.records)
    except OSError as exc:
        print(f"{PROG}: error: cannot write the reports into {out_dir}: {exc}",
              file=sys.stderr)
        return out.EXIT_ERROR
    print(out.suite_table(batch.records) if batch.records else "no run finished")
    print(f"\nsuite {suite.name}: {batch.verdict} ({out.counts(batch.records)})")
    for path in paths:
        print(f"  {path}")
    if batch.not_started:
        print(f"{PROG}: {batch.not_started} run(s) not started", file=sys.stderr)
    if batch.interrupted:
        print(f"{PROG}: interrupted; reports of what ran in {out_dir}", file=sys.stderr)
    return batch.exit_code()


# ====================================================================== the suite


def default_suite() -> Suite:
    """Every built-in scenario that is an acceptance criterion."""
    names = tuple(n for n in builtin_scenarios() if n not in NOT_IN_SUITE)
    return Suite(name="builtin", scenarios=names)


def load_suite(path: str) -> Suite:
    """Read and validate a suite file (module docstring); SuiteError names file and key."""
    file = Path(path)
    data = read_yaml_file(file, path, SuiteError, missing="expected a suite file (YAML)",
                          directory="expected a suite file (YAML)")
    try:
        return parse_suite(data, base_dir=file.resolve().parent, label=path)
    except FieldError as exc:
        raise SuiteError(f"{path}: {exc}") from None


def parse_suite(data: Any, *, base_dir: Path | None = None, label: str = "<suite>") -> Suite:
    """Validate parsed YAML; raises FieldError with the dotted key."""
    if not isinstance(data, Mapping):
        raise FieldError("", f"expected a mapping with keys {', '.join(SUITE_KEYS)} at the "
                             f"top level, got {type(data).__name__}")
    check.known_keys(check.mapping(data, ""), "", SUITE_KEYS, ("name", "scenarios"))
    name = check.string(data["name"], "name")
    items = check.sequence(data["scenarios"], "scenarios")
    if not items:
        raise FieldError("scenarios", "expected a non-empty list of scenario names or paths, "
                                      "got []")
    first: dict[str, int] = {}
    for i, item in enumerate(items):
        where = f"scenarios[{i}]"
        check.string(item, where)
        if item in first:
            raise FieldError(where, f"expected each scenario once, got {item!r} again "
                                    f"(also scenarios[{first[item]}])")
        first[item] = i
    mode = data.get("mode")
    if mode is not None:
        mode = check.string(mode, "mode", choices=out.MODES)
    return Suite(name=name, scenarios=tuple(items), mode=mode, base_dir=base_dir, label=label)


def load_suite_scenarios(suite: Suite) -> list[Scenario]:
    """Each entry loaded (a built-in name, else a path relative to the suite file)."""
    builtins = set(builtin_scenarios())
    scenarios = []
    for i, entry in enumerate(suite.scenarios):
        target: str | Path = entry
        if entry not in builtins and suite.base_dir is not None:
            target = suite.base_dir / entry
        try:
            scenarios.append(load_scenario(target))
        except ScenarioError as exc:
            raise ScenarioError(f"{suite.label}: scenarios[{i}]: {exc}") from None
    return scenarios


def plan_suite(suite: Suite, out_dir: Path) -> list[out.PlannedRun]:
    """Every run of the suite, each scenario in DIR/<name>/ (sweeps below that)."""
    taken: set[str] = set()
    runs: list[out.PlannedRun] = []
    for scenario in load_suite_scenarios(suite):
        runs += out.plan_runs(scenario, out_dir / out.unique_name(scenario.name, taken))
    return runs


# ====================================================================== output


def write_reports(out_dir: Path, records: list[RunRecord]) -> list[Path]:
    """report.html, junit.xml, summary.json for the runs there are (maybe none)."""
    from hil.scenario import report

    runs = [(record, out.plot_path(record)) for record in records]
    html, junit, summary = (out_dir / name for name in REPORT_FILES)
    return [report.write_html(html, runs), report.write_junit(junit, runs),
            report.write_summary_json(summary, runs)]


def _print_list(suite: Suite, runs: list[out.PlannedRun], mode: str | None) -> None:
    rows = []
    for r in runs:
        source = r.scenario.source
        rows.append((r.name, mode or r.scenario.bench.mode, f"{r.scenario.bench.duration:g}",
                     str(source) if source is not None else "-"))
    print(out.table(("scenario", "mode", "duration s", "file"), rows))
    print(f"\nsuite {suite.name}: {len(runs)} run(s)")


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return out.EXIT_USAGE
