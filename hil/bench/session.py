"""One scenario, start to finish: scenario file → bench run → measurements → record and plot.

`run_scenario` is what `hil run`, `hil accept` and the pytest plugin call. The record is
written at the start (verdict ABORTED) and again at the end in a `finally`, so a crash or
Ctrl-C still leaves record.json, the bus logs and the controller's logs in the directory.
Meanwhile the record is streamed (record.stream.jsonl, hil/bench/record_stream.py): a
SIGKILL leaves everything up to ~0.25 s of wall time before it, from which `hil report`
rebuilds the record (hil/scenario/rebuild.py). The stream's end line is written after the
final record.json: a stream without one is a run that did not finish.

What the scenario does not say is derived from the plant file (docs/harness.md): the
drives start at its start pose, which is also the controller's pre-dock pose (the paper's
runs start at the pre-dock pose); the controller's docking numbers (L0 = effector length +
start height, v, seat travel = start height, delay estimate = comm_delay_s, the whole loop)
follow the plant file's nominal set-up, not the scenario's plant overrides or queue depth
(the as-built truth a real controller does not know); the Maestro queue depth is the
scenario's or comm_delay_s / period − 1 (comm_delay_s is the whole loop: the queue plus
the cycle from the RPDO to the next SYNC, `queue_depth_for`). The scenario's controller
overrides come last.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

from hil.bench.actions import fault_action
from hil.bench.controller_config import deep_merge, run_controller_config
from hil.bench.controller_process import CYCLE_LOG_FILE, STDERR_FILE
from hil.bench.record_stream import RecordStream
from hil.bench.runner import (
    Bench,
    BenchResult,
    BenchSettings,
    TimedAction,
    start_pose_topology,
    with_queue_depth,
)
from hil.plant.docking import DockingParameters
from hil.plant.reference import ReferenceRun, load_reference_run
from hil.scenario import (
    ControllerInfo,
    EventLog,
    RecordWriter,
    RunRecord,
    Scenario,
    Series,
    Timing,
    outcome,
)
from hil.scenario.controller_outcome import judge_run, seen_outcome
from hil.scenario.spec import AFTER_EXIT_S
from hil.scenario.stream import STREAM_FILE
from hil.topology import Topology, load_topology

Progress = Callable[[str], None]


#: SYNC cycles of the set-point path outside the Maestro queue: a set-point computed from
#: the sample of SYNC n reaches the Maestro before SYNC n+1, which is when it enters the
#: queue. The plant's ``comm_delay_s`` is the whole loop, sample to motion (docs/harness.md
#: "The loop delay"), so the queue holds that delay less this cycle.
SET_POINT_PATH_CYCLES = 1


def queue_depth_for(loop_delay_s: float, period_s: float) -> int:
    """Maestro queue depth (SYNC periods) for a whole-loop delay: sample → joint motion."""
    return max(1, round(loop_delay_s / period_s) - SET_POINT_PATH_CYCLES)


def _timeline(scenario: Scenario) -> list[TimedAction]:
    items: list[TimedAction] = []
    for entry in scenario.timeline:
        label = entry.fault if entry.action == "fault" and entry.fault else entry.action
        action = (fault_action(entry.fault, dict(entry.args))
                  if entry.action == "fault" and entry.fault else _release)
        at = entry.at
        items.append(TimedAction(
            label=label,
            action=action,
            time_s=at.time if at.kind == "time" else None,
            cycle=at.cycle if at.kind == "cycle" else None,
            event=at.event if at.kind == "event" else None,
            offset_s=at.offset if at.kind == "event" else 0.0,
        ))
    return items


def _release(bench: Bench) -> None:
    bench.release_faults()


def build_settings(scenario: Scenario, directory: Path,
                   mode: str | None = None) -> tuple[BenchSettings, ReferenceRun, Topology]:
    ref = load_reference_run(scenario.plant_path())
    docking = DockingParameters.from_mapping(
        deep_merge(ref.docking.to_mapping(), dict(scenario.bench.plant_overrides)),
        f"{scenario.label}: bench.plant_overrides",
    )
    topology = load_topology(scenario.topology_path()).with_seed(scenario.bench.seed)
    period_s = topology.sync_period_us * 1e-6
    depth = scenario.bench.queue_depth
    if depth is None:
        depth = queue_depth_for(ref.comm_delay_s, period_s)
    topology = start_pose_topology(with_queue_depth(topology, depth), ref.start_joint_angles)
    config = run_controller_config(scenario, directory / "controller.yaml")
    stop = scenario.stop
    settings = BenchSettings(
        name=scenario.name,
        topology=topology,
        docking=docking,
        start_joints=ref.start_joint_angles,
        controller_config=config,
        controller_argv=list(scenario.controller.argv) if scenario.controller.argv else None,
        mode=mode or scenario.bench.mode,
        duration_s=scenario.bench.duration,
        stop_on=stop.on,
        stop_event=stop.event,
        stop_after_s=stop.after,
        after_exit_s=stop.after if stop.on == "controller_exit" else AFTER_EXIT_S,
        timeline=_timeline(scenario),
        frame_loss_seed=scenario.bench.seed,
        reel_interlock=scenario.bench.reel_interlock,
    )
    return settings, ref, topology


def _series(result: BenchResult) -> Series:
    series = Series()
    for row in result.rows:
        series.append(row)
    return series


def _events(result: BenchResult) -> EventLog:
    return EventLog(result.events)


def run_scenario(
    scenario: Scenario,
    directory: str | Path,
    *,
    mode: str | None = None,
    progress: Progress | None = None,
    plot: bool = True,
    log_suffix: str = ".blf",
) -> RunRecord:
    """Run one (expanded) scenario into `directory`; the record is returned and written.
    `log_suffix` picks the bus logs' python-can format (.blf, .asc, .log, .csv, .trc, ...)."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    writer = RecordWriter(out)
    record = RunRecord(scenario=scenario.to_mapping(), seeds={"bench": scenario.bench.seed})
    writer.write(record)
    stream = _open_stream(out, record, log_suffix)
    say = progress or (lambda _text: None)
    t0 = time.perf_counter()
    result: BenchResult | None = None
    try:
        settings, _ref, _topology = build_settings(scenario, out, mode)
        settings = dataclasses.replace(settings, log_suffix=log_suffix)
        record.notes.append(f"mode {settings.mode}; Maestro queue depth "
                            f"{settings.topology.queue_depth} cycles")
        if stream is not None:
            stream.note(record.notes[-1])
        say(f"{scenario.name}: bench up, controller starting ({settings.mode})")
        bench = Bench(settings, out)
        if stream is not None:
            stream.follow(bench)
        result = bench.run()
        if stream is not None:
            stream.controller(result.controller_argv, result.controller_exit,
                              result.controller_stopped)
        series, events = _series(result), _events(result)
        record.series_path = writer.write_series(series)
        record.events = list(events)
        record.bus_logs = {name: path.name for name, path in result.bus_logs.items()}
        seen = seen_outcome(result.controller_exit, stopped_by_bench=result.controller_stopped,
                            events=events, end_t=result.bench_s,
                            cycle_log=out / CYCLE_LOG_FILE)
        record.controller = ControllerInfo(result.controller_argv, result.controller_exit,
                                           result.controller_stderr, seen.to_dict())
        record.measurements = judge_run(scenario.expectation, scenario.measurements, series,
                                        events, seen)
        record.notes += result.errors
        if result.interrupted:
            record.verdict = "ABORTED"
        elif result.errors or not result.rows:
            record.verdict = "ERROR"
        else:
            record.verdict = outcome(record.measurements)
        if plot and len(series):
            from hil.scenario.plots import plot_run

            plot_run(series, events, record.measurements, scenario.measurements,
                     out / "plot.png", title=scenario.name)
        say(f"{scenario.name}: {record.verdict}")
    except KeyboardInterrupt:
        record.verdict = "ABORTED"
        record.notes.append("interrupted (Ctrl-C)")
        raise
    except Exception as exc:
        record.verdict = "ERROR"
        record.notes.append(f"{type(exc).__name__}: {exc}")
    finally:
        wall = time.perf_counter() - t0
        bench_s = result.bench_s if result is not None else None
        control_wall = result.control_wall_s if result is not None else 0.0
        record.timing = Timing(
            wall_s=wall,
            bench_s=bench_s,
            realtime_factor=(bench_s / control_wall) if bench_s and control_wall else None,
            lockstep_timeouts=result.lockstep_timeouts if result is not None else 0,
            emulator_lateness=(result.emulator_lateness.as_dict() if result is not None
                               and result.emulator_lateness is not None else None),
        )
        from hil.scenario.record import now_iso

        record.finished = now_iso()
        writer.write(record)
        if stream is not None:
            problem = stream.close({"verdict": record.verdict, "bench_s": bench_s,
                                    "wall_s": wall})
            if problem is not None:
                record.notes.append(f"record stream: {problem}")
                writer.write(record)
    return record


def _open_stream(out: Path, record: RunRecord, log_suffix: str) -> RecordStream | None:
    """The run's record stream, or None (noted in the record) when it cannot be opened."""
    header = {"scenario": record.scenario, "seeds": record.seeds,
              "versions": record.versions, "started": record.started,
              "log_suffix": log_suffix, "cycle_log": CYCLE_LOG_FILE,
              "controller_stderr": STDERR_FILE}
    try:
        return RecordStream(out / STREAM_FILE, header)
    except Exception as exc:  # the run goes on; only a kill would lose its record
        record.notes.append(f"record stream: {type(exc).__name__}: {exc}")
        return None
