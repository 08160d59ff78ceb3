"""One SYNC of the physical world: drives' angles → pose → docking → loads and sensor.

The bench calls :meth:`DockingWorld.step` once per SYNC, after the drives have advanced to
the SYNC time and before the F/T sensor samples (so the sensor's TPDO of that SYNC carries
this step's wrench). Everything is duck-typed, so a test can stand in for any device.

With every joint held by its powered loop (the nominal run) one step is one evaluation:
the drives integrate their joints under the load torque held until the next SYNC. While a
joint is free (power stage off: coasting, or on its brake) and the effector is in contact,
the free joints and the environment are stepped together over the interval instead
(hil/plant/coupling.py): that is what keeps the plant passive at any stiffness it accepts.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .arm import ArmPlant, joint_torques
from .coupling import (
    FreeJoint,
    JointDynamics,
    check_coupling_limit,
    coupled_substep_us,
    kick,
)
from .docking import DockingEnvironment, DockingSample

__all__ = ["DockingWorld", "WrenchSink"]


class WrenchSink(Protocol):
    """Where the sensor wrench goes (``FtSensorNode``): N and N·m in the sensor frame."""

    def set_true_wrench(
        self, fx: float, fy: float, fz: float, tx: float, ty: float, tz: float
    ) -> None: ...


class DockingWorld:
    """The arm plant and the docking environment, wired to the load and sensor outputs.

    Raises ValueError (naming the key) for contact springs the free arm could not be
    stepped with (`check_coupling_limit`), when the joints report their dynamics.
    """

    def __init__(
        self,
        arm: ArmPlant,
        environment: DockingEnvironment,
        sensor: WrenchSink | None = None,
    ) -> None:
        self.arm = arm
        self.environment = environment
        self.sensor = sensor
        devices = arm.devices
        self._carriers: tuple[FreeJoint, ...] = tuple(
            d for d in devices if isinstance(d, FreeJoint))
        if devices and len(self._carriers) != len(devices):
            self._carriers = ()  # some joint cannot be carried: the plain coupling only
        if self._carriers:
            inertias = [JointDynamics(*d.joint_dynamics()).inertia for d in self._carriers]
            check_coupling_limit(environment.params, arm.chain.reaches(
                environment.params.effector_length), inertias)
        self._prev_us: int | None = None
        self._prev_q: list[float] = []
        self._prev_v: list[float] = []
        self._prev_free: tuple[bool, ...] = ()
        self.coupled_steps = 0
        """How many steps were taken with the free joints coupled (for tests and reports)."""

    def step(self, now_us: int) -> DockingSample:
        """Read the joints, step the environment to ``now_us``, load the joints, feed the
        sensor; returns the environment's sample (the truth the recorder keeps)."""
        carriers = self._carriers
        free: tuple[bool, ...] = ()
        if carriers:
            free = tuple(d.joint_free for d in carriers)
        env = self.environment
        if (any(free) and self._prev_us is not None and now_us > self._prev_us
                and (env.captured or env.adapter_airborne)):
            sample = self._coupled_step(now_us, free)
        else:
            sample = self._plain_step(now_us)
        if self.sensor is not None:
            self.sensor.set_true_wrench(*sample.wrench_sensor)
        if carriers:
            self._prev_us = now_us
            self._prev_q = self.arm.state.q.tolist()
            self._prev_v = [d.joint_velocity for d in carriers]
            self._prev_free = free
        return sample

    def _plain_step(self, now_us: int) -> DockingSample:
        """One evaluation: the environment at the joints' pose, its wrench back as the
        load held until the next step."""
        state = self.arm.update()
        sample = self.environment.step(now_us, state.tool_pose)
        self.arm.apply_wrench(sample.force_base, sample.moment_base, sample.contact_point)
        return sample

    def _coupled_step(self, now_us: int, free_now: tuple[bool, ...]) -> DockingSample:
        """The interval since the last step with the free joints and the environment
        stepped together (hil/plant/coupling.py); the free joints' state goes back to
        their drives, the held ones moved as their drives moved them."""
        env, arm = self.environment, self.arm
        carriers = self._carriers
        t0 = self._prev_us
        assert t0 is not None
        # free now and at the interval's start: carried; a joint that changed is its drive's
        moving = [i for i, (a, b) in enumerate(zip(free_now, self._prev_free, strict=False))
                  if a and b]
        if not moving:
            return self._plain_step(now_us)
        q_end = np.array([d.joint_angle for d in carriers])
        q0 = np.array(self._prev_q)
        dyn = [JointDynamics(*carriers[i].joint_dynamics()) for i in moving]
        frames = arm.chain.frames_array(q0)
        point = env.last.contact_point if env.last is not None else frames[-1, :3, 3]
        levers = [math.dist(point, frames[i, :3, 3]) for i in moving]
        h_us = coupled_substep_us(env.params, levers, dyn) or 10
        dt_us = now_us - t0
        count = -(-dt_us // h_us)
        tau_all = arm.torques
        tau = [float(tau_all[i]) for i in moving]
        v = [self._prev_v[i] for i in moving]
        q = q0.copy()
        held = sorted(set(range(len(carriers))) - set(moving))
        done = 0
        sample = env.last
        for k in range(1, count + 1):
            step_us = (dt_us * k) // count - done
            t_start = t0 + done
            done += step_us
            h = step_us * 1e-6
            for m, (i, d) in enumerate(zip(moving, dyn, strict=True)):
                on = d.friction_from_us is None or t_start >= d.friction_from_us
                v[m] = kick(v[m], tau[m], h, d, on)
                q[i] += h * v[m]
            frac = done / dt_us
            for i in held:
                q[i] = q0[i] + (q_end[i] - q0[i]) * frac
            frames = arm.chain.frames_array(q)
            sample = env.step(t0 + done, frames[-1])
            if sample.captured or any(sample.force_base) or any(sample.moment_base):
                torques = joint_torques(frames, sample.force_base, sample.moment_base,
                                        sample.contact_point)
                tau = [float(torques[i]) for i in moving]
            else:
                tau = [0.0] * len(moving)
        for m, i in enumerate(moving):
            carriers[i].carry_joint(float(q[i]), v[m])
        arm.update()
        assert sample is not None
        arm.apply_wrench(sample.force_base, sample.moment_base, sample.contact_point)
        self.coupled_steps += 1
        return sample
