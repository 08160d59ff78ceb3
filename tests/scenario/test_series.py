"""Series: the per-cycle column store, its lazy conversion and its exact CSV round trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.scenario.series import Series


def _rows(n: int) -> Series:
    series = Series()
    for i in range(n):
        series.append({"t": 0.05 * i, "cycle": i, "fz": float(i * i)})
    return series


def test_append_then_column_gives_arrays_with_cycle_as_int() -> None:
    series = _rows(4)
    assert len(series) == 4
    assert series.names == ["t", "cycle", "fz"]
    assert series.column("cycle").dtype == np.int64
    assert series.column("fz").tolist() == [0.0, 1.0, 4.0, 9.0]
    series.append({"t": 0.2, "cycle": 4, "fz": 16.0})  # after a read: still consistent
    assert series.column("fz").tolist() == [0.0, 1.0, 4.0, 9.0, 16.0]
    assert len(series.column("t")) == 5


def test_late_and_missing_columns_are_nan_so_lengths_stay_equal() -> None:
    series = Series()
    series.append({"t": 0.0, "cycle": 0, "a": 1.0})
    _ = series.column("a")  # flushed: the next column is added after a conversion
    series.append({"t": 0.05, "cycle": 1, "b": 2.0})
    series.append({"t": 0.10, "cycle": 2, "a": 3.0, "b": 4.0})
    a, b = series.column("a"), series.column("b")
    assert len(a) == len(b) == 3
    assert a[0] == 1.0 and math.isnan(a[1]) and a[2] == 3.0
    assert math.isnan(b[0]) and b.tolist()[1:] == [2.0, 4.0]


def test_unknown_column_names_the_available_ones() -> None:
    with pytest.raises(KeyError, match="available: t, cycle, fz"):
        _rows(2).column("gap")


def test_rows_need_t_and_cycle_and_names_are_checked() -> None:
    with pytest.raises(KeyError, match="'t' and 'cycle'"):
        Series().append({"t": 0.0})
    with pytest.raises(ValueError, match="column name"):
        Series().append({"t": 0.0, "cycle": 0, "a,b": 1.0})


def test_window_is_inclusive() -> None:
    series = Series.from_arrays({"t": [0.0, 0.25, 0.5, 0.75, 1.0], "cycle": range(5)})
    mask = series.window(0.25, 0.75)
    assert mask.tolist() == [False, True, True, True, False]


def test_from_arrays_checks_lengths_and_required_columns() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        Series.from_arrays({"t": [0.0, 1.0], "cycle": [0]})
    with pytest.raises(ValueError, match="cycle"):
        Series.from_arrays({"t": [0.0]})


def test_csv_has_a_header_and_reads_back(tmp_path: Path) -> None:
    series = _rows(3)
    path = tmp_path / "series.csv"
    series.to_csv(path)
    assert path.read_text().splitlines()[0] == "t,cycle,fz"
    back = Series.from_csv(path)
    assert back.names == series.names
    assert back.column("cycle").dtype == np.int64


def test_empty_series_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    Series(["fz"]).to_csv(path)
    back = Series.from_csv(path)
    assert len(back) == 0 and back.names == ["t", "cycle", "fz"]


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=10))
def test_csv_round_trip_is_exact(tmp_path_factory: pytest.TempPathFactory,
                                 floats: list[float]) -> None:
    series = Series(["x"])
    for i, x in enumerate(floats):
        # t and x see every double hypothesis draws; cycles span the int64 range
        series.append({"t": floats[-1 - i], "cycle": (-1) ** i * (2**62 // 3 + i), "x": x})
    path = tmp_path_factory.getbasetemp() / "roundtrip.csv"
    series.to_csv(path)
    back = Series.from_csv(path)
    assert back.names == series.names
    for name in series.names:
        a, b = series.column(name), back.column(name)
        assert a.dtype == b.dtype
        # exact for every double (repr is the shortest string that reads back the same)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
