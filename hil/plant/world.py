"""One SYNC of the physical world: drives' angles → pose → docking → loads and sensor.

The bench calls :meth:`DockingWorld.step` once per SYNC, after the drives have advanced to
the SYNC time and before the F/T sensor samples (so the sensor's TPDO of that SYNC carries
this step's wrench). Everything is duck-typed, so a test can stand in for any device.
"""

from __future__ import annotations

from typing import Protocol

from .arm import ArmPlant
from .docking import DockingEnvironment, DockingSample

__all__ = ["DockingWorld", "WrenchSink"]


class WrenchSink(Protocol):
    """Where the sensor wrench goes (``FtSensorNode``): N and N·m in the sensor frame."""

    def set_true_wrench(
        self, fx: float, fy: float, fz: float, tx: float, ty: float, tz: float
    ) -> None: ...


class DockingWorld:
    """The arm plant and the docking environment, wired to the load and sensor outputs."""

    def __init__(
        self,
        arm: ArmPlant,
        environment: DockingEnvironment,
        sensor: WrenchSink | None = None,
    ) -> None:
        self.arm = arm
        self.environment = environment
        self.sensor = sensor

    def step(self, now_us: int) -> DockingSample:
        """Read the joints, step the environment to ``now_us``, load the joints, feed the
        sensor; returns the environment's sample (the truth the recorder keeps)."""
        state = self.arm.update()
        sample = self.environment.step(now_us, state.tool_pose)
        self.arm.apply_wrench(sample.force_base, sample.moment_base, sample.contact_point)
        if self.sensor is not None:
            self.sensor.set_true_wrench(*sample.wrench_sensor)
        return sample
