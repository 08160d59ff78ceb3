"""Issue 19: in real time the emulator's own lateness is never blamed on the controller.

Two short real-time Fig. 8 runs (the emulated arm boots, the controller runs as its own
process) beside a CPU hog:

* the emulation loop stalls on purpose (0.5 s asleep in the loop thread, ten SYNC periods):
  no device raises an EMCY, the controller does not trip, and the record carries the
  stall (policy hold-and-resume) — before, the loop caught the ten missed cycles up in a
  burst and the drives saw the gap as missing set-points;
* the controller really is late (SIGSTOP, so its RPDOs and heartbeat stop while the
  emulator keeps time): for 0.15 s the gap in its set-points goes through the Maestro's
  queue and a drive still reports IP underflow, forwarded by the Maestro; for 0.5 s the
  Maestros report its heartbeat lost — as today.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from drives.elmo import IP_EMCY_CODE
from hil.bench.runner import Bench, BenchResult
from hil.bench.session import build_settings
from hil.canopen.node import EMCY_HEARTBEAT
from hil.scenario import load_scenario

pytestmark = pytest.mark.xdist_group("bench")

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 8.0
LATE_AT_CYCLE = 40  # 2 s into the control phase (50 ms SYNC)
BOOT_AT_CYCLE = 10  # 0.5 s after the bench is up: the controller's boot
LATE_S = 0.5  # ten SYNC periods: far beyond the 10 ms tolerance


@pytest.fixture
def cpu_hog() -> Iterator[None]:
    hog = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "cpu_hog.py"),
                            "--procs", "2", "--seconds", "60"])
    try:
        yield
    finally:
        hog.terminate()
        hog.wait(10)


def _run(tmp_path: Path, late: Callable[[Bench], None],
         at_boot: Callable[[Bench], None] | None = None) -> tuple[BenchResult, float]:
    """The run's result and the bench time (s) at which the bench ended it. ``late`` runs in
    the loop thread at control cycle LATE_AT_CYCLE, ``at_boot`` BOOT_AT_CYCLE SYNCs after
    the bench is up (the controller is booting the arm then)."""
    scenario = load_scenario("fig8_paper")
    scenario = dataclasses.replace(
        scenario, bench=dataclasses.replace(scenario.bench, duration=DURATION_S),
        measurements=())
    settings, _ref, _topology = build_settings(scenario, tmp_path, "realtime")

    def in_control(bench: Bench) -> None:
        if bench.control_cycle >= LATE_AT_CYCLE:
            late(bench)
        else:
            bench.after_cycles(1, lambda: in_control(bench))

    def on_ready(bench: Bench) -> None:
        bench.after_cycles(1, lambda: in_control(bench))
        if at_boot is not None:
            bench.after_cycles(BOOT_AT_CYCLE, lambda: at_boot(bench))

    settings = dataclasses.replace(settings, on_ready=on_ready)
    bench = Bench(settings, tmp_path)
    result = bench.run()
    assert bench._start_us is not None
    return result, bench._start_us / 1e6 + DURATION_S


def _emcy_codes(result: BenchResult, until_s: float) -> list[int]:
    """Codes of the EMCYs (non-zero: error reset excluded) the devices sent on the host bus
    before ``until_s`` (bench time; after it the bench stops the controller, and the
    Maestros rightly report its heartbeat lost)."""
    codes = []
    with can.LogReader(str(result.bus_logs["host"])) as log:
        for msg in log:
            if msg.timestamp >= until_s:
                break
            if 0x081 <= msg.arbitration_id <= 0x0FF and len(msg.data) >= 2:
                code = msg.data[0] | msg.data[1] << 8
                if code:
                    codes.append(code)
    return codes


def _controller_late(result: BenchResult, start_s: float, until_s: float) -> list[float]:
    """Bench times of the SYNCs (from ``start_s``, the control start) after which no set-point
    RPDO of the controller came before the next SYNC: the controller itself was late (a
    busy machine can starve it too), and then the devices' faults are rightly its own."""
    late, last_sync, answered = [], None, True
    with can.LogReader(str(result.bus_logs["host"])) as log:
        for msg in log:
            if msg.timestamp >= until_s:
                break
            cob = msg.arbitration_id
            if cob == 0x080:
                if last_sync is not None and last_sync >= start_s and not answered:
                    late.append(round(last_sync, 3))
                last_sync, answered = msg.timestamp, False
            elif 0x200 <= cob < 0x580 and cob & 0x7F in (1, 2):  # RPDO1-4 of a Maestro
                answered = True
    return late


def test_an_emulator_stall_is_recorded_and_faults_no_device(
        tmp_path: Path, cpu_hog: None) -> None:
    def stall(_bench: Bench) -> None:
        time.sleep(LATE_S)  # in the loop thread: the emulator stalls

    result, end_s = _run(tmp_path, stall, at_boot=stall)
    assert not result.errors, result.errors
    codes = _emcy_codes(result, end_s)
    if codes:
        late = _controller_late(result, end_s - DURATION_S, end_s)
        if late:  # the machine starved the controller: its faults say nothing of the emulator
            pytest.skip(f"the controller itself missed the set-points of SYNC(s) at {late} s "
                        f"(busy machine): EMCYs {[hex(c) for c in codes]} are its own")
    assert codes == []
    assert result.first("safe_stop") is None or result.first("safe_stop").t >= DURATION_S
    lateness = result.emulator_lateness
    assert lateness is not None and lateness.policy == "hold-and-resume"
    assert lateness.stalls >= 2  # one at boot, one in control
    assert lateness.stall_max_ms >= (LATE_S - 0.05) * 1000  # the sleep less one period
    assert "fell behind real time" in lateness.warning()
    assert set(lateness.buses) == {"host", "drive_a", "drive_b"}


@pytest.mark.parametrize(("late_s", "code"), [
    # 3 SYNCs without set-points, heartbeats on time (0.15 + 0.1 s producer < 0.3 s): the
    # gap goes through the Maestro's queue and the drive's IP buffer underflows.
    (0.15, IP_EMCY_CODE),
    # 0.5 s > the Maestros' 0.3 s consumer time of the controller's heartbeat.
    (LATE_S, EMCY_HEARTBEAT),
], ids=["rpdos_late", "heartbeat_late"])
def test_a_late_controller_still_faults_the_devices(
        tmp_path: Path, late_s: float, code: int) -> None:
    def stop_controller(bench: Bench) -> None:
        assert bench.controller is not None and bench.controller.process is not None
        pid = bench.controller.process.pid
        os.kill(pid, signal.SIGSTOP)  # the controller really is late; the emulator is not
        threading.Timer(late_s, os.kill, (pid, signal.SIGCONT)).start()

    result, end_s = _run(tmp_path, stop_controller)
    codes = _emcy_codes(result, end_s)
    assert code in codes, [hex(c) for c in codes]
