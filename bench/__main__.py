"""``python -m bench [NAME [ARGS]]``: one benchmark, or with no NAME every headline one.

Each ``bench/NAME.py`` has ``main(argv)``, prints its figures beside a baseline measured in
the same run, and returns non-zero when a target is missed.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def _available() -> list[str]:
    here = Path(__file__).parent
    return sorted(p.stem for p in here.glob("*.py") if not p.stem.startswith("_"))


# What `python -m bench` (and `tox -e bench`) runs with no NAME: every issue's headline table.
# `core` contains the bridge and time-base measurements. `docking` (issue #6: the Fig. 8 run
# with the controller, `hil accept`, real-time SYNC with arm and controller) takes several
# minutes and runs by name only; every bench/NAME.py is found by _available().
HEADLINE = ("ik", "core", "fuzz", "drive_step", "arm")


def _run_all() -> int:
    failed = []
    for name in HEADLINE:
        print(f"\n===== python -m bench {name} =====", flush=True)
        if int(importlib.import_module(f"bench.{name}").main([]) or 0):
            failed.append(name)
    print(f"\nbenchmarks that missed a target: {', '.join(failed) or 'none'}")
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    names = _available()
    if not args:
        return _run_all()
    if args[0] in ("-h", "--help"):
        print("usage: python -m bench [NAME [ARGS]]   (NAME: " + ", ".join(names) + ")")
        print(f"with no NAME: {', '.join(HEADLINE)}")
        return 0
    name, rest = args[0], args[1:]
    if name not in names:
        print(f"no benchmark {name!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    result = importlib.import_module(f"bench.{name}").main(rest)
    return int(result or 0)


if __name__ == "__main__":
    raise SystemExit(main())
