"""Keep N cores busy for a bounded time: the "busy CI runner" the test suite must survive.

    python scripts/cpu_hog.py [--procs 2] [--seconds 900]

Each process spins in pure Python (no I/O, no memory growth) until the time is up, then
exits; Ctrl-C or SIGTERM ends them all at once. Used for the suite's under-load tally in
docs/benchmarks.md: `python scripts/cpu_hog.py & tox; wait`.
"""

from __future__ import annotations

import argparse
import multiprocessing
import signal
import sys
import time


def spin(until: float) -> None:
    """Busy-loop until the monotonic clock reaches ``until``."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    x = 0
    while time.monotonic() < until:
        for _ in range(10_000):
            x = (x * 1_103_515_245 + 12_345) & 0xFFFFFFFF


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--procs", type=int, default=2, help="busy processes (default 2)")
    parser.add_argument("--seconds", type=float, default=900.0,
                        help="how long, at most 3600 (default 900)")
    args = parser.parse_args(argv)
    if not 1 <= args.procs <= 64 or not 0 < args.seconds <= 3600:
        print("cpu_hog.py: error: --procs 1..64 and --seconds in (0, 3600]", file=sys.stderr)
        return 2
    until = time.monotonic() + args.seconds
    procs = [multiprocessing.Process(target=spin, args=(until,), daemon=True)
             for _ in range(args.procs)]
    for p in procs:
        p.start()

    def stop(_signum: int, _frame: object) -> None:
        for p in procs:
            p.terminate()
        sys.exit(130)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    for p in procs:
        p.join()
    return 0


if __name__ == "__main__":
    sys.exit(main())
