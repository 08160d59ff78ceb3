"""The exit codes the hil commands share: one meaning per code (docs/cli.md "Exit codes").

`hil run` / `hil accept` add their verdict codes (3 ERROR, 4 ABORTED) in
hil/commands/scenario_output.py; everything else names these.
"""

from __future__ import annotations

__all__ = ["EXIT_BUS", "EXIT_FAILED", "EXIT_OK", "EXIT_USAGE"]

EXIT_OK = 0
EXIT_FAILED = 1  # the command ran and failed (a device's code raised, a report not written)
EXIT_USAGE = 2  # bad command line or bad input file, found before any work
EXIT_BUS = 5  # a bus could not be opened or served, or was lost
