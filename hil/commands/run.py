"""`hil run SCENARIO...`: run scenarios on the bench, judge them, exit with the verdict.

What it is for: one docking run (or a sweep) from the command line, with the verdict as the
exit code so a script or CI step can branch on it, and the run directory (record.json,
series, bus logs, plot) left behind to look at. Every scenario is loaded and validated
before the first bench starts, so a typo in the last file does not cost the first run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.scenario import RunRecord, Scenario, ScenarioError, load_scenario

from . import scenario_output as out

PROG = "hil run"
DEFAULT_ROOT = Path("hil-runs")


def _suffix(text: str) -> str | None:
    """'.asc' or 'asc' → '.asc' when python-can has a writer for it (its Logger picks the
    format by suffix), else None."""
    from can.io.logger import MESSAGE_WRITERS

    suffix = (text if text.startswith(".") else f".{text}").lower()
    return suffix if suffix in MESSAGE_WRITERS else None


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "run",
        help="run scenarios on the bench and judge them (exit code = verdict)",
        description=out.wrapped(
            "Run each SCENARIO (a built-in name or a YAML path) on the emulated bench, "
            "evaluate its measurements and print a summary. A sweep runs once per value, "
            "each in a sub-directory. With one SCENARIO and -o DIR the record goes to DIR; "
            "with several, to DIR/<name>/."
        ),
        epilog=out.EXIT_CODES_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                        help="a built-in scenario name or a scenario YAML file")
    parser.add_argument("-o", "--out", metavar="DIR", default=None,
                        help="output directory (default hil-runs/<scenario>-<UTC timestamp>)")
    parser.add_argument("--mode", choices=out.MODES, default=None,
                        help="bench time mode, overriding the scenario's")
    parser.add_argument("--json", action="store_true",
                        help="print the record as JSON on stdout instead of the table "
                        "(a list when there are several runs)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw plot.png")
    parser.add_argument("--bus-log-format", default=".blf", metavar="SUFFIX",
                        help="python-can log format of the bus logs, by suffix: .blf (default), "
                        ".asc, .log, .csv, .trc, ...")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Load everything, run it, print the summary (or JSON); the exit code is the verdict."""
    suffix = _suffix(args.bus_log_format)
    if suffix is None:
        from can.io.logger import MESSAGE_WRITERS

        return _error(f"--bus-log-format: expected one of {', '.join(sorted(MESSAGE_WRITERS))}"
                      f", got {args.bus_log_format!r}")
    from hil.bench.controller_check import check_controller_configs  # imports the bench

    try:
        scenarios = [load_scenario(name) for name in args.scenarios]
        runs = _plan(scenarios, args.out, out.utc_stamp())
        check_controller_configs([r.scenario for r in runs])
    except ScenarioError as exc:
        return _error(str(exc))
    roots = {Path(args.out)} if args.out else {r.directory for r in runs}
    for root in sorted(roots):
        problem = out.prepare_directory(root)
        if problem is not None:
            return _error(problem)
    with out.Progress(PROG, enabled=not args.quiet) as progress:
        batch = out.execute(runs, progress, mode=args.mode, plot=not args.no_plot,
                            log_suffix=suffix)
    if args.json:
        items = [_json(record) for record in batch.records]
        print(json.dumps(items[0] if len(items) == 1 else items, indent=2, sort_keys=True,
                         ensure_ascii=False))
    else:
        print("\n\n".join(out.run_summary(record) for record in batch.records))
        if len(batch.records) > 1:
            print(f"\noverall: {batch.verdict} ({out.counts(batch.records)})")
    if batch.not_started:
        print(f"{PROG}: {batch.not_started} run(s) not started", file=sys.stderr)
    if batch.interrupted:
        last = batch.records[-1] if batch.records else None
        where = out.record_path(last) if last is not None else None
        print(f"{PROG}: interrupted; record: {where or 'not written'}", file=sys.stderr)
    return batch.exit_code()


def _plan(scenarios: list[Scenario], out_dir: str | None, stamp: str) -> list[out.PlannedRun]:
    """Directories as the description says; a name given twice gets ``-2``."""
    taken: set[str] = set()
    runs: list[out.PlannedRun] = []
    for scenario in scenarios:
        if out_dir is None:
            directory = DEFAULT_ROOT / out.unique_name(f"{scenario.name}-{stamp}", taken)
        elif len(scenarios) == 1:
            directory = Path(out_dir)
        else:
            directory = Path(out_dir) / out.unique_name(scenario.name, taken)
        runs += out.plan_runs(scenario, directory)
    return runs


def _json(record: RunRecord) -> dict[str, Any]:
    """record.json's content plus where it lies (scripts want the directory)."""
    data = record.to_dict()
    data["location"] = None if record.location is None else str(record.location)
    return data


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return out.EXIT_USAGE
