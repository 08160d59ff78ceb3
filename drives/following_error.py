"""Position supervision of CiA 402: following error (0x6065/0x6066) and software limits (0x607D).

Kept apart from the motion modes because every position mode shares it and because its
timing rule is what the fault tests pin down. Checked once per servo sub-step, so times
are resolved to one sub-step.
"""

from __future__ import annotations

__all__ = ["WINDOW_DISABLED", "FollowingErrorMonitor", "SoftwareLimits"]

WINDOW_DISABLED = 0xFFFFFFFF
"""0x6065 value that switches the following error monitor off (CiA 402)."""


class FollowingErrorMonitor:
    """|position demand − position actual| > 0x6065 for longer than 0x6066 → a fault.

    "Longer than" at sub-step resolution: the first sub-step seen outside the window at
    t₁ starts the clock; the fault fires at the first sub-step t with t − t₁ ≥ time-out.
    The error really left the window in (t₁ − dt, t₁], so the fault comes between the
    time-out and the time-out + one sub-step after that. It fires once per episode; the
    error must come back inside the window to arm it again.
    """

    __slots__ = ("error", "fault", "since", "timeout_ms", "window")

    def __init__(self, window: int = 40960, timeout_ms: int = 20) -> None:
        self.window = window
        """0x6065 following error window, counts (0xFFFFFFFF = off)."""
        self.timeout_ms = timeout_ms
        """0x6066 following error time-out, ms."""
        self.error = 0.0
        """0x60F4 following error actual value: demand − actual, counts."""
        self.fault = False
        """Outside the window for longer than the time-out (statusword bit 13, PP/CSP)."""
        self.since: int | None = None
        """Time of the first sub-step of this episode outside the window."""

    def reset(self) -> None:
        """Forget the episode (on enable, mode change, homing)."""
        self.since = None
        self.fault = False
        self.error = 0.0

    def update(self, t_us: int, demand: float, actual: float) -> bool:
        """Check one sub-step; True exactly once, at the sub-step the fault fires."""
        error = demand - actual
        self.error = error
        window = self.window
        if window >= WINDOW_DISABLED or -window <= error <= window:
            self.since = None
            self.fault = False
            return False
        if self.since is None:
            self.since = t_us
        if not self.fault and t_us - self.since >= self.timeout_ms * 1000:
            self.fault = True
            return True
        return False


class SoftwareLimits:
    """0x607D software position limits, in user counts (relative to the homed zero).

    Choices (CiA 402 leaves them to the device):

    * A position demand outside [min, max] is clamped to the limit and statusword bit 11
      (internal limit active) is set while it is clamped; a PP target is clamped when it
      is accepted, so the profile brakes onto the limit.
    * The actual position beyond a limit by more than ``margin`` (the following error
      window, since the demand itself never passes the limit) is a fault event,
      "position_limit" → EMCY 0x8680. That catches velocity/torque modes and a joint
      pushed by its load.
    * min ≥ max disables both (0x607D = 0, 0 is the usual "off").
    * Homing ignores the limits (they are relative to a zero not yet found).
    """

    __slots__ = ("maximum", "minimum", "outside")

    def __init__(self, minimum: int = -900_000_000, maximum: int = 900_000_000) -> None:
        self.minimum = minimum
        """0x607D:1 min position limit, counts."""
        self.maximum = maximum
        """0x607D:2 max position limit, counts."""
        self.outside = False
        """The actual position was beyond a limit (+ margin) at the last check."""

    @property
    def enabled(self) -> bool:
        return self.minimum < self.maximum

    def clamp(self, position: float) -> tuple[float, bool]:
        """(position limited to the range, whether it was limited)."""
        if self.minimum >= self.maximum:
            return position, False
        if position > self.maximum:
            return float(self.maximum), True
        if position < self.minimum:
            return float(self.minimum), True
        return position, False

    def reset(self) -> None:
        self.outside = False

    def check_actual(self, actual: float, margin: float) -> bool:
        """True once when the actual position leaves [min − margin, max + margin]."""
        if self.minimum >= self.maximum:
            self.outside = False
            return False
        outside = actual > self.maximum + margin or actual < self.minimum - margin
        fired = outside and not self.outside
        self.outside = outside
        return fired
