"""Motion profiles in closed form: trapezoid / triangle moves and stop ramps, and a velocity ramp.

A profile is a few constant-acceleration phases, evaluated at any bench time, so a move is
planned once when its set-point is accepted and costs one lookup per servo sub-step.
Positions in counts, velocities in counts/s, accelerations in counts/s², times in µs
(absolute bench time; profile starts may be fractional µs when one move follows another).
"""

from __future__ import annotations

import math

__all__ = ["Profile", "plan_phases", "ramp_velocity", "trapezoid_time"]

_EPS = 1e-9


def plan_phases(
    distance: float, v0: float, vmax: float, acc: float, dec: float
) -> list[tuple[float, float]]:
    """Phases ``(duration s, acceleration)`` that move ``distance`` from velocity ``v0`` to rest.

    Trapezoid (accelerate with ``acc``, cruise at ``vmax``, brake with ``dec``), or a
    triangle when the move is too short to reach ``vmax``. Started faster than ``vmax`` it
    brakes to ``vmax`` with ``dec``. Started moving away from the target, or too fast to
    stop in time, it first brakes to rest with ``dec`` and plans again from there (so an
    immediate set-point change may overshoot and come back — the CiA 402 behaviour).
    """
    if vmax <= 0.0 or acc <= 0.0 or dec <= 0.0:
        raise ValueError("profile velocity, acceleration and deceleration must be positive")
    if abs(distance) <= _EPS and abs(v0) <= _EPS:
        return []
    s = 1.0 if distance > _EPS or (abs(distance) <= _EPS and v0 > 0.0) else -1.0
    x, u = s * distance, s * v0
    if u < 0.0 or u * u > 2.0 * dec * x + _EPS:
        # moving away or cannot stop before the target: brake to rest, then plan again
        a = -math.copysign(dec, v0)
        t = abs(v0) / dec
        moved = v0 * t + 0.5 * a * t * t
        return [(t, a), *plan_phases(distance - moved, 0.0, vmax, acc, dec)]
    phases: list[tuple[float, float]] = []
    if u > vmax:
        phases.append(((u - vmax) / dec, -s * dec))
        d1, vp = (u * u - vmax * vmax) / (2.0 * dec), vmax
    else:
        d1, vp = (vmax * vmax - u * u) / (2.0 * acc), vmax
        if d1 + vmax * vmax / (2.0 * dec) > x:  # triangle: the peak stays below vmax
            vp = math.sqrt(max(0.0, (2.0 * acc * dec * x + dec * u * u) / (acc + dec)))
            d1 = (vp * vp - u * u) / (2.0 * acc)
        if vp > u:
            phases.append(((vp - u) / acc, s * acc))
    d3 = vp * vp / (2.0 * dec)
    cruise = x - d1 - d3
    if cruise > _EPS and vp > 0.0:
        phases.append((cruise / vp, 0.0))
    if vp > 0.0:
        phases.append((vp / dec, -s * dec))
    return phases


def trapezoid_time(distance: float, vmax: float, acc: float, dec: float) -> float:
    """Duration of a move from rest to rest (s): D/v + v/2a + v/2d, or the triangle's."""
    d = abs(distance)
    if d * 2.0 * acc * dec >= vmax * vmax * (acc + dec):
        return d / vmax + vmax / (2.0 * acc) + vmax / (2.0 * dec)
    vp = math.sqrt(2.0 * acc * dec * d / (acc + dec))
    return vp / acc + vp / dec


class Profile:
    """Constant-acceleration phases from ``(p0, v0)`` at ``t0_us``, ending at rest at ``p_end``."""

    __slots__ = ("_cur", "_seg", "p_end", "t0_us", "t_end_us")

    def __init__(
        self, t0_us: float, p0: float, v0: float, phases: list[tuple[float, float]],
        p_end: float | None = None,
    ) -> None:
        self.t0_us = t0_us
        segs: list[tuple[float, float, float, float]] = []  # (end s, p start, v start, a)
        t, p, v = 0.0, p0, v0
        for duration, a in phases:
            segs.append((t + duration, p, v, a))
            p += v * duration + 0.5 * a * duration * duration
            v += a * duration
            t += duration
        self._seg = segs
        self._cur = 0
        self.p_end = p if p_end is None else p_end
        """Position at rest at the end (exactly the target when given)."""
        self.t_end_us = t0_us + t * 1e6

    def done(self, t_us: float) -> bool:
        return t_us >= self.t_end_us

    def position(self, t_us: float) -> float:
        """Demand position at ``t_us`` (held at ``p_end`` after the end)."""
        if t_us >= self.t_end_us:
            return self.p_end
        tau = (t_us - self.t0_us) * 1e-6
        segs = self._seg
        k = self._cur
        if k and tau < segs[k - 1][0]:  # time went back: search from the start
            k = 0
        while k < len(segs) - 1 and tau >= segs[k][0]:
            k += 1
        self._cur = k
        _end, p, v, a = segs[k]
        start = segs[k - 1][0] if k else 0.0
        dtau = tau - start
        if dtau < 0.0:
            return p
        return p + v * dtau + 0.5 * a * dtau * dtau

    def velocity(self, t_us: float) -> float:
        """Demand velocity at ``t_us`` (0 after the end)."""
        if t_us >= self.t_end_us:
            return 0.0
        tau = (t_us - self.t0_us) * 1e-6
        start = 0.0
        for end, _p, v, a in self._seg:
            if tau < end:
                return v + a * max(0.0, tau - start)
            start = end
        return 0.0


def ramp_velocity(v: float, target: float, acc: float, dec: float, h: float) -> float:
    """Velocity ``h`` seconds later when ramping ``v`` toward ``target``.

    Speeding up (same sign, larger magnitude) uses ``acc``, everything else — slowing down
    and going through zero — uses ``dec``. Exact target once within one step.
    """
    if v == target:
        return v
    speeding_up = v == 0.0 or ((v > 0.0) == (target > 0.0) and abs(target) > abs(v))
    step = (acc if speeding_up else dec) * h
    if target > v:
        return target if target - v <= step else v + step
    return target if v - target <= step else v - step
