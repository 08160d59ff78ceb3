"""When a python-can bus counts as lost: its `recv` failing without a break for a while.

python-can's `recv` returns None on a time-out and raises when the interface cannot
deliver frames; some interfaces raise once for a hiccup and go on (a controller
overrun), others raise on every call from then on (python-can-remote once its bridge has
gone, SocketCAN once the interface is down). The emulation's readers (the frame hub's,
`hil monitor`'s) keep reading through hiccups and call a bus lost when the failures
last `BUS_LOSS_S` of wall clock with no successful `recv` in between: well inside the
2 s a command may take to notice (issue 14), well beyond a burst of hiccups.
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["BUS_LOSS_S", "BusLostError", "RecvFailures", "describe"]

BUS_LOSS_S = 0.5  # s of wall clock a failing recv must last to count as a lost bus


class BusLostError(Exception):
    """A reader's bus is lost (`RecvFailures.lost`); the message says how."""


def describe(exc: BaseException) -> str:
    """One line for an interface's exception: its class and its text."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class RecvFailures:
    """The current run of failed `recv` calls of one reader; `lost` once it lasts."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._since: float | None = None
        self.lost: str | None = None  # how, once lost (kept: the owner decides)

    def failed(self, exc: BaseException) -> str | None:
        """Record a failure; how the bus was lost once the failures have lasted."""
        now = self._clock()
        self._since = now if self._since is None else self._since
        if self.lost is None and now - self._since >= BUS_LOSS_S:
            self.lost = f"receive failing for {now - self._since:.1f} s: {describe(exc)}"
        return self.lost

    def ok(self) -> None:
        """A `recv` returned (a frame or a time-out): the run of failures is over."""
        self._since = None
