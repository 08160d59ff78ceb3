"""Forward and inverse kinematics of the 7-DOF arm (SPEC §2), with the paper errors corrected."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

# The IK API, re-exported lazily (PEP 562) so that importing the FK alone does not import
# numba.
__all__ = [
    "BranchSelector",
    "IKBatch",
    "IKBranch",
    "IKReason",
    "IKSolution",
    "Reason",
    "Selection",
    "SelectionReason",
    "SingularityMeasures",
    "Theta2SearchResult",
    "select_branch",
    "solve_and_select",
    "solve_ik",
    "solve_ik_arrays",
    "solve_ik_batch",
    "solve_with_theta2_search",
]

if TYPE_CHECKING:
    from controller.kinematics.ik import (
        BranchSelector,
        IKBatch,
        IKBranch,
        IKReason,
        IKSolution,
        Reason,
        Selection,
        SelectionReason,
        SingularityMeasures,
        Theta2SearchResult,
        select_branch,
        solve_and_select,
        solve_ik,
        solve_ik_arrays,
        solve_ik_batch,
        solve_with_theta2_search,
    )


def __getattr__(name: str) -> Any:
    if name in __all__:
        from controller.kinematics import ik

        return getattr(ik, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
