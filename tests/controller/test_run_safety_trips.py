"""Issue #5: every safety reason makes `sra-controller run` quick-stop within one cycle.

The devices are emulated (tests/controller/run_rig.py: the sra7 arm in real time at the
pose (0, 0, 30, −60, 30, 0, 0)°), each reason is driven through the devices' own fault
hooks or frame faults, and the controller runs unmodified (`RunLoop`, `--hold`: after the
F/T bias of 20 cycles it holds the pose with the impedance active, the state every fault
is injected in). Every timing assertion is read off the host bus (a recorder on the
channel, cut into SYNC cycles; `run_rig.Timeline`):

* "within one cycle": the controller's RPDOs of the SYNC cycle in which the trip
  condition became true on the bus (`run_rig.expected_stop_cycle`: the cycle of the
  trigger frame when it is one of, or comes before, the TPDOs the controller collects for
  that SYNC; the next cycle for a frame that arrives after that cycle's RPDOs) carry
  controlword 0x0002 on all seven axes, every earlier RPDO 0x001F, every later one 0x0002
  with the set-point frozen at the last one streamed (`run_rig.assert_quick_stop`);
* the axes' statuswords (Maestro TPDOs) all show quick stop active, switch on disabled
  or (the faulted axis) fault within 4 cycles;
* exit code 4 (SAFETY_TRIP) with the TripReason's text in `RunResult.reason` and in the
  cycle log's last line {"event": "end", ...}; after `run()` returned nothing from the
  controller is on the bus (its heartbeat 0x77F stopped too).

The triggers and bounds per reason are in each test's docstring. One arm is shared by the
module; each test gets a fresh controller (its boot re-enables the axes after the
previous test's quick stop) and `ArmRig.heal` undoes the test's faults.
"""

from __future__ import annotations

import io
import itertools
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
from run_rig import (
    FT_BASE,
    FT_TOOL_TPDOS,
    ArmRig,
    ControllerRun,
    Finished,
    Timeline,
    assert_axes_stop,
    assert_quick_stop,
    assert_silent_after_exit,
    end_line,
    expected_stop_cycle,
    wait,
)
from run_rig import SYNC as SYNC_ID

from controller.config import ControllerConfig, load_config
from controller.control.safety import TripReason
from controller.runtime.run import Console, ExitCode
from hil.canopen.faults import SYNC, FaultRule

# One bench at a time across xdist workers (tox: --dist loadgroup): real-time runs need
# the CPU a second bench and its controller would take on a 2-core machine.
pytestmark = pytest.mark.xdist_group("bench")

COUNTS_PER_N = 10_000  # the emulated sensor's 0x2021:37/:38 (the controller reads them)
SETTLE_S = 0.15  # hold a few cycles before the fault: the impedance is running
EMCY_BASE = 0x080
HEARTBEAT_BASE = 0x700


@pytest.fixture(scope="module")
def shared_rig() -> Iterator[ArmRig]:
    rig = ArmRig()
    try:
        params = rig.tool_sensor.ft_params
        assert params.counts_per_force == params.counts_per_torque == COUNTS_PER_N
        yield rig
    finally:
        rig.close()


@pytest.fixture
def rig(shared_rig: ArmRig) -> Iterator[ArmRig]:
    shared_rig.heal()
    shared_rig.recorder.clear()
    try:
        yield shared_rig
    finally:
        shared_rig.heal()


@dataclass
class Trial:
    run: ControllerRun
    finished: Finished
    timeline: Timeline
    injected: float  # time.time() of the injection


def trial(rig: ArmRig, tmp_path: Path, config: ControllerConfig,
          inject: Callable[[], None] | None,
          *, hold: bool = True, state: str = "hold",
          reason: TripReason | None = None, console: Console | None = None) -> Trial:
    """A controller run on the rig: wait for `state`, a few cycles, `inject` (None: the
    run trips by itself), the exit (which must be the trip for `reason`, if given:
    checked first, for a clear failure)."""
    run = rig.controller(config, tmp_path / "cycles.jsonl", hold=hold,
                         console=console).start()
    run.wait_state(state)
    injected = time.time()
    if inject is not None:
        time.sleep(SETTLE_S)
        assert run.running, f"the run ended before the fault: {run.finish().result}"
        injected = time.time()
        inject()
    finished = run.finish()
    if reason is not None:
        assert finished.result.reason.startswith(f"{reason.value}: "), (
            finished.result, [line["trips"] for line in run.lines() if line.get("trips")][:1])
    return Trial(run, finished, Timeline(rig.recorder.frames()), injected)


def assert_trip_reported_once(t: Trial, console: str) -> None:
    """The latched trip is one console line; the trips of the later cycles (the cycle
    log has them all) are counted by reason in the safe-stop line (issue 14)."""
    lines = console.splitlines()
    assert sum("SAFETY TRIP" in line for line in lines) == 1, console
    trips = [trip["reason"] for line in t.run.lines() for trip in line.get("trips", ())]
    later = Counter(trips[1:])
    assert len(trips) > 1, trips  # a latched reason: found again in the next cycles
    safe_stop = [line for line in lines if "safe stop:" in line]
    assert len(safe_stop) == 1, console
    for name, n in later.items():
        assert f"{name} ×{n}" in safe_stop[0], (safe_stop, later)


def assert_tripped(rig: ArmRig, t: Trial, reason: TripReason) -> None:
    """Exit 4 after a clean shutdown, the reason recorded, the controller silent."""
    result = t.finished.result
    assert result.code == ExitCode.SAFETY_TRIP, result
    assert result.reason.startswith(f"{reason.value}: "), result.reason
    end = end_line(t.run)
    assert end["exit_code"] == 4 and end["reason"] == result.reason, end
    assert end["state"] == result.final_state == "aborted"
    tripped = [line for line in t.run.lines() if line.get("trips")]
    assert tripped[0]["trips"][0]["reason"] == reason.name.lower(), tripped[0]
    assert_silent_after_exit(rig, t.finished)


def assert_stop_for(t: Trial, trigger: int, faulted: tuple[int, ...] = ()) -> int:
    """Quick stop in the cycle the trigger frame bounds, then the axes stop."""
    cycle = assert_quick_stop(t.timeline, expected_stop_cycle(t.timeline, trigger))
    assert_axes_stop(t.timeline, cycle, faulted=faulted)
    return cycle


def _i32(data: bytes, k: int) -> int:
    return int.from_bytes(data[4 * k:4 * k + 4], "little", signed=True)


def tool_wrench(tl: Timeline, cycle: int) -> tuple[float, ...] | None:
    """The tool sensor's sample of `cycle` in N and N·m (TPDO1–3), None if incomplete."""
    pdos = tl.ft_tool(cycle)
    if any(cob not in pdos for cob in FT_TOOL_TPDOS[:3]):
        return None
    counts = [_i32(pdos[cob], k) for cob in FT_TOOL_TPDOS[:3] for k in (0, 1)]
    return tuple(c / COUNTS_PER_N for c in counts)


def first_sample_over(tl: Timeline, after: float, norm: Callable[[tuple[float, ...]], float],
                      level: float) -> int:
    """Index of the first tool-sensor TPDO of the first cycle (after the injection time)
    whose sample has norm(sample) > level; the cycle before it must be below."""
    start = tl.find(lambda m: m.timestamp >= after)
    assert start is not None
    for cycle in tl.cycles(tl.cycle(start)):
        sample = tool_wrench(tl, cycle)
        if sample is not None and norm(sample) > level:
            previous = tool_wrench(tl, cycle - 1)
            assert previous is not None and norm(previous) < level, previous
            index = tl.find(lambda m: m.arbitration_id in FT_TOOL_TPDOS, tl.sync_index[cycle])
            assert index is not None
            return index
    raise AssertionError(f"no sample over {level} on the bus")


def force(w: tuple[float, ...]) -> float:
    return float(sum(v * v for v in w[:3]) ** 0.5)


def torque(w: tuple[float, ...]) -> float:
    return float(sum(v * v for v in w[3:]) ** 0.5)


# ====================================================================== contact wrench


def test_contact_force_trips_in_the_cycle_of_the_first_sample_over_the_limit(
    rig: ArmRig, tmp_path: Path
) -> None:
    """CONTACT_FORCE: limits.contact_force 300 N, then the tool sensor feels Fz = 500 N
    (`set_true_wrench`). Trigger: the first F/T TPDO of the first SYNC cycle whose raw
    sample exceeds 320 N (300 N plus a margin for the sensor's bias of < 10 N, which the
    controller subtracts; the cycle before it is below). Bound: that cycle's RPDOs."""
    config = rig.config(limits={"contact_force": 300.0})
    t = trial(rig, tmp_path, config,
              lambda: rig.call(lambda: rig.tool_sensor.set_true_wrench(0, 0, 500.0, 0, 0, 0)),
              reason=TripReason.CONTACT_FORCE)
    trigger = first_sample_over(t.timeline, t.injected, force, 320.0)
    assert_stop_for(t, trigger)
    assert_tripped(rig, t, TripReason.CONTACT_FORCE)
    assert "> 300 N" in t.finished.result.reason


def test_contact_torque_trips_in_the_cycle_of_the_first_sample_over_the_limit(
    rig: ArmRig, tmp_path: Path
) -> None:
    """CONTACT_TORQUE: limits.contact_torque 100 N·m, then a pure torque Tx = 200 N·m on
    the tool sensor (no force: the lever-arm correction adds nothing, and the force limit
    is not touched). Trigger: the first F/T TPDO of the first cycle whose raw torque
    exceeds 110 N·m (the bias is < 1 N·m). Bound: that cycle's RPDOs."""
    config = rig.config(limits={"contact_torque": 100.0})
    t = trial(rig, tmp_path, config,
              lambda: rig.call(lambda: rig.tool_sensor.set_true_wrench(0, 0, 0, 200.0, 0, 0)),
              reason=TripReason.CONTACT_TORQUE)
    trigger = first_sample_over(t.timeline, t.injected, torque, 110.0)
    assert_stop_for(t, trigger)
    assert_tripped(rig, t, TripReason.CONTACT_TORQUE)


# ====================================================================== EMCY


@pytest.mark.parametrize("source", ["drive fault via maestro_a", "ft_base"])
def test_emcy_trips_in_the_cycle_of_the_emcy_frame(
    rig: ArmRig, tmp_path: Path, source: str
) -> None:
    """EMCY: (a) an over-current fault of the Elmo drive of joint 3 (`inject_fault`),
    which Maestro A forwards on the host bus as EMCY 0x8311 (axis 3), or (b) EMCY 0x5000
    from the base F/T sensor (`force_emcy`). Injected as a SYNC is dispatched, so the EMCY
    frame goes out right after that SYNC, before the cycle's TPDOs. Trigger: the EMCY
    frame. Bound: the RPDOs of its cycle (it precedes the TPDOs the controller waits for)."""
    if source == "ft_base":
        node, code, cob = rig.node("ft_base"), 0x5000, EMCY_BASE + FT_BASE

        def fault() -> None:
            node.force_emcy(0x5000, 0x01)
            rig.on_undo(lambda: rig.call(lambda: node.clear_error(0x5000)))
    else:
        drive, code, cob = rig.drive(3), 0x8311, EMCY_BASE + 1

        def fault() -> None:
            drive.inject_fault("over_current")

    config = rig.config()
    t = trial(rig, tmp_path, config, lambda: rig.at_next_sync(fault).wait(1.0),
              reason=TripReason.EMCY)
    tl = t.timeline
    code_bytes = code.to_bytes(2, "little")
    trigger = tl.find(lambda m: m.arbitration_id == cob and m.data[:2] == code_bytes)
    assert trigger is not None, f"no EMCY 0x{code:04X} on the bus"
    assert tl.frames[trigger - 1].arbitration_id == SYNC_ID  # right after the SYNC
    assert expected_stop_cycle(tl, trigger) == {tl.cycle(trigger)}
    assert_stop_for(t, trigger, faulted=(3,) if source != "ft_base" else ())
    assert_tripped(rig, t, TripReason.EMCY)
    assert f"EMCY 0x{code:04X}" in t.finished.result.reason
    assert f"from node {cob - EMCY_BASE}" in t.finished.result.reason


# ====================================================================== heartbeat, SYNC


def test_heartbeat_lost_trips_in_the_cycle_its_age_crosses_the_timeout(
    rig: ArmRig, tmp_path: Path
) -> None:
    """HEARTBEAT_LOST: the base F/T sensor stops its heartbeat (`silence_heartbeat`,
    period 100 ms; timeouts.heartbeat 0.3 s, the packaged value, which the rig otherwise
    lengthens for a busy CI machine). The controller measures a heartbeat's age
    in SYNC time: (cycle now − cycle of the last beat) × T. Trigger: the last heartbeat
    frame of node 21, in cycle c. Bound: the age reaches the time-out in cycle
    c + ceil(0.3 / T) = c + 6; "older than" may take one more, so the quick stop must be
    in cycle c + 6 or c + 7 (never earlier: the node was not silent for the time-out)."""
    config = rig.config(timeouts={"heartbeat": load_config().timeouts.heartbeat})
    assert config.timeouts.heartbeat == 0.3
    node = rig.node("ft_base")
    console = io.StringIO()
    t = trial(rig, tmp_path, config,
              lambda: rig.inject(node, "silence_heartbeat", on=True),
              reason=TripReason.HEARTBEAT_LOST, console=Console(stream=console))
    assert_trip_reported_once(t, console.getvalue())
    tl = t.timeline
    hb = HEARTBEAT_BASE + FT_BASE
    last = tl.find_last(lambda m: m.arbitration_id == hb)
    assert last is not None and tl.frames[last].timestamp < t.finished.exit_wall
    c = tl.cycle(last)
    steps = round(config.timeouts.heartbeat / config.period)
    cycle = assert_quick_stop(tl, {c + steps, c + steps + 1})
    assert_axes_stop(tl, cycle)
    assert_tripped(rig, t, TripReason.HEARTBEAT_LOST)
    assert "node 21" in t.finished.result.reason


@pytest.mark.parametrize("timeouts", ["rig", "packaged"])
def test_sync_lost_trips_within_the_sync_timeout_of_wall_clock(
    rig: ArmRig, tmp_path: Path, timeouts: str
) -> None:
    """SYNC_LOST: the host SYNC is dropped at its producer (FaultInjector rule "drop" on
    kind SYNC on the host hub, so no node cycles either). No cycle happens, so "within one
    cycle" is wall clock. Bound: the quick-stop RPDOs of all seven axes go out no earlier
    than timeouts.sync_loss after the last SYNC (the controller waits that long for it)
    and no later than sync_loss + T + 0.1 s: the wait starts after the last cycle's work,
    which is shorter than one period T (its TPDO wait is timeouts.pdo = 40 ms here), plus
    0.1 s for thread scheduling on a loaded CI machine. The controller then exits at once
    (no SYNC, no statusword to wait for).

    "rig": sync_loss 0.5 s, heartbeat 1 s; SYNC is given back right after the exit and
    the buffered quick stop (synchronous RPDOs act at SYNC) stops every axis, seen in
    the first cycles' TPDOs (the nodes' consumers of the controller's heartbeat, 1 s,
    have not yet sent them to pre-operational).
    "packaged": the packaged sync_loss 1 s and heartbeat 0.3 s, the SYNC loss outlasting
    the nodes' heartbeat consumers: the controller's heartbeat falls back to the wall
    clock while SYNC is gone, so no node reports it lost (no EMCY 0x8130 before the quick
    stop) and the recorded reason is the SYNC loss, not a heartbeat EMCY."""
    packaged = load_config().timeouts
    if timeouts == "packaged":
        config = rig.config(timeouts={"sync_loss": packaged.sync_loss,
                                      "heartbeat": packaged.heartbeat})
    else:
        config = rig.config(timeouts={"sync_loss": 0.5})
        assert config.timeouts.heartbeat >= 1.0
    sync_loss = config.timeouts.sync_loss
    t = trial(rig, tmp_path, config, lambda: rig.faults.add(FaultRule("drop", match=[SYNC])),
              reason=TripReason.SYNC_LOST)
    back = time.time()
    rig.faults.clear()  # SYNC again
    tl = t.timeline
    last_sync = tl.frames[tl.sync_index[-1]]
    assert last_sync.timestamp < t.finished.exit_wall - sync_loss
    stop = [r for r in tl.rpdos if r.controlword != 0x001F]
    assert stop, "no quick stop sent"
    cycle = assert_quick_stop(tl, {tl.last_cycle()}, no_sync=True)
    assert cycle == tl.last_cycle()
    delay = tl.frames[stop[0].index].timestamp - last_sync.timestamp
    assert sync_loss <= delay <= sync_loss + config.period + 0.1, delay
    lost = [m for m in tl.frames[tl.sync_index[-1]:stop[0].index]
            if EMCY_BASE < m.arbitration_id < 0x100 and m.data[:2] == b"\x30\x81"]
    assert not lost, f"a node reported the controller's heartbeat lost: {lost}"
    if timeouts == "rig":
        assert wait(lambda: sum(m.arbitration_id == SYNC_ID
                                for m in rig.recorder.frames(back)) >= 5, 3.0)
        after = Timeline(rig.recorder.frames(back))
        assert_axes_stop(after, -1, within=3)  # from the first SYNC back on
    assert_tripped(rig, t, TripReason.SYNC_LOST)


# ====================================================================== F/T sensor


def test_ft_status_error_trips_in_the_cycle_of_the_flagged_sample(
    rig: ArmRig, tmp_path: Path
) -> None:
    """FT_STATUS: the tool sensor's device fault (`force_error`, without its EMCY so that
    the status alone trips) sets status bit 31 in 0x6010. Trigger: the first TPDO4 with
    bit 31 set. Bound: the RPDOs of its cycle."""
    config = rig.config()
    sensor = rig.tool_sensor
    t = trial(rig, tmp_path, config,
              lambda: rig.inject(sensor, "force_error", on=True, emcy=False),
              reason=TripReason.FT_STATUS)
    tl = t.timeline
    status_cob = FT_TOOL_TPDOS[3]
    trigger = tl.find(lambda m: m.arbitration_id == status_cob and bool(m.data[3] & 0x80))
    assert trigger is not None, "no flagged F/T status on the bus"
    assert_stop_for(t, trigger)
    assert_tripped(rig, t, TripReason.FT_STATUS)


def test_stale_ft_samples_trip_in_the_cycle_of_the_third_stale_sample(
    rig: ArmRig, tmp_path: Path
) -> None:
    """FT_STALE: the tool sensor stops publishing (`inject_dropout`: its TPDOs repeat
    the last sample with the same counter, the status clean). ft.stale_cycles = 3.
    Trigger: the TPDO4 of the third consecutive cycle whose sample counter (0x6020) did
    not advance. Bound: the RPDOs of that cycle (not one earlier)."""
    config = rig.config()
    sensor = rig.tool_sensor
    t = trial(rig, tmp_path, config, lambda: rig.inject(sensor, "inject_dropout", on=True),
              reason=TripReason.FT_STALE)
    tl = t.timeline
    status_cob = FT_TOOL_TPDOS[3]
    counters = [(i, int.from_bytes(m.data[4:8], "little")) for i, m in enumerate(tl.frames)
                if m.arbitration_id == status_cob]
    run = 0
    trigger: int | None = None
    for (_, before), (i, now) in itertools.pairwise(counters):
        run = run + 1 if now == before else 0
        if run == config.ft.stale_cycles:
            trigger = i
            break
    assert trigger is not None, "no run of stale samples on the bus"
    assert_stop_for(t, trigger)
    assert_tripped(rig, t, TripReason.FT_STALE)


# ====================================================================== drives


def test_following_error_of_a_drive_trips_on_the_forwarded_emcy(
    rig: ArmRig, tmp_path: Path
) -> None:
    """FOLLOWING_ERROR: an external torque far above the motor's peak on joint 1
    (`set_load_torque`, 20 kN·m against ~6.4 kN·m) pushes it off the held set-point; the
    Elmo drive reports its following error (EMCY 0x8611 on its drive bus, window 0x6065)
    and Maestro A forwards it on the host bus with data[0] = axis 1. The controller reads
    that as joint 1's following error (not as a plain EMCY). Trigger: the forwarded EMCY
    frame, whenever the physics puts it (between SYNCs). Bound: `expected_stop_cycle` —
    its cycle's RPDOs if it came before the TPDOs of that cycle, else the next cycle's."""
    config = rig.config()
    drive = rig.drive(1)

    def following_error(m: can.Message) -> bool:
        return m.arbitration_id == EMCY_BASE + 1 and m.data[:2] == b"\x11\x86"

    # the push ends as the EMCY goes out: the joint then stays within ~0.04 rad of the
    # pose, which the next controller's boot (fault reset, enable) recovers from
    rig.on_frame(following_error, lambda: drive.set_load_torque(0.0))
    t = trial(rig, tmp_path, config,
              lambda: rig.inject(drive, "set_load_torque", joint_Nm=20_000.0),
              reason=TripReason.FOLLOWING_ERROR)
    tl = t.timeline
    trigger = tl.find(following_error)
    assert trigger is not None, "no forwarded following error on the bus"
    assert tl.frames[trigger].data[3] == 1  # the axis
    assert_stop_for(t, trigger, faulted=(1,))
    assert_tripped(rig, t, TripReason.FOLLOWING_ERROR)
    assert "joint 1" in t.finished.result.reason


# ====================================================================== commands


def test_ik_failure_trips_in_the_cycle_of_the_push_it_cannot_follow(
    rig: ArmRig, tmp_path: Path
) -> None:
    """IK_FAILURE: limits.joint_step = 1e-5 rad per cycle (the F/T noise moves the held
    pose by < 1e-6 rad per cycle, so holding works), then Fz = 700 N on the tool sensor
    (under the 800 N contact limit): the admittance's answer in that very cycle, ~0.18 mm
    along the tool axis (its Tustin filter gives ~2.5e-7 m per N in the first cycle for
    M = 500 kg, B = 8e4 N·s/m), needs ~3e-5 rad of joint 3, a step the trajectory
    refuses (nearest branch further than one cycle's step): an IK failure. Trigger: the
    first F/T TPDO of the first cycle whose sample exceeds 350 N. Bound: that cycle's
    RPDOs; the refused set-point is never sent (frozen)."""
    config = rig.config(limits={"joint_step": (1e-5,) * 7})
    t = trial(rig, tmp_path, config,
              lambda: rig.call(lambda: rig.tool_sensor.set_true_wrench(0, 0, 700.0, 0, 0, 0)),
              reason=TripReason.IK_FAILURE)
    trigger = first_sample_over(t.timeline, t.injected, force, 350.0)
    assert_stop_for(t, trigger)
    assert_tripped(rig, t, TripReason.IK_FAILURE)
    assert "step limit" in t.finished.result.reason


def test_joint_step_limit_trips_on_the_first_approach_step(
    rig: ArmRig, tmp_path: Path
) -> None:
    """JOINT_LIMIT: in the docking sequence (no --hold) the approach to the pre-dock pose
    (joints 2 and 6 to 20°) steps at approach_rate_scale × joint_rate × T = 1.7e-3 rad
    per cycle, while limits.joint_step is 1e-4 rad (a valid configuration: the loader
    accepts any joint_step > 0). In hold no command can reach this check (the trajectory
    refuses such a step first, as an IK failure), so the approach is the way in. There is
    no bus trigger (the condition is the controller's own first approach command), so the
    bound is: the quick stop comes in the first RPDOs after the ready state (the second
    cycle of the run: boot → ready, then approach), and no RPDO ever carries a set-point
    other than the start pose: the over-limit step never reaches the bus."""
    config = rig.config(limits={"joint_step": (1e-4,) * 7})
    t = trial(rig, tmp_path, config, None, hold=False, state="aborted",
              reason=TripReason.JOINT_LIMIT)
    tl = t.timeline
    first = tl.cycle(tl.rpdos[0].index)
    cycle = assert_quick_stop(tl, {first + 1})
    start = {r.joint: r.position for r in tl.batch(first)}
    assert all(r.position == start[r.joint] for r in tl.rpdos)
    assert_axes_stop(tl, cycle)
    assert_tripped(rig, t, TripReason.JOINT_LIMIT)
    lines = [line for line in t.run.lines() if line.get("trips")]
    # joints 2 and 6 are to go to 20° (any other joint off the pre-dock goal trips too)
    assert {2, 6} <= {trip["joint"] for trip in lines[0]["trips"]}


# ====================================================================== reboot


@pytest.mark.parametrize("hold", [True, False], ids=["hold", "docking"])
def test_node_reboot_mid_run_aborts_with_a_quick_stop(
    rig: ArmRig, tmp_path: Path, hold: bool
) -> None:
    """watch.on_reboot = "abort": the base F/T sensor power-cycles mid-run (boot-up frame
    0x715 [00]). Trigger: the boot-up frame; bound: `expected_stop_cycle`. It is an abort,
    not a safety trip: exit 1 (ABORTED), as controller_sra7.yaml and docs/cli.md say. The
    reason is the reboot, in the docking sequence and with --hold alike."""
    config = rig.config(watch={"on_reboot": "abort"})
    node = rig.node("ft_base")
    t = trial(rig, tmp_path, config, lambda: rig.inject(node, "power_cycle"),
              hold=hold, state="hold" if hold else "approach")
    tl = t.timeline
    hb = HEARTBEAT_BASE + FT_BASE
    trigger = tl.find(lambda m: m.arbitration_id == hb and bytes(m.data) == b"\x00"
                      and m.timestamp >= t.injected)
    assert trigger is not None, "no boot-up frame"
    assert_stop_for(t, trigger)
    result = t.finished.result
    assert result.code == ExitCode.ABORTED, result
    end = end_line(t.run)
    assert end["exit_code"] == 1 and end["reason"] == result.reason
    assert not [line for line in t.run.lines() if line.get("trips")]  # no safety trip
    assert result.reason == "node ft_base (node 21) rebooted mid-run"
    assert_silent_after_exit(rig, t.finished)
