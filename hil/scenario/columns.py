"""The columns of a run's series, named in one place.

The bench writes one row per SYNC with these keys (hil/bench/runner.py), the series file
keeps them, and a scenario's measurement names one as its `signal:`: the scenario loader
checks that name against this list (hil/scenario/spec.py), so a typo (`contact_fzz`) is
an error at load, not an ERROR after a whole bench run. docs/harness.md "Series columns"
says what each column is.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["LOAD_PREFIX", "SIGNALS", "row_columns", "series_columns"]

#: A bus-load column is this prefix and the bus's name in the topology (% of its bitrate).
LOAD_PREFIX = "load_"


def row_columns(joints: int = 7) -> tuple[str, ...]:
    """The keys of every row the bench records for an arm of `joints` joints."""
    numbered = range(1, joints + 1)
    return (
        "t", "cycle",
        *(f"q{j}" for j in numbered), *(f"cmd_q{j}" for j in numbered),
        *(f"sw{j}" for j in numbered), *(f"cw{j}" for j in numbered),
        "tool_x", "tool_y", "tool_z", "gap", "lateral_offset", "misalignment", "lever_arm",
        "cable_tension", "cable_free_length", "seat_force", "adapter_lift", "contact_fz",
        "contact_fx", "contact_fy", "contact_tx", "contact_ty", "contact_tz",
        "ft_fx", "ft_fy", "ft_fz", "ft_tx", "ft_ty", "ft_tz", "captured", "latched",
    )


#: The row keys of the seven-joint arm.
SIGNALS = row_columns()


def series_columns(joints: int, buses: Iterable[str]) -> tuple[str, ...]:
    """Every column of a run's series: the row keys and one load column per bus."""
    return (*row_columns(joints), *(f"{LOAD_PREFIX}{name}" for name in buses))
