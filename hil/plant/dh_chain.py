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
        self._offsets = np.array([r.offset for r in self.rows], dtype=float)
        # Every joint's Rz with cos = sin = 0: frames_array fills in the rotation part.
        self._rot_template = np.zeros((len(self.rows), 4, 4))
        self._rot_template[:, 2, 2] = self._rot_template[:, 3, 3] = 1.0
        self._frames_template = np.zeros((len(self.rows) + 1, 4, 4))
        self._frames_template[0] = self.base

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

    def reaches(self, tool_length: float = 0.0) -> list[float]:
        """Per joint, the farthest a point of the last link (up to ``tool_length`` along the
        tool z) can be from that joint's frame origin, in any pose: the links' |d| + |a|
        from that joint on, plus the tool length (triangle inequality)."""
        out = []
        for i in range(len(self.rows)):
            out.append(sum(abs(r.d) + abs(r.a) for r in self.rows[i:]) + abs(tool_length))
        return out

    def frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """Base frame then each link frame in the base, n + 1 matrices."""
        return list(self.frames_array(q))

    def frames_array(self, q: Sequence[float]) -> np.ndarray:
        """`frames` as one (n + 1, 4, 4) array: the same matrix products (frame · Rz · fixed,
        left to right), with every joint's Rz made at once and each product written in
        place (the plant evaluates the chain at every SYNC: a few numpy calls, not dozens)."""
        n = self.joint_count
        if len(q) != n:
            raise ValueError(f"expected {n} joint angles, got {len(q)}")
        angles = np.asarray(q, dtype=float) + self._offsets
        c, s = np.cos(angles), np.sin(angles)
        rots = self._rot_template.copy()
        rots[:, 0, 0] = c
        rots[:, 0, 1] = -s
        rots[:, 1, 0] = s
        rots[:, 1, 1] = c
        out = self._frames_template.copy()  # the base frame, then the links' to fill in
        frames, turns = list(out), list(rots)  # the views, made in one call each
        turned = np.empty((4, 4))
        matmul = np.matmul
        for i, fixed in enumerate(self._fixed):
            matmul(frames[i], turns[i], out=turned)
            matmul(turned, fixed, out=frames[i + 1])
        return out

    def tool_pose(self, q: Sequence[float]) -> np.ndarray:
        """The last frame: the tool pose in the base (4×4)."""
        return self.frames(q)[-1]
