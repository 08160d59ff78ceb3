"""The coupled arm–joint–contact–cable–seat system is passive (issue 13, part 2).

The world (hil/plant/world.py) with the real arm plant and docking environment and
stand-ins of the drives' joints: a held joint ("enabled": its powered loop keeps it where
it is), a coasting joint (power stage off, no brake) and a braked one (Coulomb friction up
to its holding torque), each with the drive's inertia and viscous loss. No input power: the
reel is stopped at the capture and the held joints do not move. Then the total energy —
the free joints' kinetic energy plus the environment's (cable, seat, compliance springs,
adapter) — must never grow beyond the numerical tolerance derived here:

The free joints move by symplectic Euler at a sub-step with ω·h ≤ ω̂·h ≤ 0.1
(hil/plant/coupling.py). On linear springs symplectic Euler conserves the modified energy
H̃ = H − (h/2)·vᵀK q exactly, and |(h/2)·vᵀK q| ≤ (ω·h/2)·H (Cauchy–Schwarz in modal
coordinates: k|x v| ≤ ω·(½k x² + ½m v²)). So H(t) ≤ H̃/(1 − ε) = H(0)·(1 + ε)/(1 − ε) with
ε = ω·h/2 ≤ 0.05. The adapter mass is stepped by velocity Verlet at ω_a·h_a ≤ 0.1 with the
same bound; the two hold together, so the total is within ((1 + ε)/(1 − ε))² − 1 = 22.2 %
of the initial energy. Friction, viscosity, the dampers and an inelastic adapter landing
only take energy out. Without the coupling (the load torque held over the whole step, as
before issue 13) the energy grows by orders of magnitude within a few steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from plant_rig import sra7_table

from hil.plant.arm import ArmPlant
from hil.plant.coupling import check_coupling_limit, max_seat_stiffness
from hil.plant.docking import DockingEnvironment, adapter_below_tool
from hil.plant.reference import load_reference_run
from hil.plant.world import DockingWorld

EPSILON = 0.05  # ω·h/2 at the coupling's ω·h ≤ 0.1
TOLERANCE = ((1.0 + EPSILON) / (1.0 - EPSILON)) ** 2 - 1.0
INERTIA = 5000.0 + 2.0e-5 * 16000.0**2  # the drive's joint inertia (drives/servo.py defaults)
VISCOUS = 1.0e-5 * 16000.0**2  # its viscous loss at the joint
HOLDING = 4000.0  # the brake's default holding torque (0x2F12)
STATES = ("enabled", "coasting", "braked")

_REF = load_reference_run("fig8_bench")
_TABLE = sra7_table()


class StandInJoint:
    """A drive's joint as the world sees it: held by its loop, or free (coasting/braked)."""

    def __init__(self, angle: float, state: str, velocity: float, friction: float,
                 viscous: float = VISCOUS) -> None:
        self.joint_angle = angle
        self.viscous = viscous
        self.joint_velocity = velocity if state != "enabled" else 0.0
        self.state = state
        self.friction = friction if state == "braked" else 0.0

    @property
    def joint_free(self) -> bool:
        return self.state != "enabled"

    def joint_dynamics(self) -> tuple[bool, float, float, float, int | None]:
        return (self.joint_free, INERTIA, self.viscous, self.friction, None)

    def carry_joint(self, angle: float, velocity: float) -> None:
        assert self.joint_free, "a held joint is its drive's"
        self.joint_angle, self.joint_velocity = angle, velocity

    def set_load_torque(self, joint_Nm: float) -> None:
        pass  # the stand-in's free motion is all the world's


def _seat_limit() -> float:
    arm = ArmPlant.from_table(_TABLE, lambda: [0.0] * 7)
    return max_seat_stiffness(_REF.docking, arm.chain.reaches(_REF.docking.effector_length),
                              [INERTIA] * 7)


SEAT_LIMIT = _seat_limit()


def _world(seat: float, states: list[str], speeds: list[float], friction: float,
           height: float, preload: float, dq: list[float], viscous: float = VISCOUS,
           **overrides: object) -> tuple[DockingWorld, list[StandInJoint]]:
    q = [a + d for a, d in zip(_REF.start_joint_angles, dq, strict=True)]
    joints = [StandInJoint(a, s, v, friction, viscous)
              for a, s, v in zip(q, states, speeds, strict=True)]
    arm = ArmPlant.from_table(_TABLE, joints)
    base = adapter_below_tool(_REF.docking, arm.update().tool_pose, height)
    path = base.reel_depth + height
    params = type(base)(**{**base.__dict__, "seat_stiffness": seat,
                           "cable_initial_length": max(0.0, path - preload), **overrides})
    return DockingWorld(arm, DockingEnvironment(params)), joints


def _energy(world: DockingWorld, joints: list[StandInJoint]) -> float:
    kinetic = sum(0.5 * INERTIA * j.joint_velocity**2 for j in joints if j.joint_free)
    return kinetic + world.environment.energy().total


def _run(world: DockingWorld, joints: list[StandInJoint], interval_us: int,
         steps: int) -> list[float]:
    world.step(0)
    assert world.environment.captured
    world.environment.stop_reel(0)  # no input: the cable's free length is held
    energies = [_energy(world, joints)]
    for k in range(1, steps + 1):
        world.step(k * interval_us)
        energies.append(_energy(world, joints))
    return energies


@given(
    seat=st.floats(1.0e3, SEAT_LIMIT),
    states=st.lists(st.sampled_from(STATES), min_size=7, max_size=7).filter(
        lambda s: any(x != "enabled" for x in s)),
    speeds=st.lists(st.floats(-0.01, 0.01), min_size=7, max_size=7),
    dq=st.lists(st.floats(-0.002, 0.002), min_size=7, max_size=7),
    friction=st.floats(0.0, HOLDING),
    height=st.floats(0.0, 0.005),
    preload=st.floats(0.0, 0.03),
    interval_us=st.sampled_from([1_000, 5_000, 50_000]),
)
def test_with_no_input_the_total_energy_never_grows(
    seat: float, states: list[str], speeds: list[float], dq: list[float], friction: float,
    height: float, preload: float, interval_us: int,
) -> None:
    world, joints = _world(seat, states, speeds, friction, height, preload, dq)
    # An example's cost stays ~200 coupled sub-steps (h ≈ 0.1/ω, ω² ≈ k·Σr²/J, Σr² ≈ 140 m²
    # here): stiff seats get shorter world steps, soft ones more of them.
    h_us = 0.1 / math.sqrt((seat + _REF.docking.cable_stiffness) * 140.0 / INERTIA) * 1e6
    interval_us = max(10, min(interval_us, int(100 * h_us)))
    steps = max(2, min(10, int(200 * h_us / interval_us)))
    energies = _run(world, joints, interval_us, steps)
    e0 = energies[0]
    assert max(energies) <= e0 * (1.0 + TOLERANCE) + 1e-9, (energies, TOLERANCE)


def test_a_coasting_arm_on_a_stiff_latched_seat_keeps_its_energy() -> None:
    """The issue's case in miniature: every joint coasting into a 100 N/mm seat, 50 ms
    steps for 2 s. Held over the step (the old coupling) the energy grew ~100× in 0.75 s;
    coupled it stays within the tolerance and the adapter stays on the floor."""
    world, joints = _world(1.0e5, ["coasting"] * 7, [0.0, 0.0, -0.004, 0.004, 0.0, 0.0, 0.0],
                           0.0, 0.0, 0.02, [0.0] * 7)
    energies = _run(world, joints, 50_000, 40)
    assert energies[0] > 1.0
    assert max(energies) <= energies[0] * (1.0 + TOLERANCE)
    assert not world.environment.adapter_airborne and world.coupled_steps == 40


@pytest.mark.parametrize("seat", [1.0e4, 1.0e5, 1.0e7, 1.0e9])
def test_with_nothing_to_dissipate_the_energy_is_kept_both_ways(seat: float) -> None:
    """No dampers, no viscous loss, the cable kept on after the latch: a conservative
    system. The coupling must neither pump nor lose energy: the same shadow-energy argument
    gives H(0)·((1 − ε)/(1 + ε))² ≤ H(t) ≤ H(0)·((1 + ε)/(1 − ε))² (the drift measured is
    under 1 %). Stiff seats get short world steps so that an example stays cheap."""
    world, joints = _world(seat, ["coasting"] * 7, [0.0, 0.0, -0.004, 0.004, 0.0, 0.0, 0.0],
                           0.0, 0.0, 0.02, [0.0] * 7, viscous=0.0, lateral_damping=0.0,
                           tilt_damping=0.0, roll_damping=0.0, release_cable_on_latch=False)
    interval_us, steps = (50_000, 40) if seat < 1.0e6 else (1_000, 20)
    energies = _run(world, joints, interval_us, steps)
    low = ((1.0 - EPSILON) / (1.0 + EPSILON)) ** 2
    assert world.environment.latched  # the arm went into the seat and rang on it
    assert energies[0] * low <= min(energies)
    assert max(energies) <= energies[0] * (1.0 + TOLERANCE)


def test_all_joints_held_is_the_plain_coupling() -> None:
    """The nominal path (every drive enabled) is unchanged: one evaluation per step."""
    world, _joints = _world(1.0e4, ["enabled"] * 7, [0.0] * 7, 0.0, 0.1, 0.0, [0.0] * 7)
    world.step(0)
    world.step(50_000)
    assert world.coupled_steps == 0


def test_springs_the_coupling_cannot_step_are_refused_by_name() -> None:
    arm = ArmPlant.from_table(_TABLE, lambda: [0.0] * 7)
    reaches = arm.chain.reaches(_REF.docking.effector_length)
    params = type(_REF.docking)(**{**_REF.docking.__dict__, "seat_stiffness": 2 * SEAT_LIMIT})
    with pytest.raises(ValueError, match=r"docking\.seat_stiffness"):
        check_coupling_limit(params, reaches, [INERTIA] * 7)
    ok = type(_REF.docking)(**{**_REF.docking.__dict__, "seat_stiffness": 0.99 * SEAT_LIMIT})
    check_coupling_limit(ok, reaches, [INERTIA] * 7)
    assert np.isfinite(SEAT_LIMIT) and SEAT_LIMIT > 1.0e9  # 3.4 kN/mm with the sra7 arm
