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
seed (ties: the lowest branch number). These rules exist once, as the numba kernel
`ik_kernel.choose_branch`: `select_branch` (from an IKSolution), the θ2 search (batched)
and `BranchSelector` / `solve_and_select` (solve at θ2 = seed[1] and select in one kernel
call, without an IKSolution: the controller's per-cycle path) all run it.

θ2 search (`solve_with_theta2_search`). 1) θ2 = seed[1], the paper's way. 2) If no branch is
accepted there, try θ2 = seed[1] ± k·h, k = 1, 2, … up to the span (both directions, inside
joint 2's limits), with span = min(max_span, jump tolerance of joint 2) and
h = min(step, span / 8), solved outward in batched blocks of 8 steps per direction until a
block holds an accepted point. A candidate is accepted when `select_branch` accepts a
branch whose singularity measures are all at least `singularity_margin` (so the search
never lands on the edge of the singularity it escapes). 3) The smallest accepted k wins
(both directions if tied); the interval between it and the previous, rejected, grid point
is refined (split in 8 per round, keeping the accepted point nearest the rejected end) down
to `resolution`. If nothing in the span is accepted, the result carries the locked
attempt's reason. Details: docs/kinematics.md.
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
LIMIT_SLACK = _kernel.LIMIT_SLACK  # rad: an equivalent this far past a limit still fits

DEFAULT_THETA2_STEP = math.radians(1.0)
DEFAULT_THETA2_SPAN = math.radians(90.0)
DEFAULT_SEARCH_MARGIN = 1e-2  # ≈ 0.57° from cos θ2 = 0, cos θ6 = 0, sin θ4 = 0, merged θ1
DEFAULT_THETA2_RESOLUTION = 1e-5  # rad
PARALLEL_MIN_POSES = 128  # smaller batches run in the calling thread
MIN_GRID_STEPS = 8  # grid points per direction at least, however small the span
GRID_BLOCK = 8  # grid steps per direction solved per batched call
REFINE_SPLIT = 8  # the refinement cuts the bracketing interval into this many parts per round

# One solve's raw outputs: q (8, 7), valid (8,), residual (8, 2), measures (8, 4), reason (8,).
IKArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class IKReason(IntEnum):
    """Why a branch is (not) valid; the values are the kernel's codes."""

    OK = _kernel.REASON_OK
    OUT_OF_REACH = _kernel.REASON_OUT_OF_REACH
    SINGULAR = _kernel.REASON_SINGULAR
    INVALID_INPUT = _kernel.REASON_INVALID_INPUT
    RESIDUAL_TOO_LARGE = _kernel.REASON_RESIDUAL


Reason = IKReason  # the short name controller/cli_kinematics.py uses
_IK_REASONS = tuple(IKReason(code) for code in range(len(IKReason)))


class SelectionReason(Enum):
    """The outcome of choosing one joint vector (for a controller to log and act on)."""

    OK = "ok"
    NO_SOLUTION_OUT_OF_REACH = "no solution: target out of reach at this θ2"
    LOCKED_JOINT_SINGULAR = "the locked-θ2 method is singular (or within the margin) here"
    JOINT_LIMITS = "every valid branch violates a joint limit"
    JUMP_TOO_LARGE = "every branch within limits jumps more than the tolerance from the seed"
    INVALID_INPUT = "invalid input: non-finite or non-orthonormal pose, θ2 or seed"
    RESIDUAL_TOO_LARGE = "the closed form did not reproduce the pose (numerical failure)"


@dataclass(frozen=True, slots=True)
class SingularityMeasures:
    """The four quantities whose zeros make the locked-θ2 method singular (SPEC §2)."""

    cos_theta2: float
    cos_theta6: float  # signed: σ·|n × a|
    sin_theta4: float  # signed, as θ4
    theta1_separation: float  # rad, angle between the two θ1 roots, in [0, π]

    def smallest(self) -> float:
        """min |measure|: NaN when a measure is undefined for the branch."""
        values = (self.cos_theta2, self.cos_theta6, self.sin_theta4, self.theta1_separation)
        return float(np.min(np.abs(values)))


@dataclass(frozen=True, slots=True)
class IKBranch:
    """One of the 8 branches; `q` is read-only, NaN where the branch has no solution."""

    index: int
    q: np.ndarray
    valid: bool
    position_residual: float  # m, |p_FK(q) − p|; NaN when not computed
    orientation_residual: float  # rad, angle of R_FK(q)ᵀ·R; NaN when not computed
    singularity: SingularityMeasures  # NaN where undefined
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


@dataclass(frozen=True, slots=True)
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


@dataclass(frozen=True, slots=True)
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


@dataclass(frozen=True, slots=True)
class Selection:
    """The chosen joint vector, or None with the reason nothing was chosen."""

    q: np.ndarray | None
    reason: SelectionReason
    index: int | None = None  # the chosen branch
    distance: float = math.inf  # rad, L∞ distance from the seed

    @property
    def ok(self) -> bool:
        return self.reason is SelectionReason.OK


@dataclass(frozen=True, slots=True)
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


def is_kernel_pose(pose: object) -> bool:
    """True when `pose` goes to the kernels as it is (no conversion, no copy)."""
    return (
        type(pose) is np.ndarray
        and pose.dtype == np.float64
        and pose.shape == (4, 4)
        and pose.flags.c_contiguous
        and pose.flags.writeable
    )


def as_kernel_pose(pose: np.ndarray) -> np.ndarray:
    """A writable C-contiguous float64 (4, 4) array: the one type the kernel is compiled for."""
    if is_kernel_pose(pose):
        return pose
    array = np.array(pose, dtype=np.float64, order="C")
    if array.shape != (4, 4):
        raise ValueError(f"pose: expected shape (4, 4), got {array.shape}")
    return array


# The scalar kernel's work array: one is enough, as the kernel holds the GIL while it runs.
_SCRATCH = np.empty(_kernel.SCRATCH_SHAPE)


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
    _kernel.solve_pose(as_kernel_pose(pose), float(theta2), model, *out, _SCRATCH)
    return out


def solve_ik(arm: ArmModel, pose: np.ndarray, theta2: float) -> IKSolution:
    """All 8 branches of the locked-θ2 IK for `pose` (4×4, base frame) at `theta2` (rad)."""
    pose = as_kernel_pose(pose)
    q, valid, residual, measures, reason = solve_ik_arrays(arm, pose, theta2)
    q.setflags(write=False)
    # Python floats in bulk (tolist) rather than one numpy scalar conversion per field.
    valid_list, residual_list = valid.tolist(), residual.tolist()
    measure_list, reason_list = measures.tolist(), reason.tolist()
    branches = tuple(
        IKBranch(
            b,
            q[b],
            valid_list[b],
            residual_list[b][0],
            residual_list[b][1],
            SingularityMeasures(*measure_list[b]),
            _IK_REASONS[reason_list[b]],
        )
        for b in range(BRANCH_COUNT)
    )
    frozen_pose = pose.copy()
    frozen_pose.setflags(write=False)
    return IKSolution(branches=branches, theta2=float(theta2), pose=frozen_pose)


def solve_ik_batch(
    arm: ArmModel,
    poses: np.ndarray,
    theta2: float | np.ndarray,
    out: IKBatch | None = None,
) -> IKBatch:
    """The locked-θ2 IK for N poses (N, 4, 4) at θ2 (scalar or (N,)), in parallel.

    Runs the same scalar kernel per pose, so each row equals `solve_ik_arrays` bit for bit;
    threads only from PARALLEL_MIN_POSES poses on. `out` (an earlier result for the same N)
    is overwritten and returned instead of allocating ~850 bytes per pose afresh.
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
    if out is None:
        out = IKBatch(*_empty_outputs((count,)), theta2=np.empty(count))
    elif out.q.shape != (count, BRANCH_COUNT, JOINT_COUNT):
        raise ValueError(f"out: holds {out.q.shape[0]} poses, not {count}")
    out.theta2[:] = theta2_array
    kernel = _kernel.solve_poses if count >= PARALLEL_MIN_POSES else _kernel.solve_poses_serial
    kernel(poses, out.theta2, model, out.q, out.valid, out.residual, out.measures, out.reason)
    return out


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
    return _kernel_array(array)


def _kernel_array(array: np.ndarray) -> np.ndarray:
    """`array` itself when the kernels are compiled for it (C-contiguous, writable), else a
    copy: another layout would make numba compile a new specialisation mid-run."""
    if array.flags.c_contiguous and array.flags.writeable:
        return array
    return np.array(array, order="C")


def _limits(arm: ArmModel, jump: np.ndarray | None) -> np.ndarray:
    """The kernel's (3, 7) rows: lower limit, upper limit, jump tolerance (inf: none).

    An infinite tolerance is the same as none: every valid branch maps to finite angles.
    """
    limits = np.empty((3, JOINT_COUNT))
    limits[_kernel.LIMIT_LOWER] = arm.lower_limit
    limits[_kernel.LIMIT_UPPER] = arm.upper_limit
    limits[_kernel.LIMIT_JUMP] = math.inf if jump is None else jump
    return limits


def nearest_equivalents(
    q: np.ndarray, seed: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the angle q + 2πk nearest `seed` within [lower, upper] (± LIMIT_SLACK).

    Returns (mapped q, fits): `fits` (q.shape[:-1]) is False where some joint has no
    equivalent inside its limits. The distance to the seed is convex in k, so clamping the
    unconstrained nearest k to the feasible range gives the constrained nearest one. (The
    selection kernels' own rule, `ik_kernel.nearest_equivalent`, broadcast over arrays.)
    """
    arrays = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (q, seed, lower, upper))
    )
    flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
    mapped = np.empty(flat[0].shape)
    fits = np.empty(flat[0].shape, dtype=np.bool_)
    with np.errstate(invalid="ignore"):  # NaN or inf angles (pure Python only)
        _kernel.nearest_equivalents_flat(*flat, mapped, fits)
    shape = arrays[0].shape
    return mapped.reshape(shape), np.all(fits.reshape(shape), axis=-1)


# The kernel's SELECT_* codes as reasons (a non-finite seed is invalid input).
_SELECTION_REASONS = {
    _kernel.SELECT_OK: SelectionReason.OK,
    _kernel.SELECT_OUT_OF_REACH: SelectionReason.NO_SOLUTION_OUT_OF_REACH,
    _kernel.SELECT_SINGULAR: SelectionReason.LOCKED_JOINT_SINGULAR,
    _kernel.SELECT_JOINT_LIMITS: SelectionReason.JOINT_LIMITS,
    _kernel.SELECT_JUMP: SelectionReason.JUMP_TOO_LARGE,
    _kernel.SELECT_INVALID_INPUT: SelectionReason.INVALID_INPUT,
    _kernel.SELECT_RESIDUAL: SelectionReason.RESIDUAL_TOO_LARGE,
    _kernel.SELECT_INVALID_SEED: SelectionReason.INVALID_INPUT,
}
_SELECTION_BY_CODE = tuple(_SELECTION_REASONS[code] for code in range(len(_SELECTION_REASONS)))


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
    """`select_branch` for M solutions at once: q (M, 8, 7), valid and reason (M, 8),
    measures (M, 8, 4); the rules are `ik_kernel.choose_branch`'s."""
    count = q.shape[0]
    branch = np.empty(count, dtype=np.int64)
    mapped = np.empty((count, JOINT_COUNT))
    distance = np.empty(count)
    outcome = np.empty(count, dtype=np.int64)
    _kernel.choose_branches(
        q, valid, measures, reason, seed, _limits(arm, jump), float(margin),
        branch, mapped, distance, outcome,
    )  # fmt: skip
    return _Choice(
        branch=branch,
        q=mapped,
        distance=distance,
        reason=[_SELECTION_BY_CODE[code] for code in outcome.tolist()],
    )


def _selection(choice: _Choice, m: int = 0) -> Selection:
    if choice.branch[m] < 0:
        return Selection(q=None, reason=choice.reason[m])
    q = choice.q[m].copy()
    q.setflags(write=False)
    return Selection(
        q=q,
        reason=SelectionReason.OK,
        index=int(choice.branch[m]),
        distance=float(choice.distance[m]),
    )


def _chosen(branch: int, distance: float, code: int, mapped: np.ndarray) -> Selection:
    """A `Selection` from `choose_branch`'s answer; `mapped` becomes its (read-only) q."""
    if branch < 0:
        return Selection(q=None, reason=_SELECTION_BY_CODE[code])
    mapped.setflags(write=False)
    return Selection(q=mapped, reason=SelectionReason.OK, index=int(branch),
                     distance=float(distance))  # fmt: skip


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
    branches = solution.branches
    q = np.stack([b.q for b in branches])
    valid = np.array([b.valid for b in branches])
    measures = np.array(
        [
            [m.cos_theta2, m.cos_theta6, m.sin_theta4, m.theta1_separation]
            for m in (b.singularity for b in branches)
        ]
    )
    reason = np.array([int(b.reason) for b in branches], dtype=np.int8)
    mapped = np.empty(JOINT_COUNT)
    answer = _kernel.choose_branch(
        q, valid, measures, reason, seed_array, _limits(arm, jump), float(singularity_margin),
        mapped,
    )  # fmt: skip
    return _chosen(*answer, mapped)


def _select_raw(
    arm: ArmModel,
    raw: IKArrays,
    seed: np.ndarray,
    jump: np.ndarray | None,
    margin: float,
) -> Selection:
    q, valid, _residual, measures, reason = raw
    mapped = np.empty(JOINT_COUNT)
    answer = _kernel.choose_branch(
        q, valid, measures, reason, seed, _limits(arm, jump), float(margin), mapped
    )
    return _chosen(*answer, mapped)


class BranchSelector:
    """The locked-θ2 solve and `select_branch` in one kernel call, for one arm and one jump
    tolerance: the packed model, the limits and the solve's arrays are kept between calls.

    `select(pose, seed)` equals `select_branch(arm, solve_ik(arm, pose, seed[1]), seed,
    jump_tolerance, singularity_margin=…)`, bit for bit; `choose` is the same without the
    `Selection` (the controller's per-cycle call). Raises ValueError when the closed form
    does not apply to the arm, or for a negative jump tolerance.
    """

    def __init__(self, arm: ArmModel, jump_tolerance: float | np.ndarray | None = None) -> None:
        self.arm = arm
        self._model = packed_model(arm)
        self._limits = _limits(arm, _jump_array(jump_tolerance))
        self._raw = _empty_outputs()

    def choose(
        self, pose: np.ndarray, seed: np.ndarray, singularity_margin: float, out: np.ndarray
    ) -> tuple[int, float, SelectionReason]:
        """(branch or −1, L∞ distance, reason), the chosen q written into `out` (7,).

        No conversions: pose a writable C-contiguous float64 (4, 4) (`is_kernel_pose` says),
        seed and out writable C-contiguous float64 (7,); a non-finite seed is invalid input.
        """
        branch, distance, code = _kernel.solve_and_choose(
            pose, self._model, seed, self._limits, singularity_margin, *self._raw, _SCRATCH, out
        )
        return branch, distance, _SELECTION_BY_CODE[code]

    def select(self, pose: np.ndarray, seed: np.ndarray, *,
               singularity_margin: float = 0.0) -> Selection:  # fmt: skip
        """The chosen branch for `pose` (4×4) with θ2 locked at seed[1] (module docstring)."""
        pose = as_kernel_pose(pose)
        seed_array = _seed_array(seed)
        mapped = np.empty(JOINT_COUNT)
        branch, distance, code = _kernel.solve_and_choose(
            pose, self._model, seed_array, self._limits, float(singularity_margin), *self._raw,
            _SCRATCH, mapped,
        )  # fmt: skip
        return _chosen(branch, distance, code, mapped)


def solve_and_select(
    arm: ArmModel,
    pose: np.ndarray,
    seed: np.ndarray,
    jump_tolerance: float | np.ndarray | None = None,
    *,
    singularity_margin: float = 0.0,
) -> Selection:
    """`select_branch(arm, solve_ik(arm, pose, seed[1]), seed, …)` in one kernel call, without
    the IKSolution (`BranchSelector` keeps the arrays between calls). Wrong shapes and a bad
    arm raise ValueError in the same order as there: pose, arm, seed, jump tolerance."""
    pose = as_kernel_pose(pose)
    packed_model(arm)
    _seed_array(seed)
    selector = BranchSelector(arm, jump_tolerance)
    return selector.select(pose, seed, singularity_margin=singularity_margin)


# --- θ2 search ----------------------------------------------------------------------------


def _evaluate(
    arm: ArmModel,
    pose: np.ndarray,
    theta2: np.ndarray,
    seed: np.ndarray,
    jump: np.ndarray | None,
    margin: float,
) -> _Choice:
    """Solve and select at several θ2 values in one batched call."""
    batch = solve_ik_batch(arm, np.broadcast_to(pose, (theta2.size, 4, 4)), theta2)
    return _choose(arm, batch.q, batch.valid, batch.measures, batch.reason, seed, jump, margin)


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
    """IK with θ2 locked at seed[1]; if that fails, the nearest θ2 that works (module docstring).

    The grid is solved outward in blocks of GRID_BLOCK steps per direction, stopping at the
    first block with an accepted point; the refinement splits the bracketing interval into
    REFINE_SPLIT parts per round (one batched call for both directions), i.e. a bisection
    that takes log_8 instead of log_2 rounds.
    """
    if not (step > 0 and max_span >= 0 and resolution > 0 and singularity_margin >= 0):
        raise ValueError("step and resolution must be > 0, max_span and singularity_margin >= 0")
    seed_array = _seed_array(seed)
    jump = _jump_array(jump_tolerance)
    pose = as_kernel_pose(pose)
    if not np.all(np.isfinite(seed_array)):
        invalid = Selection(q=None, reason=SelectionReason.INVALID_INPUT)
        return Theta2SearchResult(invalid, float(seed_array[1]), invalid.reason, False, 0)
    theta2_now = float(seed_array[1])
    locked = _select_raw(arm, solve_ik_arrays(arm, pose, theta2_now), seed_array, jump, 0.0)
    if locked.ok or locked.reason is SelectionReason.INVALID_INPUT:
        return Theta2SearchResult(locked, theta2_now, locked.reason, False, 1)

    span = float(max_span) if jump is None else min(float(max_span), float(jump[1]))
    evaluations = 1
    if span <= 0.0:
        return Theta2SearchResult(locked, theta2_now, locked.reason, False, evaluations)
    grid_step = min(float(step), span / MIN_GRID_STEPS)
    count = math.floor(span / grid_step + 1e-9)
    low = arm.lower_limit[1] - LIMIT_SLACK - theta2_now
    high = arm.upper_limit[1] + LIMIT_SLACK - theta2_now

    # 1) The grid, outward: offsets ±k·h, nearest first.
    brackets: list[tuple[float, float, Selection]] = []  # (bad offset, good offset, good)
    for first in range(1, count + 1, GRID_BLOCK):
        ks = np.arange(first, min(first + GRID_BLOCK, count + 1))
        offsets = np.concatenate([ks * grid_step, -ks * grid_step])
        offsets = offsets[(offsets >= low) & (offsets <= high)]
        if offsets.size == 0:
            break
        choice = _evaluate(arm, pose, theta2_now + offsets, seed_array, jump, singularity_margin)
        evaluations += offsets.size
        accepted = choice.branch >= 0
        if accepted.any():
            nearest = np.min(np.abs(offsets[accepted]))
            for index in np.flatnonzero(accepted & (np.abs(offsets) <= nearest + 1e-12)):
                good = float(offsets[index])
                bad = good - math.copysign(grid_step, good)
                brackets.append((bad, good, _selection(choice, index)))
            break
    if not brackets:
        return Theta2SearchResult(locked, theta2_now, locked.reason, True, evaluations)

    # 2) Refinement: the bad end is rejected (a nearer grid point, or the locked θ2), the
    # good end accepted; keep the accepted point nearest the bad end each round.
    fractions = np.arange(1, REFINE_SPLIT) / REFINE_SPLIT
    while max(abs(good - bad) for bad, good, _ in brackets) > resolution:
        points = np.concatenate([bad + (good - bad) * fractions for bad, good, _ in brackets])
        choice = _evaluate(arm, pose, theta2_now + points, seed_array, jump, singularity_margin)
        evaluations += points.size
        refined = []
        for b, (bad, good, selection) in enumerate(brackets):
            part = slice(b * fractions.size, (b + 1) * fractions.size)
            hits = np.flatnonzero(choice.branch[part] >= 0)
            if hits.size:
                j = int(hits[0])
                new_bad = bad if j == 0 else float(points[part][j - 1])
                index = b * fractions.size + j
                refined.append((new_bad, float(points[index]), _selection(choice, index)))
            else:
                refined.append((float(points[part][-1]), good, selection))
        brackets = refined
    _, good, selection = min(brackets, key=lambda item: (abs(item[1]), item[2].distance))
    assert selection.q is not None
    return Theta2SearchResult(selection, float(selection.q[1]), locked.reason, True, evaluations)
