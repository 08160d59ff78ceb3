"""Run and sweep plots (PNG) for records and the acceptance report.

Drawn on a bare :class:`~matplotlib.figure.Figure` with the Agg canvas: no pyplot, so no
global backend switch and no GUI, safe from threads and pytest workers. Long runs are
decimated min/max per bucket to at most :data:`MAX_POINTS` points, which keeps every peak
a limit is checked on while holding a plot well under half a second.

``plot_run`` draws force over time (each force measurement's limits as horizontal lines
over its resolved window, the paper's figure dotted and labelled "paper") above position
over time, with dashed vertical lines at the docking events. A missing column leaves its
axis empty with a note in the title rather than failing the run's report.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .events import Event
from .measurements import MeasurementResult, MeasurementSpec
from .series import Series

__all__ = ["EVENT_COLOURS", "MAX_POINTS", "decimate", "plot_run", "plot_sweep"]

#: Most points drawn per line.
MAX_POINTS = 5000
#: Events drawn as vertical lines, and their colours.
EVENT_COLOURS: dict[str, str] = {
    "capture": "tab:green",
    "latch": "tab:purple",
    "seated": "tab:brown",
    "fault": "tab:red",
    "safe_stop": "black",
}
#: Kinds whose value is in the signal's own units (their limits are levels of the signal).
_LEVEL_KINDS = frozenset({"max", "min", "mean", "final"})
#: Kinds whose unit is the signal's unit (an axis label may take it from them).
_SIGNAL_UNIT_KINDS = _LEVEL_KINDS | {"max_abs", "band", "peak_to_peak"}
_VERDICT_COLOURS = {"PASS": "tab:green", "FAIL": "tab:red", "ERROR": "tab:orange"}


def decimate(t: np.ndarray, x: np.ndarray,
             max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` samples keeping each bucket's minimum and maximum."""
    n = len(t)
    if n <= max_points:
        return t, x
    buckets = max(1, max_points // 2)
    size = -(-n // buckets)
    finite = np.nan_to_num(np.asarray(x, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    padded = np.pad(finite, (0, buckets * size - n), mode="edge").reshape(buckets, size)
    base = np.arange(buckets) * size
    picks = np.concatenate([base + padded.argmin(axis=1), base + padded.argmax(axis=1)])
    index = np.unique(np.clip(picks, 0, n - 1))
    return t[index], x[index]


def _events_lines(axes: Sequence[Axes], events: Iterable[Event]) -> None:
    labelled: set[str] = set()
    for event in events:
        colour = EVENT_COLOURS.get(event.name)
        if colour is None:
            continue
        for i, ax in enumerate(axes):
            label = event.name if i == 0 and event.name not in labelled else None
            ax.axvline(event.t, color=colour, linestyle="--", linewidth=0.9, alpha=0.8,
                       label=label)
        labelled.add(event.name)


def _limit_lines(ax: Axes, series: Series, signal: str, specs: Sequence[MeasurementSpec],
                 results: Sequence[MeasurementResult]) -> None:
    """Each measurement of ``signal``: its limits over its window, its paper figure."""
    by_name = {r.name: r for r in results}
    paper_labelled = False
    for spec in specs:
        result = by_name.get(spec.name)
        if spec.signal != signal or result is None or result.window is None:
            continue
        t0, t1 = result.window
        levels: list[float] = []
        reference: list[float] = []
        if spec.kind in _LEVEL_KINDS:
            levels = [v for v in (spec.low, spec.high) if v is not None]
            reference = [] if spec.reference is None else [spec.reference]
        elif spec.kind == "max_abs":
            levels = [s * spec.high for s in (1.0, -1.0)] if spec.high is not None else []
            reference = [] if spec.reference is None else [spec.reference]
        elif spec.kind == "band" and spec.high is not None and len(series):
            x = np.asarray(series.column(signal), dtype=np.float64)[series.window(t0, t1)]
            x = x[np.isfinite(x)]
            if x.size:
                centre = float(np.mean(x))
                levels = [centre - spec.high, centre + spec.high]
        elif spec.kind == "settling_time" and spec.reference is not None:
            label = None if paper_labelled else "paper"
            ax.axvline(t0 + spec.reference, color="tab:gray", linestyle=":", linewidth=1.2,
                       label=label)
            paper_labelled = True
        colour = _VERDICT_COLOURS.get(result.verdict, "tab:gray")
        for level in levels:
            ax.hlines(level, t0, t1, colors=colour, linewidth=1.2)
        if levels:
            ax.annotate(spec.name, (t1, levels[-1]), fontsize=7, color=colour,
                        xytext=(2, 2), textcoords="offset points")
        for level in reference:
            label = None if paper_labelled else "paper"
            ax.hlines(level, t0, t1, colors="tab:gray", linestyles=":", linewidth=1.4,
                      label=label)
            ax.annotate("paper", (t0, level), fontsize=7, color="tab:gray",
                        xytext=(2, 2), textcoords="offset points")
            paper_labelled = True


def plot_run(
    series: Series,
    events: Iterable[Event],
    results: Sequence[MeasurementResult],
    specs: Sequence[MeasurementSpec],
    path_png: str | os.PathLike[str],
    *,
    force_signal: str = "contact_fz",
    position_signal: str = "gap",
    title: str = "",
) -> Path:
    """Force and position against time with limits, paper figures and events."""
    fig = Figure(figsize=(11, 6.5), dpi=100)
    FigureCanvasAgg(fig)
    ax_force, ax_position = fig.subplots(2, 1, sharex=True)
    missing: list[str] = []
    units = {s.signal: s.unit for s in specs
             if s.signal and s.unit and s.kind in _SIGNAL_UNIT_KINDS}
    for ax, signal in ((ax_force, force_signal), (ax_position, position_signal)):
        unit = units.get(signal, "")
        ax.set_ylabel(f"{signal} [{unit}]" if unit else signal)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        if signal not in series or not len(series):
            missing.append(signal)
            ax.text(0.5, 0.5, f"no column '{signal}'", transform=ax.transAxes,
                    ha="center", va="center", color="tab:gray")
            continue
        t, x = decimate(series.column("t"), np.asarray(series.column(signal), dtype=float))
        ax.plot(t, x, color="tab:blue", linewidth=1.0, label=signal)
        _limit_lines(ax, series, signal, specs, results)
    _events_lines((ax_force, ax_position), events)
    ax_position.set_xlabel("t [s] (bench time)")
    heading = title
    if missing:
        note = "missing: " + ", ".join(missing)
        heading = f"{heading} ({note})" if heading else note
    if heading:
        fig.suptitle(heading, fontsize=10)
    handles, labels = ax_force.get_legend_handles_labels()
    if handles:  # outside the axes, clear of the limit lines and their names
        ax_force.legend(handles, labels, fontsize=7, loc="upper left",
                        bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    # fixed margins: tight_layout would cost a third of the plot's time
    fig.subplots_adjust(left=0.075, right=0.88, bottom=0.085, top=0.93, hspace=0.08)
    path = Path(path_png)
    fig.savefig(path, format="png")
    return path


def plot_sweep(
    points: Sequence[tuple[float, Sequence[MeasurementResult]]],
    path_png: str | os.PathLike[str],
    *,
    key: str,
    names: Sequence[str] | None = None,
) -> Path:
    """Each measurement against the swept value, coloured by verdict, limits dashed."""
    if names is None:
        seen: dict[str, None] = {}
        for _, results in points:
            for r in results:
                seen.setdefault(r.name, None)
        names = list(seen)
    rows = max(1, len(names))
    fig = Figure(figsize=(8, 2.2 * rows), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=False):
        xs, ys, colours = [], [], []
        low = high = None
        unit = ""
        for value, results in points:
            for r in results:
                if r.name != name:
                    continue
                low, high, unit = r.low, r.high, r.unit
                if r.value is not None:
                    xs.append(value)
                    ys.append(r.value)
                    colours.append(_VERDICT_COLOURS.get(r.verdict, "tab:gray"))
        ax.plot(xs, ys, color="tab:blue", linewidth=0.8)
        ax.scatter(xs, ys, c=colours, zorder=3, s=18)
        for level in (low, high):
            if level is not None:
                ax.axhline(level, color="tab:red", linestyle="--", linewidth=0.9)
        ax.set_ylabel(f"{name} [{unit}]" if unit else name, fontsize=8)
        ax.grid(True, linewidth=0.4, alpha=0.5)
    axes[-1].set_xlabel(key)
    fig.tight_layout()
    path = Path(path_png)
    fig.savefig(path, format="png")
    return path
