"""What the record stream costs the bench process: the figure of docs/harness.md "A killed
run keeps its record".

    python scripts/record_stream_cost.py [-o DIR] [SCENARIO]

Runs SCENARIO (default fig8_paper) once in this process, measuring the thread CPU time
spent in RecordStream.flush (taking the new rows and events, pickling them, writing them
into the writer process's pipe) against the whole process's CPU time, and prints both and
the cost per row. CPU time, not wall time: the figure does not depend on how busy the
machine is. Run outputs go to DIR (default a temporary directory).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from typing import Any

from hil.bench import record_stream
from hil.bench.session import run_scenario
from hil.scenario import load_scenario


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="fig8_paper")
    parser.add_argument("-o", "--out", default=None)
    args = parser.parse_args()
    spent = {"cpu_s": 0.0, "rows": 0}
    original = record_stream.RecordStream.flush

    def measured(self: Any) -> None:
        t0, rows = time.thread_time(), self._rows
        original(self)
        spent["cpu_s"] += time.thread_time() - t0
        spent["rows"] += self._rows - rows

    record_stream.RecordStream.flush = measured  # type: ignore[method-assign]
    out = args.out or tempfile.mkdtemp(prefix="record-stream-cost-")
    cpu0 = _cpu_s()
    record = run_scenario(load_scenario(args.scenario), out, plot=False)
    cpu = _cpu_s() - cpu0
    rows = max(1, int(spent["rows"]))
    print(f"{record.name}: {record.verdict}; {rows} rows streamed with "
          f"{spent['cpu_s'] * 1e3:.1f} ms of CPU ({spent['cpu_s'] / rows * 1e6:.2f} µs a row), "
          f"{100 * spent['cpu_s'] / cpu:.2f} % of the bench process's {cpu:.2f} s; "
          f"real-time factor {record.timing.realtime_factor or 0:.1f}; record in {out}")


if __name__ == "__main__":
    main()
