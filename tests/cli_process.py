"""A command line (`hil …`, `sra-controller …`) as a subprocess a test can wait on and kill.

Shared by the tests of what a command does when its bus goes away and of the exit-code
table (tests/test_exit_codes.py, tests/controller/test_run_bus_loss.py). Its stdout and
stderr are read by threads, so a chatty command never blocks on a full pipe, and every
wait is for a condition with a deadline (never a sleep): a busy machine makes a test
slower, not wrong. `close()` leaves no process behind.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["HIL", "SRA_CONTROLLER", "Cli", "dead_url", "wait_until"]

HIL = (sys.executable, "-m", "hil.cli")
SRA_CONTROLLER = (sys.executable, "-m", "controller.cli")
START_S = 30.0  # wall clock for a command to print its first lines on a busy machine


def wait_until(condition: Callable[[], object], timeout: float, what: str) -> object:
    """Poll `condition` until it is truthy (returned) or `timeout` s (AssertionError)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"not within {timeout:g} s: {what}")
        time.sleep(0.02)


def dead_url() -> str:
    """A bridge URL with nobody listening: a port bound, then released."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"ws://127.0.0.1:{port}/"


class _Reader:
    def __init__(self, stream: object) -> None:
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines)

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)


class Cli:
    """`argv` running; `stdin` kept open (a prompt that must not see end of input)."""

    def __init__(self, argv: Sequence[str], *, cwd: Path | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, cwd=cwd, env={**os.environ, **(env or {})},
        )
        self._out = _Reader(self.proc.stdout)
        self._err = _Reader(self.proc.stderr)

    @property
    def stdout(self) -> str:
        return self._out.text()

    @property
    def stderr(self) -> str:
        return self._err.text()

    def wait_for(self, pattern: str, timeout: float = START_S, *, stream: str = "stdout"
                 ) -> re.Match[str]:
        """The first match of `pattern` in stdout (or stderr) within `timeout` s."""
        text = (lambda: self.stdout) if stream == "stdout" else (lambda: self.stderr)

        def found() -> re.Match[str] | None:
            if self.proc.poll() is not None:
                time.sleep(0.05)  # the readers may still hold the last lines
                match = re.search(pattern, text())
                if match is None:
                    raise AssertionError(f"{self.argv[2:4]} exited {self.proc.returncode} "
                                         f"before {pattern!r}:\n{self.stdout}\n{self.stderr}")
                return match
            return re.search(pattern, text())

        return wait_until(found, timeout, f"{pattern!r} from {self.argv}")  # type: ignore[return-value]

    def kill(self) -> None:
        """SIGKILL: the process gets no chance to close anything."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)

    def signal(self, signum: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)

    def wait(self, timeout: float) -> int:
        """The exit code within `timeout` s (AssertionError naming the command if not)."""
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.argv} still running after {timeout:g} s:\n"
                                 f"{self.stdout}\n{self.stderr}") from None
        self._out.join(5.0)
        self._err.join(5.0)
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self._out.join(5.0)  # EOF once the process is gone: then the pipes can close
        self._err.join(5.0)
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()

    def __enter__(self) -> Cli:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
