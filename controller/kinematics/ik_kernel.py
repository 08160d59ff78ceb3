"""Numba kernels of the locked-θ2 closed-form inverse kinematics (SPEC §2, corrected).

One scalar kernel, `solve_pose`, solves all 8 branches for one pose and a given θ2 and
writes into caller-owned arrays; the batched kernel `solve_poses` runs that same function
per pose under `prange` (and `solve_poses_serial` in a plain loop, for small batches), so a
batched result is bit-for-bit the scalar result. Everything here is plain numba-subset
Python: with NUMBA_DISABLE_JIT=1 it runs unchanged (and slowly) as ordinary Python, which
is why every division, square root, floor and arccos is guarded by hand (pure Python
raises where compiled code would return NaN).

The arm enters only as a packed float64 vector (`MODEL_*` layout below, built by
`controller.kinematics.ik.packed_model`): the named lengths for the closed form and the DH
table for the forward-kinematics check, never numbers written into this file.

Branch numbering: b = 4·i1 + 2·iw + ie with
  i1 = 0: θ1 = atan2(B, A) + arccos(C/√(A²+B²)),  i1 = 1: … − arccos(…)   (shoulder)
  iw = 0: σ = +1 (cos θ6 > 0),                    iw = 1: σ = −1          (wrist)
  ie = 0: θ4 = +arccos(cos θ4),                   ie = 1: θ4 = −arccos(…) (elbow)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

BRANCH_COUNT = 8
JOINT_COUNT = 7

# Reason codes, one per branch (mirrored by controller.kinematics.ik.IKReason).
REASON_OK = 0
REASON_OUT_OF_REACH = 1  # |C| > √(A²+B²) or |cos θ4| > 1 (beyond REACH_SLACK)
REASON_SINGULAR = 2  # a measure below SINGULARITY_TOL, or A²+B² ≈ 0
REASON_INVALID_INPUT = 3  # NaN/inf, non-orthonormal rotation, bad bottom row, |θ2| > THETA2_MAX
REASON_RESIDUAL = 4  # non-finite result or FK residual above tolerance (should not happen)

# Singularity measures, one column each in the (8, 4) measures array.
MEASURE_COS_THETA2 = 0
MEASURE_COS_THETA6 = 1
MEASURE_SIN_THETA4 = 2
MEASURE_THETA1_SEPARATION = 3  # angle between the two θ1 roots, in [0, π]
MEASURE_COUNT = 4

# Tolerances (derivations in docs/kinematics.md).
POSITION_TOL = 1e-9  # m: FK(q) of a valid branch is this close to the target
ORIENTATION_TOL = 1e-9  # rad
ORTHONORMAL_TOL = 1e-10  # max |RᵀR − I| entry, and |bottom row − (0,0,0,1)|
DET_TOL = 1e-9  # |det R − 1|
SINGULARITY_TOL = 1e-6  # |cos θ2|, |cos θ6|, |sin θ4|, θ1 separation (rad); ρ / (L1+L2)
REACH_SLACK = 1e-12  # |C/ρ| or |cos θ4| up to 1 + this is clipped to 1, not out of reach
THETA2_MAX = 1e4  # rad: |θ2| beyond this is invalid input (its 2π-equivalents lose precision)

# Packed model layout (float64 vector).
MODEL_D1 = 0
MODEL_D2 = 1
MODEL_D3 = 2
MODEL_D4 = 3
MODEL_D5 = 4
MODEL_D6 = 5
MODEL_DT = 6
MODEL_L1 = 7
MODEL_L2 = 8
MODEL_BASE = 9  # 3 entries: ΔP
MODEL_DH = 12  # 7 rows of (offset, d, a, cos α, sin α)
MODEL_DH_WIDTH = 5
MODEL_SIZE = MODEL_DH + JOINT_COUNT * MODEL_DH_WIDTH

# The only relaxation of IEEE semantics: a·b + c may be fused into one FMA (one rounding
# instead of two, so never less accurate; NaN, inf and signed zeros keep their meaning).
# About 12 % faster here; every error bound in docs/kinematics.md still holds.
_FMA = {"contract"}

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI


@njit(cache=True, inline="always", fastmath=_FMA)
def _wrap(angle: float) -> float:
    """The equivalent angle in [−π, π) (to rounding); NaN/inf pass through.

    angle − 2π·⌊(angle + π)/2π⌋ without branches on the value (a data-dependent loop
    mispredicts); the guard exists because math.floor raises on NaN in pure Python.
    """
    if not math.isfinite(angle):
        return angle
    return angle - _TWO_PI * math.floor((angle + _PI) * _INV_TWO_PI)


# Taylor coefficients of sin and cos (±1/k!). On the reduced range |r| ≤ π/4 the first
# omitted terms, r¹⁹/19! and r¹⁸/18!, are below 1e-18: the polynomials are exact to rounding.
_S3, _S5, _S7, _S9 = -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0
_S11, _S13 = -1.0 / 39916800.0, 1.0 / 6227020800.0
_S15, _S17 = -1.0 / 1307674368000.0, 1.0 / 355687428096000.0
_C4, _C6, _C8, _C10 = 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0
_C12, _C14 = 1.0 / 479001600.0, -1.0 / 87178291200.0
_C16 = 1.0 / 20922789888000.0
# π/2 split in three parts (Cody–Waite): _PIO2_HI has 33 significant bits, so k·_PIO2_HI
# is exact for |k| < 2²⁰; the parts sum to π/2 within 1e-40.
_PIO2_HI = 1.5707963267341256
_PIO2_MID = 6.077100506506192e-11
_PIO2_LO = 3.5215598651832e-27
_TWO_OVER_PI = 2.0 / math.pi
_SINCOS_MAX = 1.0e5  # beyond this, hand over to libm


@njit(cache=True, inline="always", fastmath=_FMA)
def _sincos_core(x: float) -> tuple[float, float]:
    """(sin x, cos x) for |x| ≤ _SINCOS_MAX, to ~1 ulp, with no call and no branch.

    Branch-free (the quadrant is picked by select and sign) so that a loop of it
    vectorises, and the polynomials in Estrin form to shorten the dependency chain.
    """
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_HI) - k * _PIO2_MID) - k * _PIO2_LO
    r2 = r * r
    r4 = r2 * r2
    r8 = r4 * r4
    sin_poly = (_S3 + _S5 * r2) + r4 * (_S7 + _S9 * r2) + r8 * (
        (_S11 + _S13 * r2) + r4 * (_S15 + _S17 * r2)
    )
    cos_poly = (_C4 + _C6 * r2) + r4 * (_C8 + _C10 * r2) + r8 * (
        (_C12 + _C14 * r2) + r4 * _C16
    )
    sin_r = r + (r * r2) * sin_poly
    cos_r = (1.0 - 0.5 * r2) + r4 * cos_poly
    quadrant = int(k) & 3
    # quadrant 0: (s, c), 1: (c, −s), 2: (−s, −c), 3: (−c, s)
    swap = (quadrant & 1) == 1
    sin_sign = 1.0 - 2.0 * ((quadrant >> 1) & 1)
    cos_sign = 1.0 - 2.0 * (((quadrant + 1) >> 1) & 1)
    return sin_sign * (cos_r if swap else sin_r), cos_sign * (sin_r if swap else cos_r)


@njit(cache=True, inline="always", fastmath=_FMA)
def _sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) to ~1 ulp; libm beyond |x| > _SINCOS_MAX and for NaN/inf.

    libm's sin and cos were most of the batched kernel's time (tests/test_ik.py checks
    this one against math.sin and math.cos).
    """
    if not abs(x) <= _SINCOS_MAX:  # also NaN and inf
        return math.sin(x), math.cos(x)
    return _sincos_core(x)


@njit(cache=True, inline="always", fastmath=_FMA)
def _sincos_array(x, sine, cosine) -> None:
    """_sincos_core over a 1-D array; LLVM vectorises the loop (4 angles per instruction
    with AVX2), several times faster than one call per angle. Needs |x| ≤ _SINCOS_MAX."""
    for i in range(x.shape[0]):
        sine[i], cosine[i] = _sincos_core(x[i])


# atan2 by reduction to |u| ≤ tan(π/32) around five centres (0, π/16, π/8, 3π/16, π/4 in
# angle; tan of each as a double, its exact arctangent from libm at import) and the series
# atan u = u − u³/3 + … − u¹⁵/15, whose first omitted term u¹⁷/17 is below 5e-18·|u|.
_ATAN_T1 = math.tan(_PI / 16.0)
_ATAN_T2 = math.tan(_PI / 8.0)
_ATAN_T3 = math.tan(3.0 * _PI / 16.0)
_ATAN_C1 = math.atan(_ATAN_T1)
_ATAN_C2 = math.atan(_ATAN_T2)
_ATAN_C3 = math.atan(_ATAN_T3)
_ATAN_C4 = math.atan(1.0)
_ATAN_B1 = math.tan(_PI / 32.0)  # interval bounds on num/den
_ATAN_B2 = math.tan(3.0 * _PI / 32.0)
_ATAN_B3 = math.tan(5.0 * _PI / 32.0)
_ATAN_B4 = math.tan(7.0 * _PI / 32.0)
_PIO2 = 0.5 * math.pi


@njit(cache=True, inline="always", fastmath=_FMA)
def _atan2(y: float, x: float) -> float:
    """atan2(y, x) to ~1 ulp, branch-free on the hot path: about twice libm's throughput here.

    One division does both the octant ratio and the shift to the nearest centre:
    atan(n/d) = c_k + atan((n − t_k·d)/(d + t_k·n)). Zeros, NaN, inf and extreme
    magnitudes go to libm. Tested against math.atan2 in tests/test_ik.py.
    """
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    num = ax if swap else ay
    den = ay if swap else ax
    if not (1e-300 <= den <= 1e300):
        # zero/zero, NaN, inf, or magnitudes where den + t·num could overflow or
        # subnormals lose bits: rare here, exact in libm.
        return math.atan2(y, x)
    above1 = num > den * _ATAN_B1
    above2 = num > den * _ATAN_B2
    above3 = num > den * _ATAN_B3
    above4 = num > den * _ATAN_B4
    # Nested selects (compiled to blends, no jumps) pick the centre.
    tk = 1.0 if above4 else (_ATAN_T3 if above3 else (_ATAN_T2 if above2 else (
        _ATAN_T1 if above1 else 0.0)))  # fmt: skip
    ck = _ATAN_C4 if above4 else (_ATAN_C3 if above3 else (_ATAN_C2 if above2 else (
        _ATAN_C1 if above1 else 0.0)))  # fmt: skip
    u = (num - tk * den) / (den + tk * num)
    u2 = u * u
    u4 = u2 * u2
    u8 = u4 * u4
    poly = (
        (-1.0 / 3.0 + u2 / 5.0)
        + u4 * (-1.0 / 7.0 + u2 / 9.0)
        + u8 * ((-1.0 / 11.0 + u2 / 13.0) + u4 * (-1.0 / 15.0))
    )
    angle = ck + (u + (u * u2) * poly)
    angle = _PIO2 - angle if swap else angle
    angle = _PI - angle if x < 0.0 else angle
    return math.copysign(angle, y)


@njit(cache=True, inline="always", fastmath=_FMA)
def _acos(x: float) -> float:
    """arccos for x in [−1, 1] as atan2(√((1−x)(1+x)), x): accurate near ±1, and fast."""
    return _atan2(math.sqrt((1.0 - x) * (1.0 + x)), x)


@njit(cache=True, inline="always", fastmath=_FMA)
def _clip_unit(x: float) -> float:
    """Clip to [−1, 1]; NaN stays NaN (min/max would not agree between numba and Python)."""
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@njit(cache=True, fastmath=_FMA)
def pose_is_valid(pose) -> bool:
    """Finite, bottom row (0, 0, 0, 1), RᵀR ≈ I and det R ≈ +1 within the stated tolerances.

    Every test is written `value <= tolerance`, which NaN fails and which inf fails through
    the products it enters, so no separate finiteness loop is needed.
    """
    tol = ORTHONORMAL_TOL
    if not (math.isfinite(pose[0, 3]) and math.isfinite(pose[1, 3]) and math.isfinite(pose[2, 3])):
        return False
    if not (
        abs(pose[3, 0]) <= tol
        and abs(pose[3, 1]) <= tol
        and abs(pose[3, 2]) <= tol
        and abs(pose[3, 3] - 1.0) <= tol
    ):
        return False
    for i in range(3):
        for j in range(i + 1):
            dot = pose[0, i] * pose[0, j] + pose[1, i] * pose[1, j] + pose[2, i] * pose[2, j]
            if i == j:
                dot -= 1.0
            if not abs(dot) <= tol:
                return False
    det = (
        pose[0, 0] * (pose[1, 1] * pose[2, 2] - pose[2, 1] * pose[1, 2])
        - pose[0, 1] * (pose[1, 0] * pose[2, 2] - pose[2, 0] * pose[1, 2])
        + pose[0, 2] * (pose[1, 0] * pose[2, 1] - pose[2, 0] * pose[1, 1])
    )
    return abs(det - 1.0) <= DET_TOL


# A rigid frame travels as a 12-tuple (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz):
# scalars in registers, no heap arrays inside the kernel.
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@njit(cache=True, inline="always", fastmath=_FMA)
def _dh_step(f, st, ct, model, joint):
    """f·A_joint with A = Rz(t)·Tz(d)·Tx(a)·Rx(α), t = θ + offset, given st, ct = sin t, cos t."""
    row = MODEL_DH + MODEL_DH_WIDTH * joint
    d = model[row + 1]
    a = model[row + 2]
    ca = model[row + 3]
    sa = model[row + 4]
    r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz = f
    # p += R·(a·ct, a·st, d);  R = R·[[ct, −st·ca, st·sa], [st, ct·ca, −ct·sa], [0, sa, ca]]
    return (
        r00 * ct + r01 * st,
        (r01 * ct - r00 * st) * ca + r02 * sa,
        (r00 * st - r01 * ct) * sa + r02 * ca,
        r10 * ct + r11 * st,
        (r11 * ct - r10 * st) * ca + r12 * sa,
        (r10 * st - r11 * ct) * sa + r12 * ca,
        r20 * ct + r21 * st,
        (r21 * ct - r20 * st) * ca + r22 * sa,
        (r20 * st - r21 * ct) * sa + r22 * ca,
        px + r00 * (a * ct) + r01 * (a * st) + r02 * d,
        py + r10 * (a * ct) + r11 * (a * st) + r12 * d,
        pz + r20 * (a * ct) + r21 * (a * st) + r22 * d,
    )


@njit(cache=True, inline="always", fastmath=_FMA)
def _compose(f, g):
    """The rigid product f·g."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22, fx, fy, fz = f
    g00, g01, g02, g10, g11, g12, g20, g21, g22, gx, gy, gz = g
    return (
        f00 * g00 + f01 * g10 + f02 * g20,
        f00 * g01 + f01 * g11 + f02 * g21,
        f00 * g02 + f01 * g12 + f02 * g22,
        f10 * g00 + f11 * g10 + f12 * g20,
        f10 * g01 + f11 * g11 + f12 * g21,
        f10 * g02 + f11 * g12 + f12 * g22,
        f20 * g00 + f21 * g10 + f22 * g20,
        f20 * g01 + f21 * g11 + f22 * g21,
        f20 * g02 + f21 * g12 + f22 * g22,
        fx + f00 * gx + f01 * gy + f02 * gz,
        fy + f10 * gx + f11 * gy + f12 * gz,
        fz + f20 * gx + f21 * gy + f22 * gz,
    )


@njit(cache=True, inline="always", fastmath=_FMA)
def _base_frame(model):
    """T_10: the base translation ΔP."""
    return (
        1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
        model[MODEL_BASE], model[MODEL_BASE + 1], model[MODEL_BASE + 2],
    )  # fmt: skip


@njit(cache=True, inline="always", fastmath=_FMA)
def _frame_residual(f, pose) -> tuple[float, float]:
    """Position (m) and rotation angle (rad) between the frame f and the target pose."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz = f
    ex = px - pose[0, 3]
    ey = py - pose[1, 3]
    ez = pz - pose[2, 3]
    position = math.sqrt(ex * ex + ey * ey + ez * ez)
    # M = R_fkᵀ·R_target; the angle from its skew part and trace (as pose.pose_error).
    m00 = r00 * pose[0, 0] + r10 * pose[1, 0] + r20 * pose[2, 0]
    m11 = r01 * pose[0, 1] + r11 * pose[1, 1] + r21 * pose[2, 1]
    m22 = r02 * pose[0, 2] + r12 * pose[1, 2] + r22 * pose[2, 2]
    m01 = r00 * pose[0, 1] + r10 * pose[1, 1] + r20 * pose[2, 1]
    m10 = r01 * pose[0, 0] + r11 * pose[1, 0] + r21 * pose[2, 0]
    m02 = r00 * pose[0, 2] + r10 * pose[1, 2] + r20 * pose[2, 2]
    m20 = r02 * pose[0, 0] + r12 * pose[1, 0] + r22 * pose[2, 0]
    m12 = r01 * pose[0, 2] + r11 * pose[1, 2] + r21 * pose[2, 2]
    m21 = r02 * pose[0, 1] + r12 * pose[1, 1] + r22 * pose[2, 1]
    sx = m21 - m12
    sy = m02 - m20
    sz = m10 - m01
    sine = 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)
    cosine = 0.5 * (m00 + m11 + m22 - 1.0)
    if cosine > 0.0 and sine < 1e-4:
        # atan2(s, c) = asin(s) here; the series is exact to rounding below 1e-4 and
        # saves an atan2 on every valid branch (the hot path).
        return position, sine + sine * sine * sine / 6.0
    return position, math.atan2(sine, cosine)


@njit(cache=True, fastmath=_FMA)
def fk_frame(q_row, model):
    """FK of one joint vector as a 12-tuple frame: T_10·A_1·…·A_7, a plain loop over the rows."""
    f = _base_frame(model)
    for joint in range(JOINT_COUNT):
        st, ct = _sincos(q_row[joint] + model[MODEL_DH + MODEL_DH_WIDTH * joint])
        f = _dh_step(f, st, ct, model, joint)
    return f


@njit(cache=True, fastmath=_FMA)
def fk_residual(q_row, model, pose) -> tuple[float, float]:
    """Position (m) and rotation (rad) distance between FK(q_row) and `pose`."""
    return _frame_residual(fk_frame(q_row, model), pose)


@njit(cache=True, fastmath=_FMA)
def _fill_reason(reason, code: int) -> None:
    for b in range(BRANCH_COUNT):
        reason[b] = code


@njit(cache=True, fastmath=_FMA)
def solve_pose(pose, theta2, model, q, valid, residual, measures, reason, scratch) -> None:
    """All 8 branches of the locked-θ2 IK for one pose (4, 4) and θ2 (rad).

    Outputs (overwritten): q (8, 7) rad, NaN where a branch has no value; valid (8,) bool;
    residual (8, 2) FK position (m) / orientation (rad) residual, NaN when not computed;
    measures (8, 4) cos θ2, cos θ6, sin θ4, θ1 separation, NaN where undefined;
    reason (8,) REASON_* code. scratch: a (3, 56) float64 work array (contents ignored;
    passed in so that no call allocates). Never raises for any float input.
    """
    nan = math.nan
    for b in range(BRANCH_COUNT):
        valid[b] = False
        reason[b] = REASON_OK
        residual[b, 0] = nan
        residual[b, 1] = nan
        for j in range(JOINT_COUNT):
            q[b, j] = nan
        for k in range(MEASURE_COUNT):
            measures[b, k] = nan

    if not abs(theta2) <= THETA2_MAX or not pose_is_valid(pose):  # also NaN
        _fill_reason(reason, REASON_INVALID_INPUT)
        return

    d1 = model[MODEL_D1]
    d2 = model[MODEL_D2]
    d6 = model[MODEL_D6]
    dT = model[MODEL_DT]
    L1 = model[MODEL_L1]
    L2 = model[MODEL_L2]
    dsum = model[MODEL_D3] + model[MODEL_D4] + model[MODEL_D5]

    # Target relative to the base (ΔP removed). Farther than the sum of all link lengths
    # cannot be reached; exiting here also keeps every later product far from overflow.
    px = pose[0, 3] - model[MODEL_BASE]
    py = pose[1, 3] - model[MODEL_BASE + 1]
    pz = pose[2, 3] - model[MODEL_BASE + 2]
    reach = 0.0
    for i in range(MODEL_D1, MODEL_L2 + 1):
        reach += model[i]
    if px * px + py * py + pz * pz > reach * reach:
        _fill_reason(reason, REASON_OUT_OF_REACH)
        return

    xx, xy, xz = pose[0, 0], pose[1, 0], pose[2, 0]  # tool x axis
    ax, ay, az = pose[0, 2], pose[1, 2], pose[2, 2]  # tool z = roll axis
    wx = px - dT * ax  # wrist point W (correction 2)
    wy = py - dT * ay
    wz = pz - dT * az

    s2, c2 = _sincos(theta2)
    for b in range(BRANCH_COUNT):
        measures[b, MEASURE_COS_THETA2] = c2

    # Shoulder (correction 3): A·cos θ1 + B·sin θ1 = C.
    A = -c2 * wx
    B = -c2 * wy
    C = dsum - s2 * (wz - d1)
    rho = math.hypot(A, B)
    # cos θ2 ≈ 0: the equation degenerates whatever the target; another θ2 is the remedy.
    # ρ ≈ 0 with cos θ2 ≠ 0: the wrist is on the joint-1 axis; no θ1 if C ≠ 0, any θ1 if
    # C = 0 (a shoulder singularity of the arm itself, which no θ2 removes).
    theta2_singular = abs(c2) < SINGULARITY_TOL
    degenerate = theta2_singular or rho < SINGULARITY_TOL * (L1 + L2)
    ratio = C / rho if rho > 0.0 else (0.0 if C == 0.0 else math.inf)
    if not abs(ratio) <= 1.0 + REACH_SLACK:
        _fill_reason(reason, REASON_SINGULAR if theta2_singular else REASON_OUT_OF_REACH)
        return
    ratio = _clip_unit(ratio)
    phi = _atan2(B, A)
    gamma = _acos(ratio)
    separation = 2.0 * gamma
    if separation > _PI:
        separation = _TWO_PI - separation

    # Pass 1: the closed form for all branches. valid[b] is used as "q[b] computed" until
    # pass 2 decides; reason[b] is already SINGULAR where a measure is below the tolerance.
    for i1 in range(2):
        theta1 = _wrap(phi + gamma) if i1 == 0 else _wrap(phi - gamma)
        s1, c1 = _sincos(theta1)
        nx, ny, nz = -c1 * c2, -s1 * c2, s2  # boom-plane normal (correction 1)
        zx, zy = -s1, c1  # joint-2 axis z2 (z component 0) (correction 5)
        mx, my, mz = -nz * zy, nz * zx, nx * zy - ny * zx  # n × z2
        vx = ny * az - nz * ay  # v = n × a (correction 4)
        vy = nz * ax - nx * az
        vz = nx * ay - ny * ax
        vnorm = math.sqrt(vx * vx + vy * vy + vz * vz)
        n_dot_a = nx * ax + ny * ay + nz * az
        for b in range(4 * i1, 4 * i1 + 4):
            measures[b, MEASURE_THETA1_SEPARATION] = separation
            sigma = 1.0 if b - 4 * i1 < 2 else -1.0
            measures[b, MEASURE_COS_THETA6] = sigma * vnorm
        if not vnorm > 0.0:
            # n ∥ a exactly: z6 (and so θ5, θ7) is undefined; nothing more to compute.
            for b in range(4 * i1, 4 * i1 + 4):
                reason[b] = REASON_SINGULAR
            continue
        # σ = +1 angles; σ = −1 flips z6, which turns each atan2(y, x) below into
        # atan2(±y, −x): derived by the identity instead of a second atan2.
        z6x = -vx / vnorm  # joint-6 axis for σ = +1; |v_i| ≤ |v|, so no overflow
        z6y = -vy / vnorm
        z6z = -vz / vnorm
        ux = z6y * az - z6z * ay  # z6 × a
        uy = z6z * ax - z6x * az
        uz = z6x * ay - z6y * ax
        theta6_plus = _atan2(n_dot_a, vnorm)
        theta7_plus = _atan2(xx * z6x + xy * z6y + xz * z6z, xx * ux + xy * uy + xz * uz)
        wrist_plus = _atan2(z6x * mx + z6y * my + z6z * mz, z6x * zx + z6y * zy)
        for iw in range(2):
            base_b = 4 * i1 + 2 * iw
            if iw == 0:
                sigma = 1.0
                theta6 = theta6_plus
                theta7 = theta7_plus
                wrist_angle = wrist_plus
            else:
                sigma = -1.0
                theta6 = (_PI if theta6_plus >= 0.0 else -_PI) - theta6_plus
                theta7 = _wrap(theta7_plus + _PI)
                wrist_angle = _wrap(wrist_plus + _PI)
            # Planar 2R in the boom plane (correction 6): O3 → O6 minus the joint offsets.
            rx = wx - d6 * sigma * z6x - d2 * zx - dsum * nx
            ry = wy - d6 * sigma * z6y - d2 * zy - dsum * ny
            rz = wz - d6 * sigma * z6z - d1 - dsum * nz
            r1 = rx * zx + ry * zy
            r2 = rx * mx + ry * my + rz * mz
            c4 = (r1 * r1 + r2 * r2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
            if not abs(c4) <= 1.0 + REACH_SLACK:
                reason[base_b] = REASON_OUT_OF_REACH
                reason[base_b + 1] = REASON_OUT_OF_REACH
                continue
            c4 = _clip_unit(c4)
            s4_plus = math.sqrt((1.0 - c4) * (1.0 + c4))  # |sin θ4|
            theta4_plus = _atan2(s4_plus, c4)
            elbow = _atan2(r2, r1)
            beta_plus = _atan2(L2 * s4_plus, L1 + L2 * c4)  # odd in s4: −β for −θ4
            singular = (
                degenerate
                or separation < SINGULARITY_TOL
                or vnorm < SINGULARITY_TOL
                or s4_plus < SINGULARITY_TOL
            )
            for ie in range(2):
                b = base_b + ie
                sign = 1.0 if ie == 0 else -1.0
                theta4 = sign * theta4_plus
                theta3 = _wrap(elbow - sign * beta_plus)
                q[b, 0] = theta1
                q[b, 1] = theta2
                q[b, 2] = theta3
                q[b, 3] = theta4
                q[b, 4] = _wrap(wrist_angle - theta3 - theta4)
                q[b, 5] = theta6
                q[b, 6] = theta7
                measures[b, MEASURE_SIN_THETA4] = sign * s4_plus
                valid[b] = True  # computed; pass 2 decides
                if singular:
                    reason[b] = REASON_SINGULAR

    # Pass 2: the residual check, a real FK of the joints as stored in q, from the DH
    # table, sharing nothing with pass 1. sin/cos of every q + offset come from one
    # vectorised loop; the chain is evaluated as (T_10·A1·A2)·A3·A4·A5·(A6·A7), each
    # bracket once for the branches that hold the very same joint values (2 shoulder
    # prefixes, 4 wrist suffixes): memoised, not derived.
    trig = scratch  # rows: angles, sines, cosines
    for b in range(BRANCH_COUNT):
        for j in range(JOINT_COUNT):
            t = q[b, j] + model[MODEL_DH + MODEL_DH_WIDTH * j]
            # Uncomputed (NaN) rows get a harmless 0; |θ2| ≤ THETA2_MAX keeps the rest
            # inside _sincos_array's range.
            trig[0, JOINT_COUNT * b + j] = t if abs(t) <= _SINCOS_MAX else 0.0
    _sincos_array(trig[0], trig[1], trig[2])
    sines = trig[1]
    cosines = trig[2]
    base = _base_frame(model)
    for i1 in range(2):
        lead = -1  # a computed branch of this shoulder root: all of them share θ1, θ2
        for b in range(4 * i1 + 3, 4 * i1 - 1, -1):
            if valid[b]:
                lead = b
        if lead < 0:
            continue
        prefix = base
        for j in range(2):
            k = JOINT_COUNT * lead + j
            prefix = _dh_step(prefix, sines[k], cosines[k], model, j)
        for iw in range(2):
            base_b = 4 * i1 + 2 * iw
            if not (valid[base_b] or valid[base_b + 1]):
                continue
            wrist = _IDENTITY
            for j in range(5, 7):
                k = JOINT_COUNT * base_b + j
                wrist = _dh_step(wrist, sines[k], cosines[k], model, j)
            for b in range(base_b, base_b + 2):
                if not valid[b]:
                    continue
                f = prefix
                for j in range(2, 5):
                    k = JOINT_COUNT * b + j
                    f = _dh_step(f, sines[k], cosines[k], model, j)
                position, rotation = _frame_residual(_compose(f, wrist), pose)
                residual[b, 0] = position
                residual[b, 1] = rotation
                # q·0 is NaN for a NaN or inf entry: one sum tests all without branches
                # (the residual alone would not: pass 2 fed uncomputable angles as 0).
                poison = position * 0.0 + rotation * 0.0
                for j in range(JOINT_COUNT):
                    poison += q[b, j] * 0.0
                finite = poison == 0.0
                if reason[b] == REASON_SINGULAR:
                    valid[b] = False
                elif not finite or not (position <= POSITION_TOL and rotation <= ORIENTATION_TOL):
                    reason[b] = REASON_RESIDUAL
                    valid[b] = False


SCRATCH_SHAPE = (3, BRANCH_COUNT * JOINT_COUNT)
CHUNK = 64  # poses per work item of the batched kernels: one scratch array each


@njit(cache=True, parallel=True, fastmath=_FMA)
def solve_poses(poses, theta2, model, q, valid, residual, measures, reason) -> None:
    """`solve_pose` for each of N poses (N, 4, 4) with θ2 (N,), in parallel threads."""
    count = poses.shape[0]
    for chunk in prange((count + CHUNK - 1) // CHUNK):
        scratch = np.empty(SCRATCH_SHAPE)
        for i in range(chunk * CHUNK, min(count, (chunk + 1) * CHUNK)):
            solve_pose(
                poses[i], theta2[i], model, q[i], valid[i], residual[i], measures[i], reason[i],
                scratch,
            )  # fmt: skip


@njit(cache=True, fastmath=_FMA)
def solve_poses_serial(poses, theta2, model, q, valid, residual, measures, reason) -> None:
    """`solve_poses` in the calling thread: for small N, where starting threads costs more
    than it saves (and on a loaded machine can cost milliseconds)."""
    scratch = np.empty(SCRATCH_SHAPE)
    for i in range(poses.shape[0]):
        solve_pose(
            poses[i], theta2[i], model, q[i], valid[i], residual[i], measures[i], reason[i],
            scratch,
        )  # fmt: skip


# --- branch selection -------------------------------------------------------------------
#
# The rules of `controller.kinematics.ik.select_branch` (module docstring there), once, for
# one solution (`choose_branch`), for M solutions (`choose_branches`, the θ2 search) and
# fused with the solve (`solve_and_choose`, the controller's per-cycle call). Compiled
# without fastmath: every operation rounds as numpy's elementwise ufuncs do, so the mapped
# angles are the ones a numpy formulation of the same rules gives, bit for bit.

LIMIT_SLACK = 1e-10  # rad: an equivalent this far past a limit (rounding of q + 2πk) still fits

# Selection outcome codes (mirrored by controller.kinematics.ik.SelectionReason).
SELECT_OK = 0
SELECT_OUT_OF_REACH = 1
SELECT_SINGULAR = 2  # every valid branch inside the margin, or none valid and one singular
SELECT_JOINT_LIMITS = 3
SELECT_JUMP = 4
SELECT_INVALID_INPUT = 5  # every branch reports invalid input
SELECT_RESIDUAL = 6
SELECT_INVALID_SEED = 7  # a non-finite seed (the solve is skipped)

# Rows of the (3, 7) limits array: lower, upper, jump tolerance (inf: no tolerance).
LIMIT_LOWER = 0
LIMIT_UPPER = 1
LIMIT_JUMP = 2


@njit(cache=True, inline="always")
def nearest_equivalent(angle: float, seed: float, lower: float, upper: float):
    """(angle + 2πk nearest `seed` within [lower, upper] ± LIMIT_SLACK, whether one exists).

    k is the unconstrained nearest integer (ties to even) clamped to the feasible range as
    np.minimum(np.maximum(k, k_low), k_high) does: NaN propagates, and of two equal values
    the second is kept (which decides the sign of a zero k, and so of a −0.0 angle).
    """
    k = np.rint((seed - angle) / _TWO_PI)
    k_low = np.ceil((lower - LIMIT_SLACK - angle) / _TWO_PI)
    k_high = np.floor((upper + LIMIT_SLACK - angle) / _TWO_PI)
    fits = k_low <= k_high
    if not (k != k or k > k_low):
        k = k_low
    if not (k != k or k < k_high):
        k = k_high
    return angle + _TWO_PI * k, fits


@njit(cache=True)
def nearest_equivalents_flat(angle, seed, lower, upper, mapped, fits) -> None:
    """`nearest_equivalent` elementwise over equal-length 1-D arrays."""
    for i in range(angle.shape[0]):
        mapped[i], fits[i] = nearest_equivalent(angle[i], seed[i], lower[i], upper[i])


@njit(cache=True)
def choose_branch(q, valid, measures, reason, seed, limits, margin, mapped):
    """The branch of one solution that `select_branch` takes: (branch, distance, SELECT_*).

    q (8, 7), valid and reason (8,), measures (8, 4): a solution as `solve_pose` writes it;
    seed (7,) finite; limits (3, 7) as LIMIT_*; margin: a branch needs every |measure| ≥ it
    (no test unless margin > 0). mapped (7,) receives the chosen branch mapped into the
    limits (NaN when none is chosen); branch is −1 and distance inf when none is.
    Stages, each keeping what passed the one before: valid, margin, limits, jump; the
    smallest L∞ distance wins (ties: the lowest branch); otherwise the furthest stage any
    branch reached names the failure.
    """
    best = -1
    best_distance = math.inf
    any_valid = False
    any_margin = False
    any_limits = False
    all_invalid = True
    any_singular = False
    any_residual = False
    for b in range(BRANCH_COUNT):
        code = reason[b]
        all_invalid = all_invalid and code == REASON_INVALID_INPUT
        any_singular = any_singular or code == REASON_SINGULAR
        any_residual = any_residual or code == REASON_RESIDUAL
        if not valid[b]:
            continue
        any_valid = True
        if margin > 0.0:
            clear = True
            for k in range(MEASURE_COUNT):
                if not abs(measures[b, k]) >= margin:  # NaN fails, as np.min does
                    clear = False
            if not clear:
                continue
        any_margin = True
        fits = True
        within = True
        distance = 0.0
        for j in range(JOINT_COUNT):
            angle, fit = nearest_equivalent(
                q[b, j], seed[j], limits[LIMIT_LOWER, j], limits[LIMIT_UPPER, j]
            )
            fits = fits and fit
            step = abs(angle - seed[j])
            within = within and step <= limits[LIMIT_JUMP, j]
            if step > distance:
                distance = step
        if not fits:
            continue
        any_limits = True
        if within and distance < best_distance:
            best = b
            best_distance = distance
    if best >= 0:
        for j in range(JOINT_COUNT):
            mapped[j] = nearest_equivalent(
                q[best, j], seed[j], limits[LIMIT_LOWER, j], limits[LIMIT_UPPER, j]
            )[0]
        return best, best_distance, SELECT_OK
    for j in range(JOINT_COUNT):
        mapped[j] = math.nan
    if any_limits:
        outcome = SELECT_JUMP
    elif any_margin:
        outcome = SELECT_JOINT_LIMITS
    elif any_valid:
        outcome = SELECT_SINGULAR
    elif all_invalid:
        outcome = SELECT_INVALID_INPUT
    elif any_singular:
        # Another θ2 may help a singular branch: the most actionable reason first.
        outcome = SELECT_SINGULAR
    elif any_residual:
        outcome = SELECT_RESIDUAL
    else:
        outcome = SELECT_OUT_OF_REACH
    return -1, math.inf, outcome


@njit(cache=True)
def choose_branches(q, valid, measures, reason, seed, limits, margin, branch, mapped, distance,
                    outcome) -> None:  # fmt: skip
    """`choose_branch` for M solutions: q (M, 8, 7) … into branch, distance, outcome (M,)
    and mapped (M, 7)."""
    for m in range(q.shape[0]):
        branch[m], distance[m], outcome[m] = choose_branch(
            q[m], valid[m], measures[m], reason[m], seed, limits, margin, mapped[m]
        )


@njit(cache=True)
def solve_and_choose(pose, model, seed, limits, margin, q, valid, residual, measures, reason,
                     scratch, mapped):  # fmt: skip
    """`solve_pose` at θ2 = seed[1], then `choose_branch`, in one call: (branch, distance,
    SELECT_*). A non-finite seed gives SELECT_INVALID_SEED without solving."""
    for j in range(JOINT_COUNT):
        if not math.isfinite(seed[j]):
            for i in range(JOINT_COUNT):
                mapped[i] = math.nan
            return -1, math.inf, SELECT_INVALID_SEED
    solve_pose(pose, seed[1], model, q, valid, residual, measures, reason, scratch)
    return choose_branch(q, valid, measures, reason, seed, limits, margin, mapped)
