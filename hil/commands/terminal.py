"""What the long-running commands (device, monitor, bench) share about their terminal."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any, TextIO


def is_tty(out: TextIO) -> bool:
    """Whether `out` is a terminal (a redrawn screen) rather than a pipe or a file."""
    isatty = getattr(out, "isatty", None)
    try:
        return bool(isatty()) if isatty is not None else False
    except (OSError, ValueError):
        return False


def handle_sigterm(stop: threading.Event) -> Callable[[], Any] | None:
    """SIGTERM sets `stop` (main thread only); returns the function that undoes it."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()  # only a flag: the handler may interrupt the main thread anywhere

    previous = signal.signal(signal.SIGTERM, on_signal)
    return lambda: signal.signal(signal.SIGTERM, previous)
