"""Inverse kinematics: the paper's locked-θ2 closed form (SPEC §2.3, corrected), branch
selection and the θ2 search.

Method. θ2 is fixed and the other six joints follow in closed form (corrections 1–8 of
SPEC §2, implemented in `ik_kernel`). Each pose has up to 8 branches (2 shoulder θ1 roots
× 2 wrist signs σ × 2 elbow signs); every branch is checked by a real forward kinematics of
the returned joints and reported with its residuals, the four singularity measures
(cos θ2, cos θ6, sin θ4, θ1 root separation) and a reason code. Numeric inputs never raise:
NaN, inf, a non-orthonormal rotation or a target out of reach give a defined result with a
reason, and no branch with a non-finite value is ever marked valid. (Wrong shapes or
types are programming errors and raise ValueError.)

Selection (`select_branch`). For each valid branch and each joint, take the 2π-equivalent
angle nearest the seed that lies within the joint limits (with ±270° limits two may fit);
drop branches with a joint that has no equivalent in its limits, or whose per-joint jump
from the seed exceeds `jump_tolerance`; of the rest take the smallest L∞ distance to the
seed (ties: the lowest branch number).

θ2 search (`solve_with_theta2_search`). 1) θ2 = seed[1], the paper's way. 2) If no branch is
accepted there, try θ2 = seed[1] ± k·h, k = 1, 2, … up to the span (both directions, inside
joint 2's limits), with span = min(max_span, jump tolerance of joint 2) and
h = min(step, span / 8); all grid points are solved in one batched call. A candidate is
accepted when `select_branch` accepts a branch whose singularity measures are all at least
`singularity_margin` (so the search never lands on the edge of the singularity it escapes).
3) The smallest accepted k wins (both directions if tied); the interval between it and the
previous, rejected, grid point is bisected down to `resolution`, which moves θ2 to within
`resolution` of the nearest acceptable value on that side. If nothing in the span is
accepted, the result carries the locked attempt's reason. Details: docs/kinematics.md.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from enum import Enum, IntEnum

import numpy as np

from controller.arm_model import ArmModel
from controller.kinematics import ik_kernel as _kernel

BRANCH_COUNT = _kernel.BRANCH_COUNT
JOINT_COUNT = _kernel.JOINT_COUNT
POSITION_TOL = _kernel.POSITION_TOL
ORIENTATION_TOL = _kernel.ORIENTATION_TOL
ORTHONORMAL_TOL = _kernel.ORTHONORMAL_TOL
DET_TOL = _kernel.DET_TOL
SINGULARITY_TOL = _kernel.SINGULARITY_TOL

TWO_PI = 2.0 * math.pi
LIMIT_SLACK = 1e-10  # rad: an equivalent this far past a limit (rounding of q + 2πk) still fits

DEFAULT_THETA2_STEP = math.radians(1.0)
DEFAULT_THETA2_SPAN = math.radians(90.0)
DEFAULT_SEARCH_MARGIN = 1e-2  # ≈ 0.57° from cos θ2 = 0, cos θ6 = 0, sin θ4 = 0, merged θ1
DEFAULT_THETA2_RESOLUTION = 1e-5  # rad
MIN_GRID_STEPS = 8  # grid points per direction at least, however small the span

# One solve's raw outputs: q (8, 7), valid (8,), residual (8, 2), measures (8, 4), reason (8,).
IKArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class IKReason(IntEnum):
    """Why a branch is (not) valid; the values are the kernel's codes."""

    OK = _kernel.REASON_OK
    OUT_OF_REACH = _kernel.REASON_OUT_OF_REACH
    SINGULAR = _kernel.REASON_SINGULAR
    INVALID_INPUT = _kernel.REASON_INVALID_INPUT
    RESIDUAL_TOO_LARGE = _kernel.REASON_RESIDUAL


class SelectionReason(Enum):
    """The outcome of choosing one joint vector (for a controller to log and act on)."""

    OK = "ok"
    NO_SOLUTION_OUT_OF_REACH = "no solution: target out of reach at this θ2"
    LOCKED_JOINT_SINGULAR = "the locked-θ2 method is singular (or within the margin) here"
    JOINT_LIMITS = "every valid branch violates a joint limit"
    JUMP_TOO_LARGE = "every branch within limits jumps more than the tolerance from the seed"
    INVALID_INPUT = "invalid input: non-finite or non-orthonormal pose, θ2 or seed"
    RESIDUAL_TOO_LARGE = "the closed form did not reproduce the pose (numerical failure)"


@dataclass(frozen=True)
class IKBranch:
    """One of the 8 branches; `q` is read-only, NaN where the branch has no solution."""

    index: int
    q: np.ndarray
    valid: bool
    position_residual: float  # m, |p_FK(q) − p|; NaN when not computed
    orientation_residual: float  # rad, angle of R_FK(q)ᵀ·R; NaN when not computed
    cos_theta2: float
    cos_theta6: float
    sin_theta4: float
    theta1_separation: float  # rad, angle between the two θ1 roots, in [0, π]
    reason: IKReason

    @property
    def shoulder(self) -> int:
        """+1: θ1 = atan2(B, A) + arccos(…), −1: − arccos(…)."""
        return 1 if self.index < 4 else -1

    @property
    def wrist(self) -> int:
        """σ: +1 for cos θ6 > 0, −1 for cos θ6 < 0."""
        return 1 if self.index % 4 < 2 else -1

    @property
    def elbow(self) -> int:
        """+1 for θ4 = +arccos(cos θ4), −1 for −arccos(…)."""
        return 1 if self.index % 2 == 0 else -1


@dataclass(frozen=True)
class IKSolution:
    """All 8 branches for one pose at one θ2."""

    branches: tuple[IKBranch, ...]
    theta2: float
    pose: np.ndarray  # (4, 4), read-only copy of the target

    @property
    def valid_branches(self) -> tuple[IKBranch, ...]:
        return tuple(b for b in self.branches if b.valid)

    @property
    def any_valid(self) -> bool:
        return any(b.valid for b in self.branches)


@dataclass(frozen=True)
class IKBatch:
    """Raw results for N poses: the kernel's arrays with a leading N."""

    q: np.ndarray  # (N, 8, 7) rad
    valid: np.ndarray  # (N, 8) bool
    residual: np.ndarray  # (N, 8, 2) position m, orientation rad
    measures: np.ndarray  # (N, 8, 4) cos θ2, cos θ6, sin θ4, θ1 separation
    reason: np.ndarray  # (N, 8) int8, IKReason values
    theta2: np.ndarray  # (N,)

    @property
    def position_residual(self) -> np.ndarray:
        return self.residual[..., 0]

    @property
    def orientation_residual(self) -> np.ndarray:
        return self.residual[..., 1]


@dataclass(frozen=True)
class Selection:
    """The chosen joint vector, or None with the reason nothing was chosen."""

    q: np.ndarray | None
    reason: SelectionReason
    branch: int | None = None
    distance: float = math.inf  # rad, L∞ distance from the seed

    @property
    def ok(self) -> bool:
        return self.reason is SelectionReason.OK


@dataclass(frozen=True)
class Theta2SearchResult:
    """The outcome of the locked attempt and, if it failed, of the θ2 search."""

    selection: Selection  # the accepted one, or the locked attempt's failure
    theta2: float  # θ2 of `selection` (seed[1] when nothing was found)
    locked_reason: SelectionReason  # outcome at θ2 = seed[1]
    searched: bool
    evaluations: int  # θ2 values solved, the locked one included


# --- the arm, packed once for the kernel ------------------------------------------------

_PACKED: dict[int, tuple[weakref.ref[ArmModel], np.ndarray]] = {}


def _pack(arm: ArmModel) -> np.ndarray:
    problem = arm.ik_layout_error()
    if problem is not None:
        raise ValueError(problem)
    lengths = arm.lengths
    if not (lengths["L1"] > 0.0 and lengths["L2"] > 0.0):
        raise ValueError(f"{arm.source_file}: the closed-form IK needs L1 > 0 and L2 > 0")
    model = np.empty(_kernel.MODEL_SIZE)
    for index, key in zip(
        range(_kernel.MODEL_D1, _kernel.MODEL_L2 + 1),
        ("d1", "d2", "d3", "d4", "d5", "d6", "dT", "L1", "L2"),
        strict=True,
    ):
        model[index] = lengths[key]
    model[_kernel.MODEL_BASE : _kernel.MODEL_BASE + 3] = arm.base_offset
    dh = np.column_stack(
        [arm.theta_offset, arm.d, arm.a, np.cos(arm.alpha), np.sin(arm.alpha)]
    )
    model[_kernel.MODEL_DH :] = dh.ravel()
    return model


def packed_model(arm: ArmModel) -> np.ndarray:
    """The kernel's float64 view of `arm` (lengths, ΔP, DH rows), built once per arm object.

    Raises ValueError when the closed form does not apply to the arm's joint layout.
    """
    key = id(arm)
    entry = _PACKED.get(key)
    if entry is not None and entry[0]() is arm:
        return entry[1]
    model = _pack(arm)

    def forget(ref: weakref.ref[ArmModel], key: int = key) -> None:
        if _PACKED.get(key, (None,))[0] is ref:
            del _PACKED[key]

    _PACKED[key] = (weakref.ref(arm, forget), model)
    return model


# --- solving ----------------------------------------------------------------------------


def _as_pose(pose: np.ndarray) -> np.ndarray:
    """A writable C-contiguous float64 (4, 4) array: the one type the kernel is compiled for."""
    if (
        type(pose) is np.ndarray
        and pose.dtype == np.float64
        and pose.shape == (4, 4)
        and pose.flags.c_contiguous
        and pose.flags.writeable
    ):
        return pose
    array = np.array(pose, dtype=np.float64, order="C")
    if array.shape != (4, 4):
        raise ValueError(f"pose: expected shape (4, 4), got {array.shape}")
    return array


def _empty_outputs(leading: tuple[int, ...] = ()) -> IKArrays:
    return (
        np.empty((*leading, BRANCH_COUNT, JOINT_COUNT)),
        np.empty((*leading, BRANCH_COUNT), dtype=np.bool_),
        np.empty((*leading, BRANCH_COUNT, 2)),
        np.empty((*leading, BRANCH_COUNT, _kernel.MEASURE_COUNT)),
        np.empty((*leading, BRANCH_COUNT), dtype=np.int8),
    )


def solve_ik_arrays(
    arm: ArmModel, pose: np.ndarray, theta2: float, out: IKArrays | None = None
) -> IKArrays:
    """All 8 branches as raw arrays (q, valid, residual, measures, reason): the fast path.

    `out` (as returned by an earlier call) is overwritten instead of allocating.
    """
    model = packed_model(arm)
    if out is None:
        out = _empty_outputs()
    _kernel.solve_pose(_as_pose(pose), float(theta2), model, *out)
    return out


def solve_ik(arm: ArmModel, pose: np.ndarray, theta2: float) -> IKSolution:
    """All 8 branches of the locked-θ2 IK for `pose` (4×4, base frame) at `theta2` (rad)."""
    pose = _as_pose(pose)
    q, valid, residual, measures, reason = solve_ik_arrays(arm, pose, theta2)
    q.setflags(write=False)
    branches = tuple(
        IKBranch(
            index=b,
            q=q[b],
            valid=bool(valid[b]),
            position_residual=float(residual[b, 0]),
            orientation_residual=float(residual[b, 1]),
            cos_theta2=float(measures[b, _kernel.MEASURE_COS_THETA2]),
            cos_theta6=float(measures[b, _kernel.MEASURE_COS_THETA6]),
            sin_theta4=float(measures[b, _kernel.MEASURE_SIN_THETA4]),
            theta1_separation=float(measures[b, _kernel.MEASURE_THETA1_SEPARATION]),
            reason=IKReason(int(reason[b])),
        )
        for b in range(BRANCH_COUNT)
    )
    frozen_pose = pose.copy()
    frozen_pose.setflags(write=False)
    return IKSolution(branches=branches, theta2=float(theta2), pose=frozen_pose)


def solve_ik_batch(
    arm: ArmModel, poses: np.ndarray, theta2: float | np.ndarray
) -> IKBatch:
    """The locked-θ2 IK for N poses (N, 4, 4) at θ2 (scalar or (N,)), in parallel.

    Runs the same scalar kernel per pose, so each row equals `solve_ik_arrays` bit for bit.
    """
    model = packed_model(arm)
    poses = np.array(poses, dtype=np.float64, order="C", copy=None)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses: expected shape (N, 4, 4), got {poses.shape}")
    if not poses.flags.writeable:
        poses = poses.copy()
    count = poses.shape[0]
    theta2_array = np.asarray(theta2, dtype=np.float64)
    if theta2_array.ndim == 0:
        theta2_array = np.full(count, float(theta2_array))
    elif theta2_array.shape != (count,):
        raise ValueError(f"theta2: expected a scalar or shape ({count},), got {theta2_array.shape}")
    else:
        theta2_array = np.array(theta2_array, dtype=np.float64, order="C")
    q, valid, residual, measures, reason = _empty_outputs((count,))
    _kernel.solve_poses(poses, theta2_array, model, q, valid, residual, measures, reason)
    return IKBatch(q, valid, residual, measures, reason, theta2_array)


# --- selection --------------------------------------------------------------------------


def _jump_array(jump_tolerance: float | np.ndarray | None) -> np.ndarray | None:
    if jump_tolerance is None:
        return None
    jump = np.broadcast_to(np.asarray(jump_tolerance, dtype=np.float64), (JOINT_COUNT,))
    if not np.all(jump >= 0.0):  # also rejects NaN
        raise ValueError(f"jump_tolerance: expected values >= 0 rad, got {jump_tolerance!r}")
    return jump


def _seed_array(seed: np.ndarray) -> np.ndarray:
    array = np.asarray(seed, dtype=np.float64)
    if array.shape != (JOINT_COUNT,):
        raise ValueError(f"seed: expected shape ({JOINT_COUNT},), got {array.shape}")
    return array


def nearest_equivalents(
    q: np.ndarray, seed: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the angle q + 2πk nearest `seed` within [lower, upper] (± LIMIT_SLACK).

    Returns (mapped q, fits): `fits` (q.shape[:-1]) is False where some joint has no
    equivalent inside its limits. The distance to the seed is convex in k, so clamping the
    unconstrained nearest k to the feasible range gives the constrained nearest one.
    """
    with np.errstate(invalid="ignore"):
        k = np.rint((seed - q) / TWO_PI)
        k_low = np.ceil((lower - LIMIT_SLACK - q) / TWO_PI)
        k_high = np.floor((upper + LIMIT_SLACK - q) / TWO_PI)
        fits = np.all(k_low <= k_high, axis=-1)
        k = np.minimum(np.maximum(k, k_low), k_high)
        return q + TWO_PI * k, fits


def _min_measure(measures: np.ndarray) -> np.ndarray:
    """The smallest singularity measure per branch (NaN-free for valid branches)."""
    return np.min(np.abs(measures), axis=-1)


@dataclass(frozen=True)
class _Choice:
    branch: np.ndarray  # (M,) int, −1 where none
    q: np.ndarray  # (M, 7)
    distance: np.ndarray  # (M,)
    reason: list[SelectionReason]


def _choose(
    arm: ArmModel,
    q: np.ndarray,
    valid: np.ndarray,
    measures: np.ndarray,
    reason: np.ndarray,
    seed: np.ndarray,
    jump: np.ndarray | None,
    margin: float,
) -> _Choice:
    """`select_branch` for M solutions at once.

    q (M, 8, 7), valid and reason (M, 8), measures (M, 8, 4). Each stage keeps the branches
    that passed the one before; the last stage any branch reached names the failure.
    """
    with np.errstate(invalid="ignore"):
        stage_valid = valid.copy()
        stage_margin = stage_valid
        if margin > 0:
            stage_margin = stage_valid & (_min_measure(measures) >= margin)
        mapped, fits = nearest_equivalents(q, seed, arm.lower_limit, arm.upper_limit)
        stage_limits = stage_margin & fits
        step = np.abs(mapped - seed)
        stage_jump = stage_limits
        if jump is not None:
            stage_jump = stage_limits & np.all(step <= jump, axis=-1)
        distance = np.where(stage_jump, np.max(step, axis=-1), np.inf)
    best = np.argmin(distance, axis=-1)
    rows = np.arange(q.shape[0])
    best_distance = distance[rows, best]
    found = np.isfinite(best_distance)
    reasons: list[SelectionReason] = []
    for m in range(q.shape[0]):
        if found[m]:
            reasons.append(SelectionReason.OK)
        elif stage_limits[m].any():
            reasons.append(SelectionReason.JUMP_TOO_LARGE)
        elif stage_margin[m].any():
            reasons.append(SelectionReason.JOINT_LIMITS)
        elif stage_valid[m].any():
            reasons.append(SelectionReason.LOCKED_JOINT_SINGULAR)
        else:
            reasons.append(_reason_without_valid(reason[m]))
    return _Choice(
        branch=np.where(found, best, -1),
        q=mapped[rows, best],
        distance=best_distance,
        reason=reasons,
    )


def _reason_without_valid(codes: np.ndarray) -> SelectionReason:
    """The most actionable reason when no branch is valid."""
    if np.all(codes == IKReason.INVALID_INPUT):
        return SelectionReason.INVALID_INPUT
    if np.any(codes == IKReason.SINGULAR):
        return SelectionReason.LOCKED_JOINT_SINGULAR  # another θ2 may help
    if np.any(codes == IKReason.RESIDUAL_TOO_LARGE):
        return SelectionReason.RESIDUAL_TOO_LARGE
    return SelectionReason.NO_SOLUTION_OUT_OF_REACH


def _selection(choice: _Choice, m: int = 0) -> Selection:
    if choice.branch[m] < 0:
        return Selection(q=None, reason=choice.reason[m])
    q = choice.q[m].copy()
    q.setflags(write=False)
    return Selection(
        q=q,
        reason=SelectionReason.OK,
        branch=int(choice.branch[m]),
        distance=float(choice.distance[m]),
    )


def select_branch(
    arm: ArmModel,
    solution: IKSolution,
    seed: np.ndarray,
    jump_tolerance: float | np.ndarray | None = None,
    *,
    singularity_margin: float = 0.0,
) -> Selection:
    """The valid branch nearest `seed` (L∞), mapped into the joint limits; never raises on values.

    jump_tolerance: per-joint maximum |q − seed| (rad), a scalar or (7,); None for no limit.
    singularity_margin: also drop branches with a singularity measure below it.
    """
    seed_array = _seed_array(seed)
    jump = _jump_array(jump_tolerance)
    if not np.all(np.isfinite(seed_array)):
        return Selection(q=None, reason=SelectionReason.INVALID_INPUT)
    q = np.stack([b.q for b in solution.branches])[None]
    valid = np.array([b.valid for b in solution.branches])[None]
    measures = np.array(
        [[b.cos_theta2, b.cos_theta6, b.sin_theta4, b.theta1_separation] for b in solution.branches]
    )[None]
    reason = np.array([int(b.reason) for b in solution.branches], dtype=np.int8)[None]
    choice = _choose(arm, q, valid, measures, reason, seed_array, jump, singularity_margin)
    return _selection(choice)


def _select_raw(
    arm: ArmModel,
    raw: IKArrays,
    seed: np.ndarray,
    jump: np.ndarray | None,
    margin: float,
) -> Selection:
    q, valid, _residual, measures, reason = raw
    choice = _choose(arm, q[None], valid[None], measures[None], reason[None], seed, jump, margin)
    return _selection(choice)


# --- θ2 search ----------------------------------------------------------------------------


def solve_with_theta2_search(
    arm: ArmModel,
    pose: np.ndarray,
    seed: np.ndarray,
    *,
    jump_tolerance: float | np.ndarray | None = None,
    step: float = DEFAULT_THETA2_STEP,
    max_span: float = DEFAULT_THETA2_SPAN,
    singularity_margin: float = DEFAULT_SEARCH_MARGIN,
    resolution: float = DEFAULT_THETA2_RESOLUTION,
) -> Theta2SearchResult:
    """IK with θ2 locked at seed[1]; if that fails, the nearest θ2 that works (module docstring)."""
    if not (step > 0 and max_span >= 0 and resolution > 0 and singularity_margin >= 0):
        raise ValueError("step and resolution must be > 0, max_span and singularity_margin >= 0")
    seed_array = _seed_array(seed)
    jump = _jump_array(jump_tolerance)
    pose = _as_pose(pose)
    if not np.all(np.isfinite(seed_array)):
        invalid = Selection(q=None, reason=SelectionReason.INVALID_INPUT)
        return Theta2SearchResult(invalid, float(seed_array[1]), invalid.reason, False, 0)
    theta2_now = float(seed_array[1])
    locked = _select_raw(arm, solve_ik_arrays(arm, pose, theta2_now), seed_array, jump, 0.0)
    if locked.ok or locked.reason is SelectionReason.INVALID_INPUT:
        return Theta2SearchResult(locked, theta2_now, locked.reason, False, 1)

    span = float(max_span) if jump is None else min(float(max_span), float(jump[1]))
    if span <= 0.0:
        return Theta2SearchResult(locked, theta2_now, locked.reason, False, 1)
    grid_step = min(float(step), span / MIN_GRID_STEPS)
    count = math.floor(span / grid_step + 1e-9)
    ks = np.arange(1, count + 1)
    offsets = np.concatenate([ks * grid_step, -ks * grid_step])
    candidates = theta2_now + offsets
    inside = (candidates >= arm.lower_limit[1] - LIMIT_SLACK) & (
        candidates <= arm.upper_limit[1] + LIMIT_SLACK
    )
    offsets, candidates = offsets[inside], candidates[inside]
    evaluations = 1 + candidates.size
    if candidates.size == 0:
        return Theta2SearchResult(locked, theta2_now, locked.reason, True, evaluations)
    poses = np.broadcast_to(pose, (candidates.size, 4, 4))
    batch = solve_ik_batch(arm, poses, candidates)
    choice = _choose(
        arm, batch.q, batch.valid, batch.measures, batch.reason, seed_array, jump,
        singularity_margin,
    )  # fmt: skip
    accepted = choice.branch >= 0
    if not accepted.any():
        return Theta2SearchResult(locked, theta2_now, locked.reason, True, evaluations)

    nearest = np.min(np.abs(offsets[accepted]))
    best: tuple[float, float, Selection] | None = None  # (|offset|, distance, selection)
    for direction in (1.0, -1.0):
        hit = accepted & np.isclose(offsets, direction * nearest, rtol=0.0, atol=1e-12)
        if not hit.any():
            continue
        index = int(np.flatnonzero(hit)[0])
        good, good_selection = float(offsets[index]), _selection(choice, index)
        bad = good - direction * grid_step  # rejected: a grid point nearer, or the locked θ2
        while abs(good - bad) > resolution:
            middle = 0.5 * (good + bad)
            trial = _select_raw(
                arm, solve_ik_arrays(arm, pose, theta2_now + middle), seed_array, jump,
                singularity_margin,
            )  # fmt: skip
            evaluations += 1
            if trial.ok:
                good, good_selection = middle, trial
            else:
                bad = middle
        candidate = (abs(good), good_selection.distance, good_selection)
        if best is None or candidate[:2] < best[:2]:
            best = candidate
    assert best is not None
    selection = best[2]
    assert selection.q is not None
    return Theta2SearchResult(selection, float(selection.q[1]), locked.reason, True, evaluations)
