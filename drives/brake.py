"""The holding brake of one joint: when it holds, how much it holds, and how it slips.

A space arm's joint (and the Elmo drive that runs it) holds with a spring-applied brake
whenever the power stage is off. Plain logic, no bus and no clock: the motion layer
(drives/motion.py) commands it and asks `update` on its sub-step grid; the servo
(drives/servo.py) applies the mechanical effect with :func:`coulomb_coast`.

Timing (Elmo's BP[1] / BP[2], here the EDS objects 0x2F10 / 0x2F11): a command to engage
makes the brake hold ``engage_us`` later, a command to release lets go ``release_us``
later. A newer command before the change is mechanically done cancels it (the brake
stays as it is: a brake still releasing goes on holding, one still engaging never held).

Mechanics (0x2F12): a Coulomb friction torque of at most ``holding_torque`` N·m at the
joint. The joint sticks while the other torques on it stay within that; above it the joint
slips against the full friction torque, which always dissipates energy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BrakeParameters", "HoldingBrake", "coulomb_coast"]


@dataclass(frozen=True)
class BrakeParameters:
    """Delays and holding torque of the brake (defaults: docs/devices.md "Holding brake").

    engage 40 ms / release 80 ms: typical of a spring-applied holding brake of this size
    (datasheets give 20–60 ms to engage, 40–120 ms to release); both whole multiples of
    the servo's 5 ms sub-step. Holding torque 4000 N·m at the joint: 1.5× the largest joint
    torque of a nominal docking (340 N at ≤ 7.9 m of lever ≈ 2.7 kN·m), and below the
    drive's 6.4 kN·m peak, so a powered joint can always move against it and an overload
    beyond it (a cable pulling on a stopped arm) still moves the joint, physically.
    """

    engage_us: int = 40_000
    release_us: int = 80_000
    holding_torque: float = 4000.0  # N·m at the joint

    def __post_init__(self) -> None:
        for name in ("engage_us", "release_us"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"brake {name}: expected an integer ≥ 0 (µs), got {value!r}")
        if not (math.isfinite(self.holding_torque) and self.holding_torque >= 0.0):
            raise ValueError(f"brake holding_torque: expected ≥ 0 N·m, got {self.holding_torque!r}")


class HoldingBrake:
    """Commanded and mechanical state of one brake (see the module docstring).

    A new brake holds (a drive comes up with its power stage off).
    """

    __slots__ = ("_target", "due_us", "holding", "params")

    def __init__(self, params: BrakeParameters | None = None) -> None:
        self.params = params or BrakeParameters()
        self.holding = True
        """Mechanically closed now: the joint is held (up to the holding torque)."""
        self._target = True
        self.due_us: int | None = None

    @property
    def commanded_engaged(self) -> bool:
        return self._target

    @property
    def changing(self) -> bool:
        """A commanded change has not happened mechanically yet."""
        return self.due_us is not None

    def engage(self, t_us: int) -> None:
        """Command the brake closed at ``t_us`` (power stage going off)."""
        self._command(True, t_us, self.params.engage_us)

    def release(self, t_us: int) -> None:
        """Command the brake open at ``t_us`` (power stage on)."""
        self._command(False, t_us, self.params.release_us)

    def _command(self, engaged: bool, t_us: int, delay_us: int) -> None:
        if self._target == engaged:
            return
        self._target = engaged
        if self.holding == engaged:
            self.due_us = None  # cancels a change not done yet
        elif delay_us == 0:
            self.due_us = None
            self.holding = engaged
        else:
            self.due_us = t_us + delay_us

    def update(self, t_us: int) -> bool:
        """The mechanical state at ``t_us``; True when it changed now."""
        at = self.due_us
        if at is None or t_us < at:
            return False
        self.due_us = None
        changed = self.holding != self._target
        self.holding = self._target
        return changed


def coulomb_coast(
    w: float, tau: float, friction: float, inv_j: float, g1: float, g2: float, e: float
) -> tuple[float, float]:
    """One sub-step of a coasting shaft held by a Coulomb brake: (Δθ, ω at the end).

    ``w`` speed, ``tau`` the held external torque, ``friction`` the holding torque (same
    shaft, same units), ``inv_j`` 1/J; ``e``, ``g1``, ``g2`` the viscous plant's step
    coefficients (ω' = −β·ω + u: ω₁ = e·ω + g1·u, Δθ = g1·ω + g2·u). Stick: at rest with
    |τ| ≤ friction nothing moves. Slip: the friction opposes the motion (or, from rest, the
    torque); a slip that would reverse within the step stops at rest instead (the friction
    cannot push), at the time t* = −ω/a of the frictional deceleration a, covering ω·t*/2.
    So the brake never adds energy and a held joint does not chatter.
    """
    if w == 0.0:
        if -friction <= tau <= friction:
            return 0.0, 0.0
        s = 1.0 if tau > 0.0 else -1.0
    else:
        s = 1.0 if w > 0.0 else -1.0
    a = (tau - s * friction) * inv_j
    w1 = w * e + a * g1
    if w1 * s > 0.0:
        return w * g1 + a * g2, w1
    if a == 0.0:
        return 0.0, 0.0
    t_stop = -w / a
    return 0.5 * w * t_stop, 0.0
