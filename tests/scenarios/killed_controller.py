"""A controller that is killed mid-run: sra-controller whose process SIGKILLs itself at a
given SYNC time. ``python killed_controller.py T run ARGS...``.

Test helper only (the harness never imports the controller; this runs as the controller's
own process). The kill happens inside the cycle loop, at the first cycle-log line with
``t >= T`` and before that line is written, so in lockstep it falls on the same cycle in
every run, as a crash or an OOM kill would, with no end line left in the log.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

from controller.cli import main
from controller.runtime import run


def _arm(kill_at: float) -> None:
    write = run.CycleLog.write

    def write_or_die(self: run.CycleLog, record: dict[str, Any]) -> None:
        if float(record.get("t", -1.0)) >= kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        write(self, record)

    run.CycleLog.write = write_or_die  # type: ignore[method-assign]


if __name__ == "__main__":
    _arm(float(sys.argv[1]))
    sys.exit(main(sys.argv[2:]))
