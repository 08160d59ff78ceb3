"""One row per host SYNC cycle: the signals a run records, as a column store.

The bench appends a row each cycle, so :meth:`Series.append` only pushes onto python lists;
numpy arrays are built on first read and cached. Columns are equal length: a row that lacks
a known column records NaN there, and a column first seen late is NaN before it. ``t``
(bench time, s) and ``cycle`` (SYNC count, int) are required in every row.

The CSV form (``to_csv``/``from_csv``) writes each float with ``repr`` (shortest string that
reads back to the same double), so a round trip is exact and two equal runs diff clean.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["REQUIRED_COLUMNS", "Series"]

#: Columns every row has: bench time (s) and the host SYNC cycle.
REQUIRED_COLUMNS: tuple[str, str] = ("t", "cycle")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-\[\]]*$")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"column name {name!r}: expected letters, digits, _ . - [ ] "
                         f"(starting with a letter or _), no comma or space")
    return name


class Series:
    """Equal-length columns (float; ``cycle`` int), one row per host SYNC cycle."""

    def __init__(self, columns: Iterable[str] = ()) -> None:
        self._names: list[str] = list(REQUIRED_COLUMNS)
        for name in columns:
            if name not in self._names:
                self._names.append(_check_name(name))
        self._arrays: dict[str, NDArray[np.float64] | NDArray[np.int64]] = {
            name: self._empty(name) for name in self._names
        }
        self._pending: dict[str, list[float]] = {name: [] for name in self._names}
        self._n_arrays = 0
        self._n_pending = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, columns: Mapping[str, ArrayLike]) -> Series:
        """A series from whole columns (``t`` and ``cycle`` required; equal lengths)."""
        missing = [name for name in REQUIRED_COLUMNS if name not in columns]
        if missing:
            raise ValueError(f"from_arrays: missing required column(s) {', '.join(missing)}")
        out = cls(columns)
        lengths = {name: len(np.atleast_1d(np.asarray(v))) for name, v in columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"from_arrays: columns differ in length: {lengths}")
        for name, values in columns.items():
            array = out._convert(name, np.array(np.atleast_1d(values), copy=True))
            array.flags.writeable = False  # column() hands out views
            out._arrays[name] = array
        out._n_arrays = next(iter(lengths.values()), 0)
        return out

    @staticmethod
    def _empty(name: str) -> NDArray[np.float64] | NDArray[np.int64]:
        return np.empty(0, dtype=np.int64 if name == "cycle" else np.float64)

    @staticmethod
    def _convert(name: str, values: ArrayLike) -> NDArray[np.float64] | NDArray[np.int64]:
        if name == "cycle":
            return np.asarray(values, dtype=np.int64)
        return np.asarray(values, dtype=np.float64)

    # ------------------------------------------------------------------ writing
    def append(self, row: Mapping[str, float]) -> None:
        """Add one cycle's values (``t`` and ``cycle`` required)."""
        if "t" not in row or "cycle" not in row:
            raise KeyError(f"Series.append: a row needs 't' and 'cycle', got {sorted(row)}")
        pending = self._pending
        for name in row:
            if name not in pending:
                self._add_column(name)
        nan = math.nan
        for name, values in pending.items():
            values.append(row.get(name, nan))
        self._n_pending += 1

    def _add_column(self, name: str) -> None:
        self._names.append(_check_name(name))
        self._arrays[name] = np.full(self._n_arrays, np.nan)
        self._pending[name] = [math.nan] * self._n_pending

    def _flush(self) -> None:
        if not self._n_pending:
            return
        for name, values in self._pending.items():
            fresh = self._convert(name, values)
            array = np.concatenate([self._arrays[name], fresh])
            array.flags.writeable = False  # column() hands out views
            self._arrays[name] = array
            values.clear()
        self._n_arrays += self._n_pending
        self._n_pending = 0

    # ------------------------------------------------------------------ reading
    @property
    def names(self) -> list[str]:
        """Column names: ``t``, ``cycle``, then in order of first appearance."""
        return list(self._names)

    def __len__(self) -> int:
        return self._n_arrays + self._n_pending

    def __contains__(self, name: object) -> bool:
        return name in self._arrays

    def column(self, name: str) -> NDArray[np.float64] | NDArray[np.int64]:
        """The column as a read-only numpy array."""
        if name not in self._arrays:
            raise KeyError(f"no column {name!r} in the series; available: {', '.join(self._names)}")
        self._flush()
        return self._arrays[name]

    @property
    def t(self) -> NDArray[np.float64]:
        """Bench time, s."""
        return self.column("t")  # type: ignore[return-value]

    def window(self, t0: float, t1: float) -> NDArray[np.bool_]:
        """Mask of the rows with ``t0 ≤ t ≤ t1``."""
        t = self.column("t")
        return (t >= t0) & (t <= t1)

    # ------------------------------------------------------------------ CSV
    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write a header row and one row per cycle, floats in exact ``repr`` form."""
        self._flush()
        columns = [self._arrays[name].tolist() for name in self._names]
        lines = [",".join(self._names)]
        lines.extend(",".join(map(repr, row)) for row in zip(*columns, strict=True))
        Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> Series:
        """Read what :meth:`to_csv` wrote."""
        text = Path(path).read_text(encoding="utf-8")
        lines = text.splitlines()
        if not lines:
            raise ValueError(f"{path}: empty file; expected a series CSV with a header row")
        names = lines[0].split(",")
        missing = [name for name in REQUIRED_COLUMNS if name not in names]
        if missing:
            raise ValueError(f"{path}: header lacks required column(s) {', '.join(missing)}")
        values: list[list[str]] = [[] for _ in names]
        for number, line in enumerate(lines[1:], start=2):
            cells = line.split(",")
            if len(cells) != len(names):
                raise ValueError(f"{path}: line {number}: {len(cells)} cells, expected "
                                 f"{len(names)}")
            for store, cell in zip(values, cells, strict=True):
                store.append(cell)
        columns: dict[str, ArrayLike] = {}
        for name, cells in zip(names, values, strict=True):
            if name == "cycle":
                columns[name] = [int(c) for c in cells]
            else:
                columns[name] = [float(c) for c in cells]
        return cls.from_arrays(columns)

    def __repr__(self) -> str:
        return f"Series({len(self)} rows; {', '.join(self._names)})"
