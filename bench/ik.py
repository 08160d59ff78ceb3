"""IK benchmark: the closed-form locked-θ2 IK beside a numeric baseline on the same arm.

One run measures, with a fixed seed and after warming up (numba compiles excluded):
  - scalar analytic IK, all 8 branches: `solve_ik_arrays` (the fast path, also with reused
    output buffers) and the dataclass API `solve_ik`, µs per solve;
  - batched analytic IK `solve_ik_batch` at N = 1, 100, 1e4, 1e5: poses per second;
  - the round trip FK(IK(FK(q))) vs FK(q) over 1e5 random q in the joint limits, checked
    with the numpy FK of fk.py, and how often the generating q is among the branches;
  - a numeric baseline: damped least squares with the geometric Jacobian of fk.py and θ2
    locked (the same 6-unknown problem), warm start (seed = q ± 0.1 rad) and cold starts
    (seed = zeros, seed = random): time per solve, success rate, generating-branch rate;
  - the controller's per-cycle path in the docking (tighten) phase, replayed from a
    closed-loop synthetic docking: `CartesianToJoint.solve` and `ControlCycle.step` per
    call, each beside the same with the converter on `select_branch(solve_ik(…))` (the
    path before the one-call kernel; the set-points are checked to be identical).
Timings are best-of and median-of several repeats; the machine may be shared, so the load
average is printed with the table.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from controller.arm_model import ArmModel, load_arm_model
from controller.config import ControllerConfig, load_config
from controller.control.ft_processing import FtCalibration
from controller.control.trajectory import STEP_SLACK, CartesianToJoint, JointCommand
from controller.kinematics.fk import forward_kinematics, jacobian
from controller.kinematics.ik import (
    ORIENTATION_TOL,
    POSITION_TOL,
    select_branch,
    solve_ik,
    solve_ik_arrays,
    solve_ik_batch,
)
from controller.kinematics.pose import pose_error
from controller.runtime.cycle import ControlCycle, CycleInputs, warm_up
from controller.runtime.pdo_io import AxisFeedback

SEED = 20240611
ROUND_TRIP_POSES = 100_000
BATCH_SIZES = (1, 100, 10_000, 100_000)
SCALAR_CALLS = 20_000
REPEATS = 7
GENERATING_TOL = 1e-6  # rad: "the same joint vector" (mod 2π)
DLS_TRIALS = {"warm": 200, "cold (zeros)": 100, "cold (random)": 100}
DLS_MAX_ITERATIONS = 200
DLS_DAMPING = 0.05  # λ far from the solution (m, rad mixed: the arm is metres long)
DLS_FINE = 1e-3  # below this error norm, λ → 0 (Gauss–Newton) to converge to 1e-9
DLS_MAX_STEP = 0.3  # rad per iteration, for the cold starts
TIGHTEN_CYCLES = 1000  # docking cycles replayed per repeat (50 s of the pull-in)
CONTACT_FORCE = 40.0  # N along the docking axis once the bias is captured: a capture
CYCLE_ROW = "controller cycle (ControlCycle.step) per call"
SOLVE_ROW = "CartesianToJoint.solve per call"
BASELINE = ", on select_branch(solve_ik)"


@dataclass
class Row:
    """One line of the table; None prints as a dash."""

    method: str
    n: int
    us_best: float | None = None
    us_median: float | None = None
    per_second: float | None = None
    success: float | None = None
    generating: float | None = None
    position_error: float | None = None
    rotation_error: float | None = None


def _timed(function: Callable[[], object], calls: int, repeats: int = REPEATS) -> np.ndarray:
    """Seconds per call of each repeat (function itself performs `calls` operations)."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append((time.perf_counter() - start) / calls)
    return np.array(samples)


def _wrapped(angles: np.ndarray) -> np.ndarray:
    return (angles + math.pi) % (2.0 * math.pi) - math.pi


def _rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """log(R) as an axis·angle vector (base frame)."""
    skew = 0.5 * np.array(
        [rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
         rotation[1, 0] - rotation[0, 1]]
    )  # fmt: skip
    sine = np.linalg.norm(skew)
    angle = math.atan2(sine, 0.5 * (np.trace(rotation) - 1.0))
    return skew if sine < 1e-12 else skew * (angle / sine)


def dls_solve(arm: ArmModel, target: np.ndarray, seed: np.ndarray) -> tuple[np.ndarray, bool]:
    """Damped least squares on the 6 joints other than θ2 (held at seed[1])."""
    q = seed.astype(float).copy()
    free = [0, 2, 3, 4, 5, 6]
    for _ in range(DLS_MAX_ITERATIONS):
        pose = forward_kinematics(arm, q)
        error = np.concatenate(
            [target[:3, 3] - pose[:3, 3], _rotation_vector(target[:3, :3] @ pose[:3, :3].T)]
        )
        position, rotation = pose_error(pose, target)
        if position <= POSITION_TOL and rotation <= ORIENTATION_TOL:
            return q, True
        columns = jacobian(arm, q)[:, free]
        damping = DLS_DAMPING if np.linalg.norm(error) > DLS_FINE else 0.0
        system = columns @ columns.T + damping**2 * np.eye(6)
        try:
            step = columns.T @ np.linalg.solve(system, error)
        except np.linalg.LinAlgError:
            return q, False
        largest = np.max(np.abs(step))
        if largest > DLS_MAX_STEP:
            step *= DLS_MAX_STEP / largest
        q[free] += step
    return q, False


def _machine() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            model = next(
                (line.split(":", 1)[1].strip() for line in info if line.startswith("model name")),
                platform.processor(),
            )
    except OSError:
        model = platform.processor()
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    return (
        f"{model}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"numpy {np.__version__}, numba {numba.__version__} "
        f"({numba.config.NUMBA_NUM_THREADS} threads), load average {load}"
    )


def _format(value: float | None, kind: str) -> str:
    if value is None:
        return "-"
    if kind == "us":
        return f"{value:.2f}" if value < 100 else f"{value:.0f}"
    if kind == "rate":
        return f"{value:,.0f}"
    if kind == "fraction":
        return f"{100 * value:.1f} %"
    return f"{value:.1e}"


def print_table(rows: list[Row]) -> None:
    width = max(42, *(len(row.method) for row in rows))
    header = (
        f"{'method':<{width}} {'N':>7} {'µs/solve':>9} {'(median)':>9} {'solves/s':>12} "
        f"{'success':>8} {'gen.branch':>10} {'max pos err':>11} {'max rot err':>11}"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        print(
            f"{row.method:<{width}} {row.n:>7} {_format(row.us_best, 'us'):>9} "
            f"{_format(row.us_median, 'us'):>9} {_format(row.per_second, 'rate'):>12} "
            f"{_format(row.success, 'fraction'):>8} {_format(row.generating, 'fraction'):>10} "
            f"{_format(row.position_error, 'err'):>11} {_format(row.rotation_error, 'err'):>11}"
        )


def _generating_found(q_branches: np.ndarray, valid: np.ndarray, q: np.ndarray) -> np.ndarray:
    distance = np.max(np.abs(_wrapped(q_branches - q[:, None, :])), axis=-1)
    return np.any(valid & (distance <= GENERATING_TOL), axis=-1)


class ComposedConverter(CartesianToJoint):
    """The baseline: `solve` as select_branch of solve_ik, then the step limit (what
    CartesianToJoint did before its one-call path; the same answers, more Python)."""

    def solve(self, pose: np.ndarray, q_current: np.ndarray) -> JointCommand:
        q_now = np.asarray(q_current, dtype=np.float64)
        if q_now.shape != (7,) or not np.all(np.isfinite(q_now)):
            return JointCommand(None, f"invalid current joints {q_current!r}")
        solution = solve_ik(self.arm, pose, float(q_now[1]))
        selection = select_branch(self.arm, solution, q_now,
                                  singularity_margin=self.singularity_margin)  # fmt: skip
        if not selection.ok or selection.q is None:
            return JointCommand(None, f"IK: {selection.reason.value}", selection=selection.reason)
        q = np.array(selection.q)
        step = q - q_now
        if np.any(np.abs(step) > self.max_step * (1.0 + STEP_SLACK)):
            j = int(np.argmax(np.abs(step) / self.max_step))
            return JointCommand(None, f"step limit: joint {j + 1}", step=step,
                                branch=selection.index, selection=selection.reason)  # fmt: skip
        return JointCommand(q, "ok", step=step, branch=selection.index, selection=selection.reason)


def docking_workload(
    config: ControllerConfig,
) -> tuple[ControlCycle, list[CycleInputs], list[tuple[np.ndarray, np.ndarray]]]:
    """A ControlCycle entering the tighten phase, the inputs of its next TIGHTEN_CYCLES
    cycles, and the (pose, joints) of the converter calls they make.

    A closed loop with an ideal arm (every axis reports the last set-point) starting at the
    pre-dock joints and a sensor reading CONTACT_FORCE along the docking axis once the bias
    is captured: boot, approach, bias and capture pass, then the tighten cycles are
    recorded, to be replayed on copies of the cycle (the outputs are deterministic).
    """
    calibration = FtCalibration.from_device(2, 3, 10_000, 10_000)
    cycle = ControlCycle(config, calibration)
    cycle.start(0, 0.0)
    nodes = {node.node_id: 0.05 for node in config.nodes}
    sign = -1.0 if config.ft.reading == "arm_on_effector" else 1.0
    sensor_z = np.asarray(config.ft.sensor_axes, dtype=float)[2, 2]  # R_TS is diagonal here
    q = np.array(config.docking.pre_dock_joints)
    start, inputs, solves = None, [], []
    solve = cycle.converter.solve

    def recorded(pose: np.ndarray, q_now: np.ndarray) -> JointCommand:
        if start is not None:
            solves.append((pose.copy(), np.array(q_now)))
        return solve(pose, q_now)

    cycle.converter.solve = recorded  # type: ignore[method-assign]
    for k in range(1, 100_000):
        force = CONTACT_FORCE if cycle.ft.bias.ready else 0.0
        counts = (0, 0, round(force / (sign * sensor_z) * 10_000), 0, 0, 0)
        step_inputs = CycleInputs(
            cycle=k, t=k * config.period,
            axes=tuple(AxisFeedback(0x1237, axis.to_counts(float(a)), 7)
                       for axis, a in zip(config.axes, q, strict=True)),
            ft_counts=counts, ft_status=0, ft_counter=k, heartbeat_age=nodes, sync_age=0.01,
        )  # fmt: skip
        if cycle.state == "tighten" and start is None:
            start = copy.deepcopy(cycle)
            del start.converter.solve  # the copy solves without recording
        if start is not None:
            inputs.append(step_inputs)
        q = cycle.step(step_inputs).setpoint
        if cycle.finished or len(inputs) == TIGHTEN_CYCLES:
            break
    if start is None or len(inputs) < TIGHTEN_CYCLES:
        raise RuntimeError(f"the synthetic docking did not run {TIGHTEN_CYCLES} tighten cycles")
    return start, inputs, solves


def controller_rows(config: ControllerConfig) -> list[Row]:
    """The per-cycle path, each row beside its baseline on select_branch(solve_ik)."""
    warm_up(config)
    start, inputs, solves = docking_workload(config)
    fast, composed = CartesianToJoint.from_config(config), ComposedConverter.from_config(config)

    def fresh(converter: CartesianToJoint) -> ControlCycle:
        cycle = copy.deepcopy(start)
        cycle.converter = copy.deepcopy(converter)
        return cycle

    def replay(cycle: ControlCycle, times: list[int] | None = None) -> list[np.ndarray]:
        setpoints = []
        for step_inputs in inputs:
            began = time.perf_counter_ns()
            setpoints.append(cycle.step(step_inputs).setpoint)
            if times is not None:
                times.append(time.perf_counter_ns() - began)
        return setpoints

    ours, theirs = replay(fresh(fast)), replay(fresh(composed))
    if not all(np.array_equal(a, b) for a, b in zip(ours, theirs, strict=True)):
        raise RuntimeError("the one-call converter changed the set-points")

    def solve_loop(converter: CartesianToJoint, times: list[int]) -> None:
        for pose, q in solves:
            began = time.perf_counter_ns()
            converter.solve(pose, q)
            times.append(time.perf_counter_ns() - began)

    rows = []
    for name, run in ((SOLVE_ROW, solve_loop), (CYCLE_ROW, lambda c, t: replay(fresh(c), t))):
        for label, converter in ((BASELINE, composed), ("", fast)):
            medians = []  # per repeat: the median µs of one call
            for _ in range(REPEATS):
                times: list[int] = []
                run(converter, times)
                medians.append(1e-3 * float(np.median(times)))
            best, median = min(medians), float(np.median(medians))
            rows.append(Row(name + label, 1, best, median, 1e6 / median))
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the table (`python -m bench ik [--seed S]`)."""
    parser = argparse.ArgumentParser(prog="python -m bench ik", description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=SEED, help=f"RNG seed (default {SEED})")
    seed = parser.parse_args(list(argv) if argv is not None else None).seed
    arm = load_arm_model()
    rng = np.random.default_rng(seed)
    q_all = rng.uniform(arm.lower_limit, arm.upper_limit, (ROUND_TRIP_POSES, 7))
    poses = forward_kinematics(arm, q_all)
    theta2 = q_all[:, 1].copy()

    # Warm up every path (numba compiles, or loads its cache, on first call).
    solve_ik_arrays(arm, poses[0], theta2[0])
    solve_ik(arm, poses[0], theta2[0])
    for size in (1, max(BATCH_SIZES)):
        solve_ik_batch(arm, poses[:size], theta2[:size])

    rows: list[Row] = []

    # Scalar: cycle through 1000 distinct poses.
    pool = [np.ascontiguousarray(p) for p in poses[:1000]]
    pool_theta2 = [float(t) for t in theta2[:1000]]

    def scalar_loop() -> None:
        for i in range(SCALAR_CALLS):
            solve_ik_arrays(arm, pool[i % 1000], pool_theta2[i % 1000])

    buffers = solve_ik_arrays(arm, pool[0], pool_theta2[0])

    def scalar_reused() -> None:
        for i in range(SCALAR_CALLS):
            solve_ik_arrays(arm, pool[i % 1000], pool_theta2[i % 1000], out=buffers)

    def dataclass_loop() -> None:
        for i in range(SCALAR_CALLS // 4):
            solve_ik(arm, pool[i % 1000], pool_theta2[i % 1000])

    for label, loop, calls in (
        ("analytic solve_ik_arrays (8 branches)", scalar_loop, SCALAR_CALLS),
        ("analytic solve_ik_arrays, out= reused", scalar_reused, SCALAR_CALLS),
        ("analytic solve_ik (dataclasses)", dataclass_loop, SCALAR_CALLS // 4),
    ):
        seconds = _timed(loop, calls)
        rows.append(
            Row(label, 1, 1e6 * seconds.min(), 1e6 * np.median(seconds), 1.0 / seconds.min())
        )

    # Batched.
    for size in BATCH_SIZES:
        batch_poses, batch_theta2 = poses[:size], theta2[:size]
        loops = max(1, 100_000 // size)

        def batch_loop(p: np.ndarray = batch_poses, t: np.ndarray = batch_theta2,
                       n: int = loops) -> None:  # fmt: skip
            for _ in range(n):
                solve_ik_batch(arm, p, t)

        seconds = _timed(batch_loop, loops * size)
        rows.append(
            Row(f"analytic solve_ik_batch ({'threads' if size >= 128 else 'calling thread'})",
                size, 1e6 * seconds.min(), 1e6 * np.median(seconds), 1.0 / seconds.min())
        )  # fmt: skip

    # The same call limited to one thread: the per-core rate, to read the scaling against.
    size = max(BATCH_SIZES)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        seconds = _timed(lambda: solve_ik_batch(arm, poses[:size], theta2[:size]), size)
    finally:
        numba.set_num_threads(threads)
    rows.append(Row("analytic solve_ik_batch (threads=1)", size, 1e6 * seconds.min(),
                    1e6 * np.median(seconds), 1.0 / seconds.min()))  # fmt: skip

    # Reused outputs (`out=`): no fresh 85 MB to page in per call at N = 1e5.
    reused = solve_ik_batch(arm, poses[:size], theta2[:size])
    seconds = _timed(lambda: solve_ik_batch(arm, poses[:size], theta2[:size], out=reused), size)
    rows.append(Row("analytic solve_ik_batch, out= reused", size, 1e6 * seconds.min(),
                    1e6 * np.median(seconds), 1.0 / seconds.min()))  # fmt: skip

    # Round trip over all poses, with the independent numpy FK.
    batch = solve_ik_batch(arm, poses, theta2)
    worst_position, worst_rotation = 0.0, 0.0
    for start in range(0, ROUND_TRIP_POSES, 5000):
        chunk = slice(start, start + 5000)
        valid = batch.valid[chunk]
        q_valid = batch.q[chunk][valid]
        targets = np.broadcast_to(poses[chunk][:, None], (*valid.shape, 4, 4))[valid]
        position, rotation = pose_error(forward_kinematics(arm, q_valid), targets)
        worst_position = max(worst_position, float(position.max(initial=0.0)))
        worst_rotation = max(worst_rotation, float(rotation.max(initial=0.0)))
    found = _generating_found(batch.q, batch.valid, q_all)
    rows.append(
        Row("analytic round trip, numpy FK check", ROUND_TRIP_POSES,
            success=float(np.mean(batch.valid.any(axis=1))), generating=float(np.mean(found)),
            position_error=worst_position, rotation_error=worst_rotation)
    )  # fmt: skip
    all_eight = float(np.mean(batch.valid.all(axis=1)))

    # Numeric baseline.
    for label, trials in DLS_TRIALS.items():
        q_gen = q_all[:trials]
        if label == "warm":
            seeds = q_gen + rng.uniform(-0.1, 0.1, q_gen.shape)
        elif label == "cold (zeros)":
            seeds = np.zeros_like(q_gen)
        else:
            seeds = rng.uniform(arm.lower_limit, arm.upper_limit, q_gen.shape)
        seeds[:, 1] = q_gen[:, 1]  # θ2 locked, as in the closed form
        times, successes, generating = [], 0, 0
        worst = [0.0, 0.0]
        for target, start_q, truth in zip(poses[:trials], seeds, q_gen, strict=True):
            start = time.perf_counter()
            q, ok = dls_solve(arm, target, start_q)
            times.append(time.perf_counter() - start)
            if ok:
                successes += 1
                position, rotation = pose_error(forward_kinematics(arm, q), target)
                worst = [max(worst[0], float(position)), max(worst[1], float(rotation))]
                generating += bool(np.max(np.abs(_wrapped(q - truth))) <= GENERATING_TOL)
        seconds = np.array(times)
        rows.append(
            Row(f"numeric DLS {label}", trials, 1e6 * seconds.mean(), 1e6 * np.median(seconds),
                1.0 / seconds.mean(), successes / trials, generating / trials, *worst)
        )  # fmt: skip

    # The controller's per-cycle path, replayed from a synthetic docking.
    rows.extend(controller_rows(load_config()))

    print(f"IK benchmark — arm {arm.name}, seed {seed}, {time.strftime('%Y-%m-%d %H:%M %Z')}")
    print(_machine())
    print_table(rows)
    print(
        f"All 8 branches valid on {100 * all_eight:.1f} % of the {ROUND_TRIP_POSES} poses. "
        "µs/solve: best of the repeats (median beside it); for the DLS rows mean and median "
        "over the trials. solves/s for batches: poses per second. success: at least one valid "
        "branch (analytic) / converged to 1e-9 m and 1e-9 rad in "
        f"{DLS_MAX_ITERATIONS} iterations (DLS). gen.branch: the generating q recovered "
        f"within {GENERATING_TOL:g} rad. The controller rows: the median µs of one call "
        f"over {TIGHTEN_CYCLES} tighten-phase cycles of a synthetic docking (ideal arm, "
        f"{CONTACT_FORCE:g} N along the docking axis), best and median of {REPEATS} replays."
    )
    return _verdicts(rows)


def _verdicts(rows: list[Row]) -> int:
    """The issue's targets beside the measured figures; non-zero when one is missed."""
    by_method = {(row.method, row.n): row for row in rows}
    scalar = by_method[("analytic solve_ik_arrays (8 branches)", 1)].us_best or float("inf")
    batched = by_method[("analytic solve_ik_batch (threads)", 100_000)].per_second or 0.0
    round_trip = by_method[("analytic round trip, numpy FK check", ROUND_TRIP_POSES)]
    solve = by_method[(SOLVE_ROW, 1)].us_median or float("inf")
    cycle = by_method[(CYCLE_ROW, 1)].us_median or float("inf")
    checks = [
        ("scalar IK, all 8 branches", f"{scalar:.2f} µs/solve", "≤ 10 µs", scalar <= 10.0),
        ("batched IK at N = 1e5", f"{batched:,.0f} poses/s", "≥ 1,000,000", batched >= 1e6),
        ("round-trip error over 1e5 poses", f"{round_trip.position_error:.1e} m", "≤ 1e-9 m",
         (round_trip.position_error or 0.0) <= 1e-9),
        ("CartesianToJoint.solve, docking", f"{solve:.1f} µs/call", "≤ 100 µs", solve <= 100.0),
        ("ControlCycle.step, docking", f"{cycle:.1f} µs/call", "≤ 200 µs", cycle <= 200.0),
    ]  # fmt: skip
    print("\ntargets")
    for name, value, target, ok in checks:
        print(f"  {name:<34} {value:>20}  {target:<12} {'PASS' if ok else 'FAIL'}")
    return 0 if all(ok for *_, ok in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main([]))
