"""The growth rate of a ringing signal's envelope: is an oscillation dying out or growing?

A loop at its stability limit rings at a constant amplitude; below it the swings decay,
above it they grow. The rate σ (1/s) of the envelope ``A(t) = A₀·e^{σt}`` tells which, and
by how much: σ < 0 decays, σ > 0 grows, and across a parameter sweep the value at which σ
crosses 0 is the measured stability limit (hil/scenario/sweep_figures.py).

How: the deviation ``d = x − target`` is cut into half-cycles at its sign changes (samples
inside the dead band ``±threshold`` belong to no half-cycle and cut none); each half-cycle's
largest ``|d|`` is one peak of the envelope. The first and the last half-cycle are dropped:
the window's ends cut them, so their peaks are not peaks of the swing. σ is the
least-squares slope of ``ln|peak|`` against the peak times. A pure exponential envelope
gives σ exactly (up to the sampling of the peak instants); a decaying oscillation whose
swings fall into the dead band simply has fewer peaks.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np

__all__ = ["MIN_PEAKS", "envelope_peaks", "growth_rate"]

#: Fewest envelope peaks a rate is fitted to (two give a slope, three show it is one).
MIN_PEAKS = 3


def envelope_peaks(t: np.ndarray, x: np.ndarray, target: float,
                   threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Times and |deviation| of the half-cycle peaks, ends dropped (module docstring)."""
    d = np.asarray(x, dtype=np.float64) - target
    tt = np.asarray(t, dtype=np.float64)
    outside = np.abs(d) > threshold
    d, tt = d[outside], tt[outside]
    if d.size == 0:
        return np.empty(0), np.empty(0)
    sign = np.sign(d)
    cuts = np.flatnonzero(sign[1:] != sign[:-1]) + 1
    bounds = np.concatenate(([0], cuts, [d.size]))
    times, peaks = [], []
    for lo, hi in pairwise(bounds[1:-1]):  # inner half-cycles only
        k = lo + int(np.argmax(np.abs(d[lo:hi])))
        times.append(tt[k])
        peaks.append(abs(d[k]))
    return np.array(times), np.array(peaks)


def growth_rate(t: np.ndarray, x: np.ndarray, target: float,
                threshold: float) -> tuple[float | None, int]:
    """(σ in 1/s, number of peaks fitted); σ is None below :data:`MIN_PEAKS` peaks."""
    times, peaks = envelope_peaks(t, x, target, threshold)
    if peaks.size < MIN_PEAKS:
        return None, int(peaks.size)
    slope = np.polyfit(times - times[0], np.log(peaks), 1)[0]
    return float(slope), int(peaks.size)
