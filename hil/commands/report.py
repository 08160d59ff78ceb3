"""`hil report RUN_DIR`: a run's report from its directory, killed runs included.

What it is for: a run whose bench was killed (SIGKILL, the OOM killer, a lost CI runner)
left its record stream (record.stream.jsonl) but no final record.json, series.csv or plot;
this rebuilds them from the stream (hil/scenario/rebuild.py: verdict ABORTED, the last
bench time, the windows the kill cut marked CUT) and prints the table `hil run` prints. A
run that finished is reported from its own record.json and series.csv, which are left as
they are; the plot is drawn again either way.

Exit codes follow docs/cli.md's one table, not `hil run`'s verdict codes: the task here is
the report, so 0 means it was written (whatever the run's verdict, which the table and
record.json give), 1 that it could not be written, 2 that RUN_DIR holds no run to report.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import scenario_output as out

PROG = "hil report"
EXIT_DONE, EXIT_NOT_WRITTEN = 0, 1


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "report",
        help="rebuild a run's record, series and plot (a killed run's from its stream)",
        description=out.wrapped(
            "Report the run in RUN_DIR: a run that did not finish (its bench was killed) "
            "gets record.json, series.csv and plot.png rebuilt from its record stream, "
            "marked ABORTED with the last bench time; a finished run is reported from its "
            "record.json. Prints the table `hil run` prints."
        ),
        epilog=("exit codes:\n  0  the report is written (the run's verdict is in the table "
                "and record.json)\n  1  it could not be written (RUN_DIR not writable)\n"
                "  2  RUN_DIR holds no run (no record stream, no record.json), or an "
                "unreadable one"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("directory", metavar="RUN_DIR", help="a run directory (hil run -o)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw plot.png")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.scenario.rebuild import report_of
    from hil.scenario.record import RecordWriter
    from hil.scenario.stream import StreamError

    directory = Path(args.directory)
    try:
        report = report_of(directory)
    except StreamError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return out.EXIT_USAGE
    record = report.record
    try:
        with out.sigint_deferred():
            if report.rebuilt:
                writer = RecordWriter(directory)
                if len(report.series):
                    writer.write_series(report.series)
                writer.write(record)
            if not args.no_plot and len(report.series):
                from hil.scenario.events import EventLog
                from hil.scenario.plots import plot_run

                plot_run(report.series, EventLog(record.events), record.measurements,
                         report.specs, directory / out.PLOT_FILE, title=record.name)
    except OSError as exc:
        print(f"{PROG}: error: {directory}: cannot write the report: "
              f"{exc.strerror or exc}", file=sys.stderr, flush=True)
        return EXIT_NOT_WRITTEN
    print(out.run_summary(record))
    return EXIT_DONE
