"""`sra-controller fk` and `sra-controller ik`: the arm's kinematics from the command line.

The JSON shapes are documented in docs/cli.md; the human output is a table.
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.arm_model import ArmModel, ArmModelError, load_arm_model
from controller.cli_common import (
    EXIT_NO_ANSWER,
    EXIT_OK,
    UsageError,
    accept_negative_numbers,
    print_json,
    require_finite,
)
from controller.kinematics.fk import forward_kinematics
from controller.kinematics.pose import matrix_to_rpy, pose_from_xyz_rpy

if TYPE_CHECKING:  # the IK pulls in numba: only `ik` needs it (check-config must start fast)
    from controller.kinematics.ik import IKSolution


def register(subparsers: argparse._SubParsersAction) -> None:
    fk = subparsers.add_parser("fk", help="forward kinematics: 7 joint angles in, tool pose out")
    accept_negative_numbers(fk)
    fk.add_argument("joints", nargs=7, type=float, metavar="Q", help="joint angles θ1…θ7")
    _common_options(fk)
    fk.set_defaults(func=run_fk)

    ik = subparsers.add_parser(
        "ik", help="inverse kinematics (locked θ2): tool pose in, all branches out"
    )
    accept_negative_numbers(ik)
    ik.add_argument(
        "pose",
        nargs="*",
        type=float,
        metavar="X Y Z ROLL PITCH YAW",
        help="tool position in m and fixed-axis roll, pitch, yaw (R = Rz(yaw)·Ry(pitch)·Rx(roll))",
    )
    ik.add_argument(
        "--matrix",
        nargs=16,
        type=float,
        metavar="M",
        help="the tool pose as a 4×4 homogeneous matrix, 16 numbers row by row (instead of X…YAW)",
    )
    ik.add_argument("--theta2", type=float, help="the locked θ2 (default: θ2 of --seed)")
    ik.add_argument(
        "--seed",
        nargs=7,
        type=float,
        metavar="Q",
        help="current joints: selects the branch nearest in the L∞ norm within the limits",
    )
    _common_options(ik)
    ik.set_defaults(func=run_ik)


def _common_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arm", metavar="FILE", help="arm description file (default: packaged sra7)"
    )
    parser.add_argument("--deg", action="store_true", help="angles in and out in degrees")
    parser.add_argument("--json", action="store_true", help="machine-readable output (docs/cli.md)")


def _load_arm(path: str | None) -> ArmModel:
    try:
        return load_arm_model(path)
    except ArmModelError as exc:
        raise UsageError(str(exc)) from exc


def _to_rad(values: list[float], deg: bool) -> np.ndarray:
    array = np.array(values, dtype=float)
    return np.radians(array) if deg else array


def _from_rad(values: np.ndarray | float, deg: bool) -> Any:
    return np.degrees(values) if deg else values


def _pose_document(pose: np.ndarray, deg: bool) -> dict[str, Any]:
    rpy = np.array(matrix_to_rpy(pose[:3, :3]))
    return {
        "position_m": pose[:3, 3],
        "rpy_deg" if deg else "rpy_rad": _from_rad(rpy, deg),
        "matrix": pose,
    }


def _format_numbers(values: Any, width: int = 10, digits: int = 4) -> str:
    return " ".join(
        f"{v:{width}.{digits}f}" if math.isfinite(v) else f"{'—':>{width}}"
        for v in np.ravel(values)
    )


def _format_error(value: float, width: int) -> str:
    return f"{value:{width}.1e}" if math.isfinite(value) else f"{'—':>{width}}"


def run_fk(args: argparse.Namespace) -> int:
    arm = _load_arm(args.arm)
    q = _to_rad(require_finite(args.joints, "joints"), args.deg)
    pose = forward_kinematics(arm, q)
    unit = "deg" if args.deg else "rad"
    if args.json:
        print_json(
            {
                "arm": arm.name,
                f"joints_{unit}": _from_rad(q, args.deg),
                "pose": _pose_document(pose, args.deg),
            }
        )
        return EXIT_OK
    rpy = _from_rad(np.array(matrix_to_rpy(pose[:3, :3])), args.deg)
    print(f"arm {arm.name}")
    print(f"{f'joints ({unit})':<21}{_format_numbers(_from_rad(q, args.deg))}")
    print(f"{'position (m)':<21}{_format_numbers(pose[:3, 3])}")
    print(f"{f'roll pitch yaw ({unit})':<21}{_format_numbers(rpy)}")
    print("matrix")
    for row in pose:
        print(f"  {_format_numbers(row)}")
    return EXIT_OK


def _ik_target(args: argparse.Namespace) -> np.ndarray:
    if args.matrix is not None:
        if args.pose:
            raise UsageError(
                "give the pose either as X Y Z ROLL PITCH YAW or as --matrix, not both"
            )
        return np.array(require_finite(args.matrix, "--matrix")).reshape(4, 4)
    if len(args.pose) != 6:
        raise UsageError(
            f"expected 6 numbers X Y Z ROLL PITCH YAW (or --matrix), got {len(args.pose)}"
        )
    x, y, z, *rpy = require_finite(args.pose, "pose")
    roll, pitch, yaw = _to_rad(rpy, args.deg)
    return pose_from_xyz_rpy(x, y, z, roll, pitch, yaw)


def _branch_document(solution: IKSolution, deg: bool) -> list[dict[str, Any]]:
    unit = "deg" if deg else "rad"
    return [
        {
            "index": i,
            "valid": branch.valid,
            "reason": branch.reason.name.lower(),
            f"joints_{unit}": _from_rad(branch.q, deg),
            "position_residual_m": branch.position_residual,
            "orientation_residual_rad": branch.orientation_residual,
            "singularity": {
                "cos_theta2": branch.singularity.cos_theta2,
                "cos_theta6": branch.singularity.cos_theta6,
                "sin_theta4": branch.singularity.sin_theta4,
                "theta1_separation_rad": branch.singularity.theta1_separation,
            },
        }
        for i, branch in enumerate(solution.branches)
    ]


def run_ik(args: argparse.Namespace) -> int:
    arm = _load_arm(args.arm)
    layout_error = arm.ik_layout_error()
    if layout_error:
        raise UsageError(layout_error)
    target = _ik_target(args)
    seed = None if args.seed is None else _to_rad(require_finite(args.seed, "--seed"), args.deg)
    if args.theta2 is None and seed is None:
        raise UsageError("give the locked θ2 with --theta2, or the current joints with --seed")
    theta2 = (
        float(seed[1])
        if args.theta2 is None
        else float(_to_rad(require_finite([args.theta2], "--theta2"), args.deg)[0])
    )
    from controller.kinematics.ik import Reason, select_branch, solve_ik

    solution = solve_ik(arm, target, theta2)
    if all(b.reason is Reason.INVALID_INPUT for b in solution.branches):
        raise UsageError(
            "the pose is not a rigid transform "
            "(rotation not orthonormal with det +1, or last row not 0 0 0 1)"
        )
    selection = None if seed is None else select_branch(arm, solution, seed)
    unit = "deg" if args.deg else "rad"
    found = any(b.valid for b in solution.branches)
    if args.json:
        document: dict[str, Any] = {
            "arm": arm.name,
            f"theta2_{unit}": _from_rad(theta2, args.deg),
            "target": _pose_document(target, args.deg),
            "branches": _branch_document(solution, args.deg),
        }
        if selection is not None:
            document["selected"] = {
                "index": selection.index,
                "reason": selection.reason.name.lower(),
                f"joints_{unit}": None if selection.q is None else _from_rad(selection.q, args.deg),
            }
        print_json(document)
    else:
        _print_ik_table(arm, solution, selection, theta2, args.deg)
    if selection is not None:
        return EXIT_OK if selection.q is not None else EXIT_NO_ANSWER
    return EXIT_OK if found else EXIT_NO_ANSWER


def _print_ik_table(
    arm: ArmModel, solution: IKSolution, selection: Any, theta2: float, deg: bool
) -> None:
    unit = "deg" if deg else "rad"
    print(f"arm {arm.name}, θ2 locked at {_from_rad(theta2, deg):.6g} {unit}")
    header = " ".join(f"{'θ' + str(j + 1):>10}" for j in range(7))
    print(f"{'#':>2} {'valid':<5} {header} {'pos err m':>10} {'rot err':>9}  reason")
    for i, branch in enumerate(solution.branches):
        mark = "*" if selection is not None and selection.index == i else " "
        valid = "yes" if branch.valid else "no"
        joints = _format_numbers(_from_rad(branch.q, deg))
        residuals = f"{_format_error(branch.position_residual, 10)} "
        residuals += _format_error(branch.orientation_residual, 9)
        print(f"{i:>2}{mark}{valid:<5} {joints} {residuals}  {branch.reason.name.lower()}")
    if selection is not None:
        if selection.q is None:
            print(f"no branch selected: {selection.reason.name.lower()}")
        else:
            print(f"selected branch {selection.index} (nearest the seed, marked *)")
