"""Helpers of the plant tests: poses built in the adapter frame, and the paper's controller
as a tiny reference (Tustin admittance of SPEC §3 + pure delay + an ideal position arm)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.plant.arm_data import load_dh_table
from hil.plant.docking import DockingEnvironment, DockingParameters, DockingSample, rpy_matrix

FLIP = np.diag([1.0, -1.0, -1.0])
ARM_FILE = Path(__file__).resolve().parents[2] / "controller" / "data" / "arm_sra7.yaml"


def sra7_table() -> np.ndarray:
    """(7, 4) rows (offset, d, a, alpha) in rad and m from the arm data file."""
    return load_dh_table(ARM_FILE)[0]


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` about the unit ``axis``."""
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def pose_in_adapter_frame(
    params: DockingParameters,
    lateral: tuple[float, float] = (0.0, 0.0),
    gap: float = 0.1,
    tilt: float = 0.0,
    tilt_direction: float = 0.0,
    roll: float = 0.0,
) -> np.ndarray:
    """Tool pose whose tip sits at (x, y, gap) in the adapter frame, the tool axis tilted by
    ``tilt`` rad (about an adapter-plane axis at ``tilt_direction`` rad) and rolled."""
    rot_a = rpy_matrix(params.adapter_rpy_deg)
    n = rot_a[:, 2]
    tilt_axis = rot_a @ np.array([math.cos(tilt_direction), math.sin(tilt_direction), 0.0])
    rot_d = rot_a @ FLIP
    roll_rot = axis_rotation(np.array([0.0, 0.0, 1.0]), roll)
    rot_t = axis_rotation(tilt_axis, tilt) @ rot_d @ roll_rot
    tip = np.array(params.adapter_position) + rot_a @ np.array([lateral[0], lateral[1], gap])
    pose = np.eye(4)
    pose[:3, :3] = rot_t
    pose[:3, 3] = tip - params.effector_length * rot_t[:, 2]
    assert abs(float(rot_t[:, 2] @ -n) - math.cos(tilt)) < 1e-12
    return pose


@dataclass
class LoopResult:
    t: np.ndarray  # s
    fz: np.ndarray  # N, sensor Fz (the reading the controller uses; > 0 = pull)
    latch_index: int  # first sample with the latch closed (len(t) if never)
    samples: list[DockingSample]
    env: DockingEnvironment


def run_admittance_loop(
    params: DockingParameters,
    start_height: float,
    mass: float,
    damping: float,
    stiffness: float,
    delay_s: float,
    period_us: int = 50_000,
    duration_s: float = 120.0,
) -> LoopResult:
    """The paper's Z-axis admittance (SPEC §3, eq. 23, N/mm/s units) closing the loop over
    the plant through a pure delay and an ideal position-tracking arm.

    ΔX(n) = [T²(ΔF(n) + 2ΔF(n−1) + ΔF(n−2)) − ω2·ΔX(n−1) − ω3·ΔX(n−2)] / ω1 on ΔF = −Fz
    (F_ref = 0; Fz > 0 is a pull in either ``sensor_axes`` convention), commanded
    X_d = X_r − ΔX along the tool axis: a pull moves the arm toward the adapter. The arm
    reaches X_d ``delay_s`` later.
    """
    pose0 = pose_in_adapter_frame(params, gap=start_height)
    env = DockingEnvironment(params)
    z_tool = pose0[:3, 2]
    t = period_us * 1e-6
    w1 = 4 * mass + 2 * damping * t + stiffness * t * t
    w2 = -8 * mass + 2 * stiffness * t * t
    w3 = 4 * mass - 2 * damping * t + stiffness * t * t
    pipeline = deque([0.0] * round(delay_s / t))
    f1 = f2 = x1 = x2 = 0.0
    times, forces, samples = [], [], []
    for i in range(round(duration_s / t) + 1):
        applied_mm = pipeline.popleft()
        pose = pose0.copy()
        pose[:3, 3] = pose0[:3, 3] - applied_mm * 1e-3 * z_tool
        sample = env.step(i * period_us, pose)
        f = -sample.wrench_sensor[2]  # ΔF = F_ref − Fz
        x = (t * t * (f + 2 * f1 + f2) - w2 * x1 - w3 * x2) / w1
        f2, f1, x2, x1 = f1, f, x1, x
        pipeline.append(x)
        times.append(i * t)
        forces.append(-f)
        samples.append(sample)
    latch = next((i for i, s in enumerate(samples) if s.latched), len(samples))
    return LoopResult(np.array(times), np.array(forces), latch, samples, env)
