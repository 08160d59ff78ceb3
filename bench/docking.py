"""Issue #6's benchmarks: the whole docking bench with its controller, each beside a baseline.

1. Lockstep speed of the Fig. 8 run. The built-in ``fig8_paper`` scenario runs the way
   ``hil run`` runs it (``run_scenario``): the emulated arm, the plant and the controller as
   a separate process on the host bus over the bridge, lockstep. Reported: bench s of the
   control phase, its wall s, the real-time factor (bench s / control-phase wall s, what the
   record says), lockstep time-outs, the run's verdict; per control cycle the wall time and
   the CPU time of the bench process and of the controller process (``process_time`` and
   ``RUSAGE_CHILDREN`` around the run, so boot included). Target ≥ 20× real time, judged on
   the median of ``LOCKSTEP_RUNS`` runs (its row is that run's; every factor is printed):
   one run's factor moves ±15 % from run to run on a shared 2-vCPU machine. Baseline: the
   same arm idle, no controller (bench/arm.py's ``speed_run``).
2. Wall time of ``hil accept``: the default acceptance suite as users run it (``python -m
   hil.cli accept -o DIR`` in a subprocess), its total wall s, runs, suite verdict and wall
   s per run. Baseline: the runs' bench s summed (what real time would take). Issue #6 gives
   no number: informative.
3. Real-time SYNC jitter with arm and controller: ``fig8_paper`` cut to 30 s of bench time,
   ``mode=realtime``, a tap on the host hub taking ``perf_counter`` at every SYNC the bench
   sends. Reported: |period error| p50/p99/max and the drift (phase error of the last SYNC
   against first + k·T). Target p99 ≤ 1 ms, the target of ``bench core``'s real-time SYNC
   row (issue #3). Baseline: the same tap on the idle arm in real time, no controller, for
   as many cycles.

4. The emulator's own lateness in real time (issue 19): the run of 3 again beside
   ``scripts/cpu_hog.py --procs 2`` (two busy processes). Reported from the run's record
   (``timing.emulator_lateness``): the stalls beyond the loop's tolerance (held, policy
   hold-and-resume: no device sees them) and the lateness of every frame the emulator sent,
   p50/p99/max per bus. Baseline: the same figures of the quiet run of 3. Informative.

``python -m bench docking [--quick] [--skip-accept] [--out DIR]``. ``--quick``: the Fig. 8
run cut to 20 s (its measurements dropped), ``hil accept -k fault_`` only, 20 s of real
time. ``--out DIR`` keeps the run directories (default: a temporary directory, removed).
Takes several minutes; not in the default ``python -m bench`` set.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can

from bench import arm as arm_bench
from bench.arm import Row
from bench.timebase import Stats
from hil.assembly import build_emulated_arm
from hil.bench.runner import Bench, BenchResult
from hil.bench.session import build_settings, run_scenario
from hil.canopen.hub import Direction
from hil.canopen.lateness import LatenessSummary
from hil.scenario import RunRecord, Scenario, load_scenario
from hil.topology import Topology

SCENARIO = "fig8_paper"
TARGET_REALTIME_FACTOR = 20.0
TARGET_SYNC_P99_MS = 1.0  # the same target as bench core's real-time SYNC row (issue #3)
QUICK_LOCKSTEP_S = 20.0  # s of bench time of the --quick Fig. 8 run
REALTIME_S = 30.0  # s of bench time of the real-time run
QUICK_REALTIME_S = 20.0
BASELINE_CYCLES = 400  # idle-arm lockstep cycles (after bench/arm.py's warm-up)
LOCKSTEP_RUNS = 3  # Fig. 8 lockstep runs; the row is the median one's
QUICK_ACCEPT_PATTERN = "fault_"
SYNC_COB_ID = 0x080
NMT_COB_ID = 0x000
NMT_RESETS = (0x81, 0x82)  # reset node, reset communication
HOG_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "cpu_hog.py"
HOG_PROCS = 2  # the load: two busy processes on the bench's machine
BASELINE_SLACK_S = 15.0  # s of wall clock beyond N periods for the idle real-time baseline

Say = Callable[[str], None]


def _say(text: str) -> None:
    """Progress on stderr, so stdout is the table only."""
    print(f"[bench docking] {text}", file=sys.stderr, flush=True)


# ====================================================================== figures


@dataclass
class CpuSplit:
    """CPU seconds over a whole run (boot included): this process, waited-for children."""

    bench_s: float
    controller_s: float


@dataclass
class SyncFigures:
    """SYNC send times seen by a tap: |period error| statistics and drift, in ms.

    A period containing an NMT reset (the controller's boot resets communication, and the
    SYNC producer restarts its period then: a phase step, CANopen behaviour) is left out,
    and the drift is taken from the first SYNC after the last reset."""

    count: int
    period: Stats
    drift_ms: float
    spanning_reset: int = 0  # periods left out

    @classmethod
    def of(cls, times_ns: Sequence[int], period_us: int,
           resets_ns: Sequence[int] = ()) -> SyncFigures:
        """From consecutive SYNC times and NMT reset times (ns, one clock)."""
        period_ms = period_us / 1e3
        errors, spanning = [], 0
        for a, b in itertools.pairwise(times_ns):
            if any(a < r <= b for r in resets_ns):
                spanning += 1
            else:
                errors.append((b - a) / 1e6 - period_ms)
        last = max(resets_ns, default=None)
        tail = [t for t in times_ns if last is None or t > last]
        drift = ((tail[-1] - tail[0]) / 1e6 - (len(tail) - 1) * period_ms
                 if tail else float("nan"))
        return cls(len(times_ns), Stats.of(errors), drift, spanning)

    def text(self) -> str:
        p = self.period
        return (f"p50 {p.p50:.3f} p99 {p.p99:.3f} max {p.max:.2f} ms, "
                f"drift {self.drift_ms:+.2f} ms")


@dataclass
class SyncTrace:
    """What the tap of benchmark 3 saw: SYNC times, whether each fell in the control phase,
    and the times of NMT resets (reset node / reset communication) on the bus."""

    times_ns: list[int] = field(default_factory=list)
    in_control: list[bool] = field(default_factory=list)
    resets_ns: list[int] = field(default_factory=list)

    def control_times(self) -> list[int]:
        return [t for t, c in zip(self.times_ns, self.in_control, strict=True) if c]


@dataclass
class AcceptRun:
    """What ``hil accept`` took and said (from its summary.json)."""

    argv: list[str]
    exit_code: int
    wall_s: float
    outcome: str | None = None  # None: no summary.json
    verdicts: list[str] = field(default_factory=list)
    bench_s: list[float] = field(default_factory=list)
    run_wall_s: list[float] = field(default_factory=list)

    @property
    def runs(self) -> int:
        return len(self.verdicts)


# ====================================================================== rows


def _rate(factor: float) -> str:
    return f"{factor:,.1f}× real time"


def median_run(runs: Sequence[tuple[RunRecord, CpuSplit]]) -> tuple[RunRecord, CpuSplit]:
    """The run with the median real-time factor; one without a factor counts as slowest."""
    ranked = sorted(runs, key=lambda run: run[0].timing.realtime_factor or 0.0)
    return ranked[(len(ranked) - 1) // 2]


def lockstep_rows(record: RunRecord, period_s: float, baseline: arm_bench.SpeedRun | None,
                  cpu: CpuSplit | None = None,
                  all_runs: Sequence[RunRecord] = ()) -> list[Row]:
    """Rows of benchmark 1 from the Fig. 8 record (the median of `all_runs`, if given) and
    the idle-arm baseline."""
    t = record.timing
    factor = t.realtime_factor
    base = ""
    if baseline is not None:
        base = (f"idle arm, no controller (bench/arm.py speed_run): "
                f"{baseline.cycles_per_s:,.0f} cycles/s = "
                f"{_rate(baseline.cycles_per_s * period_s)} ({baseline.cycles:,} cycles, "
                f"{baseline.timeouts} time-outs)")
    runs = list(all_runs) or [record]
    ran = all(r.verdict in ("PASS", "FAIL") and r.timing.realtime_factor is not None
              and r.timing.bench_s for r in runs)
    if factor is not None and t.bench_s:
        control_wall = t.bench_s / factor
        other = (t.wall_s or 0.0) - control_wall
        figure = (f"{_rate(factor)}: {t.bench_s:.1f} bench s in {control_wall:.1f} s wall; "
                  f"{t.lockstep_timeouts} time-outs; run {record.verdict}; "
                  f"{other:.1f} s wall outside the control phase")
        if len(runs) > 1:
            each = ", ".join(f"{r.timing.realtime_factor:.1f}×"
                             if r.timing.realtime_factor is not None else r.verdict
                             for r in runs)
            figure = f"median of {len(runs)} runs ({each}): {figure}"
    else:
        figure = f"no control phase (run {record.verdict})"
    ok = ran and factor is not None and factor >= TARGET_REALTIME_FACTOR
    rows = [Row(f"lockstep, {record.name} with the controller over the bridge", figure, base,
                f"≥ {TARGET_REALTIME_FACTOR:g}× real time", ok)]
    if factor is not None and t.bench_s:
        cycles = max(1, round(t.bench_s / period_s))
        wall_ms = t.bench_s / factor / cycles * 1e3
        split = (f"; CPU (whole run incl. boot): bench process {cpu.bench_s / cycles * 1e3:.2f}"
                 f" ms, controller process {cpu.controller_s / cycles * 1e3:.2f} ms"
                 if cpu is not None else "")
        rows.append(Row("  per control cycle", f"wall {wall_ms:.2f} ms{split}",
                        (f"idle arm {baseline.wall_s / baseline.cycles * 1e3:.2f} ms wall, "
                         f"{baseline.cpu_s / baseline.cycles * 1e3:.2f} ms CPU per cycle"
                         if baseline is not None and baseline.cycles else ""),
                        "(informative)", None))
    return rows


def accept_row(run: AcceptRun) -> Row:
    """The row of benchmark 2 (informative; a missing summary fails it)."""
    label = "wall time of `hil accept`" + (f" -k {QUICK_ACCEPT_PATTERN}"
                                          if "-k" in run.argv else "")
    if run.outcome is None:
        return Row(label, f"no summary.json (exit code {run.exit_code}, {run.wall_s:.0f} s)",
                   "", "(informative; issue #6 gives no number)", False)
    per_run = run.wall_s / run.runs if run.runs else float("nan")
    counts = ", ".join(f"{sum(1 for v in run.verdicts if v == k)} {k}"
                       for k in dict.fromkeys(run.verdicts))
    bench = sum(run.bench_s)
    return Row(label,
               f"{run.wall_s:.0f} s wall for {run.runs} runs ({per_run:.1f} s per run); "
               f"suite {run.outcome} ({counts})",
               f"real time: the runs' bench time sums to {bench:,.0f} s "
               f"(= {_rate(bench / run.wall_s if run.wall_s else float('nan'))} overall)",
               "(informative; issue #6 gives no number)", None)


def realtime_row(control: SyncFigures | None, whole: SyncFigures,
                 baseline: SyncFigures | None, period_us: int) -> Row:
    """The row of benchmark 3: judged on the control phase (the controller's cycles)."""
    left_out = (f", {whole.spanning_reset} period(s) spanning an NMT reset left out"
                if whole.spanning_reset else "")
    figure = (f"{control.text()} over {control.count:,} SYNCs of the control phase; whole "
              f"run (boot incl.{left_out}) p99 {whole.period.p99:.3f} max "
              f"{whole.period.max:.2f} ms" if control is not None
              else f"no control phase; whole run {whole.text()}")
    base = (f"idle arm, no controller, {baseline.count:,} SYNCs: {baseline.text()}"
            if baseline is not None else "idle arm baseline did not run")
    # A run whose controller never started its cycles measured an arm without one.
    ok = control is not None and control.period.p99 <= TARGET_SYNC_P99_MS
    return Row(f"real-time SYNC at {period_us / 1e3:g} ms, arm + controller: |period error|",
               figure, base, f"p99 ≤ {TARGET_SYNC_P99_MS:g} ms (as bench core, issue #3)", ok)


def lateness_text(summary: LatenessSummary | None) -> str:
    """One run's emulator lateness: its stalls, then its frames' lateness per bus."""
    if summary is None:
        return "not measured"
    buses = "; ".join(f"{name} p50 {b['p50_ms']:.1f} p99 {b['p99_ms']:.1f} max "
                      f"{b['max_ms']:.1f} ms" for name, b in sorted(summary.buses.items()))
    return (f"{summary.stalls} stall(s) > {summary.tolerance_ms:g} ms held (longest "
            f"{summary.stall_max_ms:.0f} ms, total {summary.stall_total_ms:.0f} ms); frames: "
            f"{buses}")


def lateness_row(hog: BenchResult, quiet: BenchResult | None, procs: int) -> Row:
    """Benchmark 4's row: the real-time run beside the hog, the quiet run as baseline."""
    return Row(f"real-time emulator lateness beside a {procs}-process CPU hog",
               lateness_text(hog.emulator_lateness),
               "quiet run of 3: " + lateness_text(quiet.emulator_lateness if quiet else None),
               "informative (stalls held: policy hold-and-resume)", None)


def format_table(rows: Sequence[Row]) -> str:
    """The table, bench/arm.py's layout (baselines on their own line)."""
    width = max(len(r.measurement) for r in rows)
    fig = max(len(r.figure) for r in rows)
    lines = [f"  {'measurement':<{width}}  {'result':<{fig}}  verdict  target"]
    for row in rows:
        verdict = {True: "PASS", False: "FAIL", None: "-"}[row.verdict]
        lines.append(f"  {row.measurement:<{width}}  {row.figure:<{fig}}  {verdict:<7}  "
                     f"{row.target}")
        if row.baseline:
            lines.append(f"  {'':<{width}}    baseline: {row.baseline}")
    return "\n".join(lines)


# ====================================================================== measurements


def shortened(scenario: Scenario, duration_s: float) -> Scenario:
    """A copy running at most ``duration_s`` of bench time, measurements dropped."""
    return dataclasses.replace(scenario, bench=dataclasses.replace(scenario.bench,
                                                                   duration=duration_s),
                               measurements=())


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def fig8_lockstep(scenario: Scenario, directory: Path) -> tuple[RunRecord, CpuSplit]:
    """Benchmark 1: the scenario through run_scenario, lockstep, with CPU time around it."""
    cpu0, child0 = time.process_time(), _children_cpu_s()
    record = run_scenario(scenario, directory, mode="lockstep", plot=False)
    return record, CpuSplit(time.process_time() - cpu0, _children_cpu_s() - child0)


def idle_lockstep(topology: Topology, cycles: int) -> arm_bench.SpeedRun:
    """Benchmark 1's baseline: bench/arm.py's idle-arm measurement on the same topology."""
    arm = build_emulated_arm(topology)
    try:
        arm.nmt()
        arm.run_lockstep(arm_bench.WARM_UP_CYCLES)
        return arm_bench.speed_run(arm, cycles)
    finally:
        arm.close()


def hil_accept(directory: Path, quick: bool) -> AcceptRun:
    """Benchmark 2: ``hil accept`` in a subprocess, timed; its summary.json read."""
    argv = [sys.executable, "-m", "hil.cli", "accept", "-o", str(directory), "-q"]
    if quick:
        argv += ["-k", QUICK_ACCEPT_PATTERN]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          check=False)
    run = AcceptRun(argv, proc.returncode, time.perf_counter() - t0)
    summary = directory / "summary.json"
    if not summary.is_file():
        if proc.stderr:
            _say(f"hil accept stderr: {proc.stderr.strip()[-2000:]}")
        return run
    data = json.loads(summary.read_text(encoding="utf-8"))
    run.outcome = str(data.get("outcome"))
    for item in data.get("runs", []):
        run.verdicts.append(str(item.get("verdict")))
        run.bench_s.append(float(item.get("bench_s") or 0.0))
        run.run_wall_s.append(float(item.get("wall_s") or 0.0))
    return run


def _sync_tap(trace: SyncTrace, control: Callable[[], bool] = lambda: False,
              ) -> Callable[[can.Message, Direction], None]:
    """A hub tap taking ``perf_counter_ns`` at every SYNC the bench sends and every NMT
    reset (0x81, 0x82) on the bus."""

    def tap(msg: can.Message, direction: Direction) -> None:
        if msg.is_extended_id or msg.is_remote_frame:
            return
        if direction == "tx" and msg.arbitration_id == SYNC_COB_ID:
            trace.times_ns.append(time.perf_counter_ns())
            trace.in_control.append(control())
        elif msg.arbitration_id == NMT_COB_ID and msg.data and msg.data[0] in NMT_RESETS:
            trace.resets_ns.append(time.perf_counter_ns())

    return tap


def realtime_with_controller(scenario: Scenario, directory: Path,
                             ) -> tuple[SyncTrace, BenchResult, Topology]:
    """Benchmark 3: the bench in real time with a SYNC tap added in ``on_ready``."""
    directory.mkdir(parents=True, exist_ok=True)
    settings, _ref, _topology = build_settings(scenario, directory, "realtime")
    trace = SyncTrace()

    def on_ready(bench: Bench) -> None:
        assert bench.arm is not None
        bench.arm.sync_hub.add_tap(_sync_tap(trace, lambda: bench.control_cycle > 0))

    settings = dataclasses.replace(settings, on_ready=on_ready)
    result = Bench(settings, directory).run()
    return trace, result, settings.topology


def idle_realtime(topology: Topology, cycles: int) -> list[int]:
    """Benchmark 3's baseline: the idle arm in real time, the same tap, ``cycles`` SYNCs."""
    trace = SyncTrace()
    times = trace.times_ns
    arm = build_emulated_arm(topology)
    try:
        arm.sync_hub.add_tap(_sync_tap(trace))
        arm.loop.start_realtime()
        arm.nmt()
        deadline = (time.perf_counter() + cycles * topology.sync_period_us / 1e6
                    + BASELINE_SLACK_S)
        while len(times) < cycles and time.perf_counter() < deadline:
            time.sleep(0.05)
    finally:
        arm.close()
    return times[:cycles]


# ====================================================================== main


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line (module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m bench docking", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help=f"Fig. 8 cut to {QUICK_LOCKSTEP_S:g} s, hil accept -k "
                        f"{QUICK_ACCEPT_PATTERN}, {QUICK_REALTIME_S:g} s of real time")
    parser.add_argument("--skip-accept", action="store_true", help="skip `hil accept`")
    parser.add_argument("--out", metavar="DIR", type=Path, default=None,
                        help="keep the run directories here (default: a temporary one)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        return _measure(args, args.out)
    with tempfile.TemporaryDirectory(prefix="bench-docking-") as tmp:
        return _measure(args, Path(tmp))


def _measure(args: argparse.Namespace, root: Path) -> int:
    t_start = time.perf_counter()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    base_scenario = load_scenario(SCENARIO)
    scenario = (shortened(base_scenario, QUICK_LOCKSTEP_S) if args.quick else base_scenario)
    (root / "settings").mkdir(parents=True, exist_ok=True)
    _settings, _ref, topology = build_settings(scenario, root / "settings")
    period_us = topology.sync_period_us
    period_s = period_us / 1e6

    _say(f"1. {SCENARIO} in lockstep with the controller, {LOCKSTEP_RUNS} runs ...")
    runs = []
    for k in range(1, LOCKSTEP_RUNS + 1):
        runs.append(fig8_lockstep(scenario, root / f"fig8_lockstep_{k}"))
        done = runs[-1][0]
        _say(f"   run {k}: {done.verdict}, real-time factor {done.timing.realtime_factor}")
    record, cpu = median_run(runs)
    _say("   idle-arm baseline ...")
    baseline = idle_lockstep(topology, BASELINE_CYCLES)
    rows = lockstep_rows(record, period_s, baseline, cpu, [r for r, _ in runs])

    accept: AcceptRun | None = None
    if not args.skip_accept:
        _say("2. hil accept" + (f" -k {QUICK_ACCEPT_PATTERN}" if args.quick else "")
             + " (subprocess) ...")
        accept = hil_accept(root / "accept", args.quick)
        rows.append(accept_row(accept))

    rt_s = QUICK_REALTIME_S if args.quick else REALTIME_S
    _say(f"3. {SCENARIO} cut to {rt_s:g} s in real time with the controller ...")
    trace, result, rt_topology = realtime_with_controller(shortened(base_scenario, rt_s),
                                                          root / "fig8_realtime")
    ours = SyncFigures.of(trace.times_ns, period_us, trace.resets_ns)
    control_times = trace.control_times()
    control = SyncFigures.of(control_times, period_us) if len(control_times) > 2 else None
    n = len(control_times) if control is not None else len(trace.times_ns)
    _say(f"   {len(trace.times_ns)} SYNCs ({len(control_times)} in the control phase); "
         f"idle-arm baseline in real time, {n} cycles ...")
    idle = idle_realtime(rt_topology, max(2, n))
    idle_figures = SyncFigures.of(idle, period_us) if len(idle) >= 2 else None
    rows.append(realtime_row(control, ours, idle_figures, period_us))

    _say(f"4. the same real-time run beside a {HOG_PROCS}-process CPU hog ...")
    hog = subprocess.Popen([sys.executable, str(HOG_SCRIPT), "--procs", str(HOG_PROCS),
                            "--seconds", str(int(rt_s * 4 + 60))])
    try:
        _trace, hog_result, _topology = realtime_with_controller(
            shortened(base_scenario, rt_s), root / "fig8_realtime_hog")
    finally:
        hog.terminate()
        hog.wait(10)
    rows.append(lateness_row(hog_result, result, HOG_PROCS))

    print(f"docking benchmark{' (quick)' if args.quick else ''}: {os.cpu_count()} CPUs, "
          f"load average {load}; python {sys.version.split()[0]}")
    print(f"scenario {SCENARIO}: topology {topology.name}, SYNC {period_us / 1e3:g} ms, "
          f"controller a separate process on the host bus over the bridge")
    print(format_table(rows))
    for line in footer(args, period_s, record, baseline, accept, scenario, ours, control,
                       result, len(idle), rt_s):
        print(line)
    failed = [r.measurement for r in rows if r.verdict is False]
    end_load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"  (load average at the end {end_load}; {time.perf_counter() - t_start:.0f} s)")
    print(f"  {len(rows) - len(failed)} of {len(rows)} rows pass or are informative")
    return 1 if failed else 0


def footer(args: argparse.Namespace, period_s: float, record: RunRecord,
           baseline: arm_bench.SpeedRun | None, accept: AcceptRun | None, scenario: Scenario,
           ours: SyncFigures, control: SyncFigures | None, result: BenchResult | None,
           idle_count: int, rt_s: float) -> list[str]:
    """The "(N cycles, ...)" lines under the table."""
    t = record.timing
    lines = []
    cycles = f"{round(t.bench_s / period_s):,}" if t.bench_s else "no"
    cut = (f", cut to {scenario.bench.duration:g} s, measurements dropped" if args.quick
           else f", up to {scenario.bench.duration:g} s, stop on {scenario.stop.on}")
    base = (f"; baseline {baseline.cycles:,} idle-arm cycles after "
            f"{arm_bench.WARM_UP_CYCLES} warm-up" if baseline is not None else "")
    lines.append(f"  ({record.name} lockstep{cut}: {cycles} control cycles, "
                 f"{t.wall_s or 0.0:.1f} s wall in all, controller exit "
                 f"{record.controller.exit_code}{base})")
    if record.verdict not in ("PASS", "FAIL") and record.notes:
        lines.append(f"  lockstep run notes: {'; '.join(record.notes)[:500]}")
    if accept is not None:
        cmd = " ".join(["hil", *accept.argv[3:]])
        lines.append(f"  (`{cmd}`: {accept.runs} runs, exit code {accept.exit_code}; "
                     f"per run wall s min {min(accept.run_wall_s, default=0):.1f} max "
                     f"{max(accept.run_wall_s, default=0):.1f})")
    elif args.skip_accept:
        lines.append("  (hil accept skipped: --skip-accept)")
    if result is not None:
        boot = ours.count - (control.count if control else 0)
        lines.append(f"  (real time: {SCENARIO} cut to {rt_s:g} s, measurements dropped: "
                     f"{ours.count:,} SYNCs by a tap on the host hub, perf_counter at the "
                     f"send ({boot:,} during the boot, {result.boot_wall_s:.1f} s wall), "
                     f"{result.bench_s:.1f} s of control; baseline {idle_count:,} SYNCs of "
                     f"the idle arm, same tap)")
        if ours.spanning_reset:
            lines.append(f"  (the controller's boot resets communication (NMT 0x81/0x82): the "
                         f"SYNC producer restarts its period, a phase step; the "
                         f"{ours.spanning_reset} period(s) containing it are left out of the "
                         f"whole-run figure)")
        if result.controller_exit not in (None, 0) and result.bench_s < rt_s - 1e-6:
            last = (result.controller_stderr.strip().splitlines() or ["?"])[-1]
            lines.append(f"  real-time run: the controller exited after {result.bench_s:.2f} s "
                         f"of control, code {result.controller_exit}: {last}")
        if result.errors:
            lines.append(f"  real-time run errors: {'; '.join(result.errors)[:500]}")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
