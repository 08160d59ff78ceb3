"""An independent forward kinematics: a generic Denavit–Hartenberg chain of elementary motions.

The plant computes where the arm really is with this, and the tests use it as the oracle
for the controller's own kinematics. It is written apart from controller/kinematics on
purpose (elementary Rz·Tz·Tx·Rx factors multiplied out, not the closed-form link matrix),
so that two implementations agreeing means something.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array(
        [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array(
        [[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def _translate(x: float, y: float, z: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


@dataclass(frozen=True)
class DHRow:
    """One standard DH row: Rz(θ + offset)·Tz(d)·Tx(a)·Rx(α); angles in rad, lengths in m."""

    offset: float
    d: float
    a: float
    alpha: float


class DHChain:
    """A serial chain of revolute joints described by standard DH rows after a base transform."""

    def __init__(self, rows: Sequence[DHRow], base: np.ndarray | None = None) -> None:
        self.rows = tuple(rows)
        self.base = np.eye(4) if base is None else np.array(base, dtype=float)
        # The constant part of each link (everything after the joint rotation).
        self._fixed = [
            _translate(0.0, 0.0, r.d) @ _translate(r.a, 0.0, 0.0) @ _rot_x(r.alpha)
            for r in self.rows
        ]

    @classmethod
    def from_table(
        cls, table: np.ndarray, base_offset: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> DHChain:
        """Build from an (n, 4) table of (offset, d, a, alpha) rows and a base translation."""
        rows = [DHRow(float(o), float(d), float(a), float(al)) for o, d, a, al in np.asarray(table)]
        return cls(rows, _translate(*base_offset))

    @property
    def joint_count(self) -> int:
        return len(self.rows)

    def frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """Base frame then each link frame in the base, n + 1 matrices."""
        if len(q) != self.joint_count:
            raise ValueError(f"expected {self.joint_count} joint angles, got {len(q)}")
        out = [self.base]
        for angle, row, fixed in zip(q, self.rows, self._fixed, strict=True):
            out.append(out[-1] @ _rot_z(float(angle) + row.offset) @ fixed)
        return out

    def tool_pose(self, q: Sequence[float]) -> np.ndarray:
        """The last frame: the tool pose in the base (4×4)."""
        return self.frames(q)[-1]
