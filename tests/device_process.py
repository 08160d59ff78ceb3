"""`hil device` under test, two ways, and a frame recorder for the master's side.

Shared by tests/canopen/test_cross_process.py (the generic CiA 301 node) and
tests/drives/test_devices_cross_process.py (the Elmo drive, the F/T sensor, the Maestro).
Importable from every test directory: tests/ is on sys.path through tests/conftest.py.

* :class:`ThreadDevice` runs the command's ``run()`` in a thread on a fresh python-can
  virtual channel;
* :class:`ProcessDevice` starts ``python -m hil.cli device ...`` as a subprocess on a
  :class:`~hil.canopen.bridge.LoopbackBridge` of its own (python-can-remote), the way a
  controller process meets an emulated device on hosts without SocketCAN.

Both take the command's arguments without the bus flags (``["device", "elmo",
"--node-id", "11"]``), add their own bus, and expose ``bus_kwargs`` for the master's
``can.Bus``/``canopen.Network.connect``. ``close()`` leaves no thread, process or port.
"""

from __future__ import annotations

import io
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from typing import Any

import can

from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import unique_virtual_channel
from hil.cli import build_parser
from hil.commands import device as device_command

__all__ = [
    "START_TIMEOUT_S",
    "Device",
    "ProcessDevice",
    "Recorder",
    "ThreadDevice",
    "wait_banner",
]

START_TIMEOUT_S = 20.0


class _Lines(io.TextIOBase):
    """A text stream collecting whole lines (the in-process device's stdout)."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._part = ""
        self._lock = threading.Lock()

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        with self._lock:
            *done, self._part = (self._part + text).split("\n")
            self.lines.extend(done)
        return len(text)


class ThreadDevice:
    """`device.run(args)` in a thread, on a fresh virtual channel."""

    def __init__(self, args: Sequence[str]) -> None:
        self.channel = unique_virtual_channel("xproc")
        self.bus_kwargs: dict[str, Any] = {"interface": "virtual", "channel": self.channel}
        self._argv = [*args, "-i", "virtual", "-c", self.channel]
        self.stop_event = threading.Event()
        self.out = _Lines()
        self.rc: int | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        args = build_parser().parse_args(self._argv)

        def body() -> None:
            self.rc = device_command.run(args, stop=self.stop_event, out=self.out)

        self._thread = threading.Thread(target=body, name="hil-device-under-test")
        self._thread.start()

    @property
    def lines(self) -> list[str]:
        return list(self.out.lines)

    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, how: str = "stop") -> int | None:
        """Set the stop event (the thread's Ctrl-C, whatever ``how`` says); its exit code."""
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(10)
            assert not self._thread.is_alive(), "device thread did not stop"
        return self.rc

    def diagnostics(self) -> str:
        return "device output:\n" + "\n".join(self.lines)

    def close(self) -> None:
        self.stop()


class ProcessDevice:
    """`python -m hil.cli device ...` in a subprocess, on a LoopbackBridge of its own."""

    def __init__(self, args: Sequence[str]) -> None:
        self.bridge = LoopbackBridge().start()
        self.bus_kwargs = {"interface": "remote", "channel": self.bridge.url}
        self._argv = [*args, "-i", "remote", "-c", self.bridge.url]
        # Closed in close(); a file, not a pipe, so a chatty device can never block on it.
        self._stderr = tempfile.TemporaryFile(mode="w+", encoding="utf-8")  # noqa: SIM115
        self._lines: list[str] = []
        self.proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", *self._argv],
            stdout=subprocess.PIPE, stderr=self._stderr, text=True,
        )
        self._reader = threading.Thread(target=self._read, name="hil-device-stdout")
        self._reader.start()

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:  # ends at EOF, i.e. when the process has exited
            self._lines.append(line.rstrip("\n"))

    @property
    def lines(self) -> list[str]:
        return list(self._lines)

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, how: str = "SIGTERM") -> int | None:
        """Send SIGTERM or SIGINT, wait; kill only if it does not end (then fail)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise AssertionError(f"hil device ignored {how}; killed") from None
        if self._reader is not None:
            self._reader.join(5)
        return self.proc.returncode

    def diagnostics(self) -> str:
        self._stderr.seek(0)
        rc = None if self.proc is None else self.proc.poll()
        return (f"hil device (exit {rc}) stdout:\n" + "\n".join(self.lines)
                + "\nstderr:\n" + self._stderr.read())

    def close(self) -> None:
        try:
            self.stop()
        finally:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.bridge.stop()
            self._stderr.close()


Device = ThreadDevice | ProcessDevice


def wait_banner(device: Device, timeout_s: float = START_TIMEOUT_S) -> str:
    """The device's banner line (it is printed once the node has booted)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        banner = [ln for ln in device.lines if ln.startswith("hil device:")]
        if banner:
            return banner[0]
        if not device.running():
            break
        time.sleep(0.02)
    raise AssertionError("hil device did not start\n" + device.diagnostics())


class Recorder(can.Listener):
    """Every frame the master receives, in order."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)

    def __len__(self) -> int:
        return len(self.frames)

    def on(self, cob_id: int, since: int = 0) -> list[can.Message]:
        with self._lock:
            return [m for m in self.frames[since:] if m.arbitration_id == cob_id]
