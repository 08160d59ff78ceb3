"""Write the built-in scenarios' figures from an accept run into a document's table block.

    hil accept -o /tmp/accept
    python scripts/scenario_table.py /tmp/accept/summary.json docs/harness.md

Exit 2 with one line when the summary or the document's block is missing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hil.scenario.scenario_table import markdown_table, replace_block


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: scenario_table.py SUMMARY_JSON DOCUMENT", file=sys.stderr)
        return 2
    summary_path, doc_path = Path(argv[0]), Path(argv[1])
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        text = doc_path.read_text(encoding="utf-8")
        doc_path.write_text(replace_block(text, markdown_table(summary)), encoding="utf-8")
    except (OSError, ValueError) as exc:
        print(f"scenario_table.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"{doc_path}: table of {len(summary.get('runs', []))} runs written")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
