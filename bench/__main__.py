"""``python -m bench NAME [ARGS]`` runs ``bench/NAME.py``'s ``main(ARGS)``; no NAME lists them."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def _available() -> list[str]:
    here = Path(__file__).parent
    return sorted(p.stem for p in here.glob("*.py") if not p.stem.startswith("_"))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    names = _available()
    if not args or args[0] in ("-h", "--help"):
        print("usage: python -m bench NAME [ARGS]   (NAME: " + ", ".join(names) + ")")
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in names:
        print(f"no benchmark {name!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    result = importlib.import_module(f"bench.{name}").main(rest)
    return int(result or 0)


if __name__ == "__main__":
    raise SystemExit(main())
