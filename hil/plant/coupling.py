"""Free joints and the docking contact stepped together, so the plant stays passive.

Why: the bench steps the world once per SYNC (50 ms) and each drive then integrates its
joint with the load torque held until the next SYNC. A joint held by its powered position
loop does not care (the loop is ~100× stiffer than any contact), but a joint whose power
stage is off — coasting, or slipping on its brake — facing a stiff seat has a joint-space
frequency ω of tens of rad/s (ω² ≈ k·r²/J: k = 100 N/mm, r ≈ 7 m, J ≈ 1e4 kg·m² gives
ω ≈ 20–50 rad/s): with ω·h ≈ 1–2 at h = 50 ms the zero-order hold pumps energy into the
arm (the record showed ±8 kN and a lift-off after a trip).

What: while any joint is free and the effector is in contact, `DockingWorld` steps the
free joints and the environment together over the SYNC interval at a sub-step ``h`` with
ω̂·h ≤ 0.1 (``ACCURACY_OMEGA_H``, as for the adapter), the joint torques τ = Jᵀ·w
re-evaluated at every sub-step, and hands the free joints' state back to their drives.
Each free joint moves by semi-implicit (symplectic) Euler: the kick with the torque at the
sub-step's start, the brake's Coulomb friction and the viscous loss taken implicitly
(a joint the friction can hold stops exactly at rest, no chatter; friction and viscosity
only take energy out), then the drift with the new speed. Joints held by their drives move
as their drives moved them (linearly over the interval).

ω̂ bounds the highest frequency of the free joints on the contact springs from above:
ω² ≤ tr(M⁻¹K) = Σ_free K_ii/J_i, K = Jᵀ·K_c·J, K_ii ≤ k_f·r_i² + k_m with r_i the distance
of the contact point from joint i, k_f the stiffest force spring (cable + seat along the
axis, or the lateral one) and k_m the stiffest moment spring (tilt, roll). The damping is
bounded the same way and kept at γ̂·h ≤ 0.2. A plant whose free arm would need a sub-step
below the ladder's 10 µs is refused (`check_coupling_limit`), naming the stiffest key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from .docking import ACCURACY_OMEGA_H, SUBSTEP_LADDER_US, DockingParameters

__all__ = [
    "DAMPING_GAMMA_H",
    "FreeJoint",
    "JointDynamics",
    "check_coupling_limit",
    "coupled_substep_us",
    "joint_bounds",
    "kick",
    "max_seat_stiffness",
]

#: The sub-step keeps γ̂·h ≤ this (γ̂ = Σ C_ii/J_i, the explicit contact dampers).
DAMPING_GAMMA_H = 0.2


@dataclass(frozen=True, slots=True)
class JointDynamics:
    """How a joint moves when no powered loop holds it (all at the joint, SI)."""

    free: bool  # power stage off (coasting or on the brake), not blocked
    inertia: float  # kg·m², motor rotor reflected + load
    viscous: float  # N·m·s/rad
    friction: float  # N·m, the brake's holding torque once it holds (0: none)
    friction_from_us: int | None = None  # the brake holds from then on (None: already)


@runtime_checkable
class FreeJoint(Protocol):
    """A joint the world can carry while it is free (an ``ElmoDrive``, a test stand-in)."""

    @property
    def joint_angle(self) -> float: ...

    @property
    def joint_velocity(self) -> float: ...

    @property
    def joint_free(self) -> bool: ...

    def joint_dynamics(self) -> tuple[bool, float, float, float, int | None]:
        """The `JointDynamics` fields, in order (a device package need not import this)."""

    def carry_joint(self, angle: float, velocity: float) -> None: ...


def joint_bounds(params: DockingParameters) -> tuple[float, float, float, float]:
    """(k_f, k_m, c_f, c_m): the stiffest force and moment springs and dampers of the
    contact that can act together on the effector (module docstring)."""
    k_f = max(params.cable_stiffness + params.seat_stiffness, params.lateral_stiffness)
    k_m = max(params.tilt_stiffness, params.roll_stiffness)
    c_f = max(params.cable_damping + params.seat_damping, params.lateral_damping)
    c_m = max(params.tilt_damping, params.roll_damping)
    return k_f, k_m, c_f, c_m


def coupled_substep_us(
    params: DockingParameters, levers: Sequence[float], dynamics: Sequence[JointDynamics]
) -> int | None:
    """The longest ladder sub-step with ω̂·h ≤ 0.1 and γ̂·h ≤ 0.2 for these free joints
    (``levers`` r_i in m, one per joint in ``dynamics``); None if none is long enough."""
    k_f, k_m, c_f, c_m = joint_bounds(params)
    omega2 = sum((k_f * r * r + k_m) / d.inertia for r, d in zip(levers, dynamics, strict=True))
    gamma = sum((c_f * r * r + c_m) / d.inertia for r, d in zip(levers, dynamics, strict=True))
    limit = math.inf
    if omega2 > 0.0:
        limit = ACCURACY_OMEGA_H / math.sqrt(omega2)
    if gamma > 0.0:
        limit = min(limit, DAMPING_GAMMA_H / gamma)
    for h_us in SUBSTEP_LADDER_US:
        if h_us * 1e-6 <= limit:
            return h_us
    return None


def check_coupling_limit(
    params: DockingParameters, reaches: Sequence[float], inertias: Sequence[float],
    where: str = "docking",
) -> None:
    """Refuse contact springs the free arm could not be stepped with (every joint free, each
    contact at its joint's full reach): ValueError naming the stiffest key."""
    dynamics = [JointDynamics(True, j, 0.0, 0.0) for j in inertias]
    if coupled_substep_us(params, reaches, dynamics) is not None:
        return
    candidates = {
        "seat_stiffness": params.seat_stiffness, "cable_stiffness": params.cable_stiffness,
        "lateral_stiffness": params.lateral_stiffness, "seat_damping": params.seat_damping,
        "lateral_damping": params.lateral_damping,
    }
    key = max(candidates, key=lambda name: candidates[name])
    raise ValueError(
        f"{where}.{key}: {candidates[key]:g} is beyond what the arm coupling accepts "
        f"(a free arm on these springs would need a sub-step below "
        f"{SUBSTEP_LADDER_US[-1]} µs; docs/plant.md \"Passivity\")"
    )


def max_seat_stiffness(
    params: DockingParameters, reaches: Sequence[float], inertias: Sequence[float]
) -> float:
    """The stiffest seat (N/m) `check_coupling_limit` accepts with the other springs of
    ``params``, every joint free at its full reach (for tests and docs/plant.md)."""
    _k_f, k_m, _c_f, _c_m = joint_bounds(params)
    omega = ACCURACY_OMEGA_H / (SUBSTEP_LADDER_US[-1] * 1e-6)
    lever2 = sum(r * r / j for r, j in zip(reaches, inertias, strict=True))
    k_f = (omega * omega - sum(k_m / j for j in inertias)) / lever2
    return k_f - params.cable_stiffness


def kick(v: float, tau: float, h: float, d: JointDynamics, friction_on: bool) -> float:
    """The new speed of a free joint after a sub-step ``h`` under torque ``tau``: explicit
    in the contact torque, implicit in the brake's Coulomb friction and the viscous loss."""
    j = d.inertia
    vf = v + h * tau / j
    if friction_on and d.friction > 0.0:
        dv = h * d.friction / j
        if -dv <= vf <= dv:
            return 0.0
        vf = vf - dv if vf > 0.0 else vf + dv
    return vf / (1.0 + h * d.viscous / j)
