"""Cost of one emulated drive axis per SYNC cycle: ``MotionController.step`` over 50 ms.

The full arm runs 7 axes in lockstep at ≥ 500 cycles/s with everything else, so one axis
must cost well under 100 µs per 50 ms cycle. Measured for the workloads the bench sees:
IP linear and cubic following a stream of set-points (the Maestro's normal traffic), CSP,
a PP move, and holding still; beside them the baseline of a naive servo integration
(explicit Euler at 1 ms sub-steps, the obvious first implementation) over the same 50 ms.

``python -m bench drive_step [--cycles N] [--period-ms P]``
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence

from drives.motion import MotionController
from drives.servo import ServoAxis, ServoParameters

Setup = Callable[[MotionController], Callable[[int], None]]


def _ip(sub_mode: int) -> Setup:
    def setup(m: MotionController) -> Callable[[int], None]:
        m.cfg.ip_sub_mode = sub_mode
        amp, w = 1.0e6, 2 * math.pi * 0.1  # peak 6.3e5 counts/s < 0x6080
        period_s = m.cfg.ip_period_us * 1e-6
        k = [0]

        def cycle(t_us: int) -> None:
            k[0] += 1
            s = (k[0] + 1) * period_s
            m.push_ip(amp * math.sin(w * s), amp * w * math.cos(w * s))
            m.on_sync(t_us)

        m.write(0x6040, 0, 0x1F)
        return cycle

    return setup


def _csp(m: MotionController) -> Callable[[int], None]:
    amp, w = 1.0e6, 2 * math.pi * 0.1  # peak 6.3e5 counts/s < 0x6080

    def cycle(t_us: int) -> None:
        m.cfg.target_position = round(amp * math.sin(w * t_us * 1e-6))
        m.on_sync(t_us)

    return cycle


def _pp(m: MotionController) -> Callable[[int], None]:
    n = [0]

    def cycle(t_us: int) -> None:
        n[0] += 1
        if n[0] % 100 == 1:  # a new 2·10⁶-count move every 5 s, back and forth
            m.cfg.target_position = 2_000_000 if (n[0] // 100) % 2 == 0 else 0
            m.write(0x6040, 0, 0x1F)
            m.write(0x6040, 0, 0x0F)
        m.on_sync(t_us)

    return cycle


def _hold(m: MotionController) -> Callable[[int], None]:
    return m.on_sync


WORKLOADS: dict[str, tuple[int, Setup]] = {
    "IP linear, sine stream": (7, _ip(0)),
    "IP cubic (PVT), sine stream": (7, _ip(-1)),
    "CSP, sine targets": (8, _csp),
    "PP, back-and-forth moves": (1, _pp),
    "holding still (IP, no records)": (0, _hold),
}


def measure(mode: int, setup: Setup, cycles: int, period_us: int, dt_us: int) -> float:
    """µs of CPU per SYNC cycle (step over one period + the SYNC's own work)."""
    servo = ServoAxis(ServoParameters(dt_us=dt_us))
    m = MotionController(servo, mode=mode)
    m.cfg.ip_period_value, m.cfg.ip_period_index = period_us // 1000, -3
    m.set_drive_state(True, True)
    cycle = setup(m)
    t = 0
    for _ in range(10):  # warm-up (caches, first records)
        t += period_us
        cycle(t)
    start = time.perf_counter()
    for _ in range(cycles):
        t += period_us
        cycle(t)
    return (time.perf_counter() - start) / cycles * 1e6


def naive_baseline(cycles: int, period_us: int) -> float:
    """Explicit Euler of the same cascaded loop at 1 ms, the same 50 ms per cycle."""
    p = ServoParameters()
    J, kt, b = p.inertia, p.torque_constant, p.viscous_friction
    kv, ki, kp = p.velocity_kv, p.velocity_ki, p.position_kp
    ilim = p.rated_current * p.max_current_permille / 1000
    h = 1e-3
    th = w = z = 0.0
    steps = period_us // 1000
    start = time.perf_counter()
    for c in range(cycles):
        for j in range(steps):
            pd = 1e-3 * math.sin((c * steps + j) * h)
            vc = kp * (pd - th)
            ev = vc - w
            i = max(-ilim, min(ilim, kv * (ev + ki * z)))
            z += ev * h
            w += (kt * i - b * w) / J * h
            th += w * h
    return (time.perf_counter() - start) / cycles * 1e6


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench drive_step", description=__doc__)
    parser.add_argument("--cycles", type=int, default=5000)
    parser.add_argument("--period-ms", type=int, default=50)
    parser.add_argument("--dt-us", type=int, default=ServoParameters().dt_us)
    args = parser.parse_args(argv)
    period_us = args.period_ms * 1000
    print(f"one axis, {args.period_ms} ms SYNC cycle, servo sub-step {args.dt_us} µs "
          f"({period_us // args.dt_us} sub-steps per cycle), {args.cycles} cycles")
    worst = 0.0
    for label, (mode, setup) in WORKLOADS.items():
        us = measure(mode, setup, args.cycles, period_us, args.dt_us)
        worst = max(worst, us)
        print(f"    {label:34} {us:7.1f} µs per cycle")
    base = naive_baseline(args.cycles, period_us)
    print(f"    {'baseline: Euler at 1 ms (servo only)':34} {base:7.1f} µs per cycle")
    budget = 100.0
    print(f"    7 axes, worst workload: {7 * worst:.0f} µs per cycle "
          f"(≤ {1e6 / (7 * worst):,.0f} cycles/s for the drives alone)")
    ok = worst < budget
    print(f"    target < {budget:.0f} µs per axis per cycle: {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
