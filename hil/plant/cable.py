"""The capture cable and its reel: a tension-only spring whose free length is reeled in.

Kept apart from the docking environment because it is the one element with a time law of
its own (the reel), and because its rules — slack gives no force, taut gives k·stretch — are
the first thing the tests pin down. Plain scalar arithmetic, no numpy: the docking
integrator calls it on every sub-step.

Lengths in m, speeds in m/s, forces in N, time in integer µs of the bench clock.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CableReel", "CableState"]


@dataclass(frozen=True)
class CableState:
    """A snapshot for the record: free length, stretch and tension at one instant."""

    attached: bool
    free_length: float  # m, paid-out length the reel currently allows
    length: float  # m, geometric path length effector → reel
    stretch: float  # m, length − free length (negative: slack)
    tension: float  # N, ≥ 0
    reeling: bool  # the reel is pulling in right now


class CableReel:
    """Cable from the effector to a reel in the adapter, pulled in at a constant speed.

    The free length follows ``ℓ(t) = max(ℓ_min, ℓ₀ − v·(t − t_start))`` from the moment it
    is attached until the reel stops (end stop or :meth:`stop`). The tension is
    ``max(0, k·(d − ℓ) + c·(ḋ − ℓ̇))`` while ``d > ℓ`` and exactly 0 while slack: a cable
    cannot push. The reel law is evaluated in closed form, so it carries no integration
    error whatever the sub-step.
    """

    __slots__ = (
        "_attached",
        "_damping",
        "_l0",
        "_l_min",
        "_released",
        "_speed",
        "_start_us",
        "_stiffness",
        "_stop_us",
    )

    def __init__(self, stiffness: float, damping: float, speed: float, min_length: float):
        if stiffness <= 0.0 or damping < 0.0 or speed < 0.0 or min_length < 0.0:
            raise ValueError("cable: stiffness > 0, damping ≥ 0, speed ≥ 0, min length ≥ 0")
        self._stiffness = float(stiffness)
        self._damping = float(damping)
        self._speed = float(speed)
        self._l_min = float(min_length)
        self._attached = False
        self._released = False
        self._l0 = 0.0
        self._start_us = 0
        self._stop_us: int | None = None

    # ------------------------------------------------------------------ events
    def attach(self, t_us: int, initial_length: float, start_delay_us: int = 0) -> None:
        """Hook the cable on (capture) with free length ``initial_length``; reel from
        ``t_us + start_delay_us``."""
        if initial_length < 0.0:
            raise ValueError("cable: initial length must be ≥ 0")
        self._attached = True
        self._released = False
        self._l0 = float(initial_length)
        self._start_us = int(t_us) + int(start_delay_us)
        self._stop_us = None

    def stop(self, t_us: int) -> None:
        """Stop the reel at ``t_us`` (the free length is held from then on)."""
        if self._stop_us is None:
            self._stop_us = int(t_us)

    def release(self) -> None:
        """Let the cable go slack for good (the latch carries the load after seating)."""
        self._released = True

    def detach(self) -> None:
        """Unhook the cable (release of the adapter); no force until the next attach."""
        self._attached = False
        self._released = False
        self._stop_us = None

    # ------------------------------------------------------------------ queries
    @property
    def attached(self) -> bool:
        return self._attached

    @property
    def released(self) -> bool:
        return self._released

    @property
    def stiffness(self) -> float:
        return self._stiffness

    def free_length(self, t_us: int) -> tuple[float, float]:
        """(ℓ, ℓ̇) at ``t_us``: the reel law, closed form."""
        if not self._attached:
            return 0.0, 0.0
        t = t_us if self._stop_us is None or t_us < self._stop_us else self._stop_us
        if t <= self._start_us or self._speed == 0.0:
            return self._l0, 0.0
        length = self._l0 - self._speed * ((t - self._start_us) * 1e-6)
        if length <= self._l_min:
            return min(self._l_min, self._l0), 0.0
        moving = self._stop_us is None or t_us < self._stop_us
        return length, (-self._speed if moving else 0.0)

    def tension(self, length: float, length_rate: float, t_us: int) -> float:
        """Cable force in N for a geometric path length (m) and its rate (m/s)."""
        if not self._attached or self._released:
            return 0.0
        free, free_rate = self.free_length(t_us)
        stretch = length - free
        if stretch <= 0.0:
            return 0.0
        force = self._stiffness * stretch + self._damping * (length_rate - free_rate)
        return force if force > 0.0 else 0.0

    def state(self, length: float, length_rate: float, t_us: int) -> CableState:
        """Everything a recorder wants about the cable at ``t_us``."""
        free, rate = self.free_length(t_us)
        return CableState(
            attached=self._attached,
            free_length=free,
            length=length,
            stretch=length - free if self._attached else 0.0,
            tension=self.tension(length, length_rate, t_us),
            reeling=self._attached and rate != 0.0,
        )
