"""The whole emulated arm in lockstep, idle: speed, CPU per cycle, frames and bus load.

What runs: the sra7 topology (hil/data/sra7.yaml) assembled by hil/assembly.py, i.e. 2
Maestros, 7 Elmo drives and 2 F/T sensors on the host bus and two drive buses, all in one
process, lockstep on the host SYNC (50 ms). No controller is attached, and nothing stands
in for one: after the boot the bench sends one NMT "start all" on the host bus (the frame
an NMT master would send) and reads no node variable. So the arm runs idle: heartbeats,
the Maestros' and sensors' TPDOs every SYNC, the Maestros' drive-bus cycles (RPDOs, SYNC,
the drives' TPDOs), the drives' servo models holding in SWITCH ON DISABLED (nobody
commands them), the sensors sampling. Lockstep waits after every SYNC for every host TPDO.

Figures: cycles/s and × real time at the 50 ms SYNC period, CPU time per cycle
(``time.process_time``, all threads), frames per cycle per bus (hub counters), bus load at
each bus's nominal bitrate (``BusLoadMeter`` taps, in a second, shorter run so the meters'
own cost stays out of the speed figure). Baseline, measured in the same run: the emulation
core alone, bench/timebase.py's lockstep with 10 ``EmulatedNode`` × 3 TPDOs.
Targets: ≥ 500 cycles/s with no lockstep time-out and no exception in node code; every bus
under 80 % load (SPEC §6).

``python -m bench arm [--cycles N] [--quick] [--seed S] [--topology FILE]`` (default
5,000 cycles = 250 s of bench time; ``--quick`` 500).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

from bench import timebase
from hil.assembly import EmulatedArm, build_emulated_arm
from hil.canopen.busload import BusLoadMeter
from hil.topology import load_topology

TARGET_CYCLES_PER_S = 500.0
TARGET_LOAD_PERCENT = 80.0
WARM_UP_CYCLES = 20
FULL_CYCLES = 5_000
QUICK_CYCLES = 500


@dataclass
class Row:
    """One line of the table."""

    measurement: str
    figure: str
    baseline: str
    target: str
    verdict: bool | None  # None: informative


@dataclass
class SpeedRun:
    cycles: int
    wall_s: float
    cpu_s: float
    timeouts: int
    frames: dict[str, int]

    @property
    def cycles_per_s(self) -> float:
        return self.cycles / self.wall_s if self.wall_s > 0 else float("inf")


def _frames(arm: EmulatedArm) -> dict[str, int]:
    return {name: hub.frames_tx + hub.frames_rx for name, hub in arm.hubs.items()}


def speed_run(arm: EmulatedArm, cycles: int) -> SpeedRun:
    """``cycles`` host SYNC cycles, no taps: wall and CPU time, frames per bus."""
    expected = arm.expected_responses()
    before = _frames(arm)
    cpu0 = time.process_time()
    result = arm.run_lockstep(cycles, expected=expected)
    cpu = time.process_time() - cpu0
    after = _frames(arm)
    return SpeedRun(result.cycles, result.wall_s, cpu, result.timeouts,
                    {name: after[name] - before[name] for name in after})


def load_run(arm: EmulatedArm, cycles: int) -> dict[str, tuple[float, float, int]]:
    """Per bus (mean %, peak % over one SYNC period, frames) over ``cycles`` cycles."""
    period_s = arm.topology.sync_period_us / 1e6
    meters = {name: BusLoadMeter(arm.bitrates[name], horizon_s=None) for name in arm.hubs}
    for name, hub in arm.hubs.items():
        hub.add_tap(meters[name].tap)
    try:
        result = arm.run_lockstep(cycles)
    finally:
        for name, hub in arm.hubs.items():
            hub.remove_tap(meters[name].tap)
    span = result.cycles * period_s
    out = {}
    for name, meter in meters.items():
        mean = 100.0 * meter.bits_total / (meter.bitrate * span) if span else 0.0
        # Peak over one SYNC period: the busiest window (end − period, end].
        peak = meter.peak(period_s)
        out[name] = (mean, 100.0 * peak.bits / (meter.bitrate * period_s), meter.frames_total)
    return out


def core_baseline(cycles: int, period_us: int) -> timebase.LockstepFigures | None:
    factory = timebase.emulated_node_factory()
    if factory is None:
        return None
    return timebase.measure_lockstep(factory, label="EmulatedNode", nodes=10, tpdos=3,
                                     cycles=cycles, period_us=period_us)


def _print_table(rows: Sequence[Row]) -> None:
    width = max(len(r.measurement) for r in rows)
    fig = max(len(r.figure) for r in rows)
    print(f"  {'measurement':<{width}}  {'result':<{fig}}  verdict  target")
    for row in rows:
        verdict = {True: "PASS", False: "FAIL", None: "-"}[row.verdict]
        print(f"  {row.measurement:<{width}}  {row.figure:<{fig}}  {verdict:<7}  {row.target}")
        if row.baseline:
            print(f"  {'':<{width}}    baseline: {row.baseline}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench arm", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=None,
                        help=f"host SYNC cycles (default {FULL_CYCLES:,}; --quick "
                        f"{QUICK_CYCLES:,})")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_CYCLES} cycles")
    parser.add_argument("--seed", type=int, default=None, help="bench seed (default: the "
                        "topology's)")
    parser.add_argument("--topology", metavar="FILE", default=None,
                        help="bench topology (default: hil/data/sra7.yaml)")
    args = parser.parse_args(argv)
    cycles = args.cycles if args.cycles is not None else (
        QUICK_CYCLES if args.quick else FULL_CYCLES)
    if cycles <= 0:
        parser.error("--cycles must be > 0")
    topology = load_topology(args.topology)
    period_us = topology.sync_period_us
    real_time = 1e6 / period_us
    load_cycles = max(100, cycles // 10)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"emulated arm benchmark{' (quick)' if args.quick else ''}: {os.cpu_count()} CPUs, "
          f"load average {load}")
    t_start = time.perf_counter()
    arm = build_emulated_arm(topology, seed=args.seed)
    try:
        kinds = ", ".join(f"{sum(1 for n in topology.nodes if n.kind == k)} {k}"
                          for k in dict.fromkeys(n.kind for n in topology.nodes))
        buses = ", ".join(f"{b.name} ({len(topology.nodes_on(b.name))} nodes, "
                          f"{arm.bitrates[b.name] / 1e6:g} Mbit/s)" for b in topology.buses)
        print(f"topology {topology.name}: {kinds}; buses {buses}; seed {arm.topology.seed}")
        print(f"idle arm, no controller: after the boot one NMT 'start all' on the host bus, no "
              f"node variable read; drives not commanded (they hold); lockstep on the host "
              f"SYNC every {period_us / 1e3:g} ms, every host TPDO an expected response "
              f"({len(arm.expected_responses().cob_ids)} per cycle)")
        arm.nmt()
        arm.run_lockstep(WARM_UP_CYCLES)
        speed = speed_run(arm, cycles)
        loads = load_run(arm, load_cycles)
        errors = list(arm.loop.errors)
        boot_s = arm.boot_wall_s
    finally:
        arm.close()
    base = core_baseline(max(2_000, cycles * 4), period_us)

    rate = speed.cycles_per_s
    base_text = (f"emulation core alone, 10 EmulatedNodes × 3 TPDOs: {base.cycles_per_s:,.0f} "
                 f"cycles/s = {base.cycles_per_s / real_time:,.0f}× real time "
                 f"({base.cycles:,} cycles, {base.timeouts} time-outs)"
                 if base is not None else "EmulatedNode not available")
    rows = [
        Row(f"lockstep, idle arm ({len(topology.nodes)} nodes, {len(topology.buses)} buses)",
            f"{rate:,.0f} cycles/s = {rate / real_time:,.0f}× real time at "
            f"{period_us / 1e3:g} ms; {speed.timeouts} time-outs, {len(errors)} node errors",
            base_text, f"≥ {TARGET_CYCLES_PER_S:,.0f} cycles/s, 0 time-outs, 0 errors",
            rate >= TARGET_CYCLES_PER_S and speed.timeouts == 0 and not errors),
        Row("CPU time per cycle (process_time, all threads)",
            f"{speed.cpu_s / speed.cycles * 1e3:.3f} ms "
            f"(wall {speed.wall_s / speed.cycles * 1e3:.3f} ms)",
            (f"core alone {1e3 / base.cycles_per_s:.3f} ms wall per cycle"
             if base is not None else ""), "(informative)", None),
        Row("boot (power-on to both drive buses running)", f"{boot_s:.2f} s wall, bench time "
            "frozen", "", "(informative)", None),
    ]
    for name in arm.hubs:
        per_cycle = speed.frames[name] / speed.cycles
        mean, peak, _frames = loads[name]
        rows.append(Row(
            f"bus {name}: frames per cycle, load at {arm.bitrates[name] / 1e6:g} Mbit/s",
            f"{per_cycle:.1f} frames/cycle; load mean {mean:.2f} %, peak {peak:.2f} % "
            f"(one {period_us / 1e3:g} ms window)",
            "", f"< {TARGET_LOAD_PERCENT:g} % (SPEC §6)", peak < TARGET_LOAD_PERCENT))
    _print_table(rows)
    print(f"  ({speed.cycles:,} timed cycles = {speed.cycles * period_us / 1e6:,.0f} s of bench "
          f"time after {WARM_UP_CYCLES} warm-up cycles; bus load over {load_cycles:,} more "
          f"cycles with BusLoadMeter taps; baseline in the same run; "
          f"{time.perf_counter() - t_start:.0f} s)")
    if errors:
        print(f"  first node error: {errors[0]}")
    failed = [r.measurement for r in rows if r.verdict is False]
    print(f"  {len(rows) - len(failed)} of {len(rows)} rows pass or are informative")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
