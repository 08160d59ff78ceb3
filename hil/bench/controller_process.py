"""The controller under test as a separate process: start, supervise, stop, keep its output.

Any program works: the bench passes the bus the python-can way (-i/-c/-b appended to the
argv when it contains the `{bus_args}` placeholder, and always CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE in the environment), so a controller that follows python-can's conventions
needs nothing bench-specific. stdout and stderr go to files in the run directory as they
come (nothing is lost when the bench or the controller dies); `stderr_tail` attaches the
end of it to a failed run's record.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

BUS_ARGS = "{bus_args}"
CONFIG_ARG = "{config}"
CYCLE_LOG_ARG = "{cycle_log}"
CYCLE_LOG_FILE = "controller.cycles.jsonl"  # in the run directory: what {cycle_log} becomes
STDERR_FILE = "controller.stderr.log"  # in the run directory
TERMINATE_GRACE_S = 5.0


def default_argv() -> list[str]:
    """This project's controller: `sra-controller run` via the same interpreter."""
    return [sys.executable, "-m", "controller.cli", "run", "--config", CONFIG_ARG,
            "--cycle-log", CYCLE_LOG_ARG, BUS_ARGS]


def expand_argv(
    argv: Sequence[str], bus: Mapping[str, str], values: Mapping[str, str]
) -> list[str]:
    """Replace the placeholders: `{bus_args}` → -i/-c/-b, `{config}` etc. → their values."""
    out: list[str] = []
    for arg in argv:
        if arg == BUS_ARGS:
            for flag, key in (("-i", "interface"), ("-c", "channel"), ("-b", "bitrate")):
                if bus.get(key):
                    out += [flag, str(bus[key])]
        else:
            for name, value in values.items():
                arg = arg.replace("{" + name + "}", value)
            out.append(arg)
    return out


class ControllerProcess:
    """One controller process of a run (module docstring)."""

    def __init__(self, argv: Sequence[str], bus: Mapping[str, str], directory: Path,
                 values: Mapping[str, str]) -> None:
        self.argv = expand_argv(argv, bus, values)
        self.directory = directory
        self.stdout_path = directory / "controller.stdout.log"
        self.stderr_path = directory / STDERR_FILE
        self.env = dict(os.environ)
        for key, variable in (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL"),
                              ("bitrate", "CAN_BITRATE")):
            if bus.get(key):
                self.env[variable] = str(bus[key])
        self.process: subprocess.Popen[bytes] | None = None
        self._files: list[IO[bytes]] = []

    def start(self) -> None:
        out = open(self.stdout_path, "wb")  # noqa: SIM115 (closed in wait/stop)
        err = open(self.stderr_path, "wb")  # noqa: SIM115
        self._files = [out, err]
        try:
            self.process = subprocess.Popen(self.argv, stdout=out, stderr=err, env=self.env,
                                            stdin=subprocess.DEVNULL)
        except OSError as exc:
            self._close_files()
            raise RuntimeError(f"cannot start the controller {self.argv[0]!r}: {exc}") from exc

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self, grace_s: float = TERMINATE_GRACE_S) -> int | None:
        """SIGTERM (the controller's clean safe stop), SIGKILL after `grace_s`."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(grace_s)
        self._close_files()
        return self.process.returncode

    def _close_files(self) -> None:
        for f in self._files:
            f.close()
        self._files = []

    def stderr_tail(self, lines: int = 40) -> str:
        try:
            text = self.stderr_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])
