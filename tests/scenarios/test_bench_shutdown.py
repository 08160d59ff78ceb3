"""The bench shuts down cleanly: no process, thread or port left behind, on success, on a
controller that dies, and on Ctrl-C; the record and the bus logs are written every time
(issue 6 "Bench", "Recording — nothing lost")."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hil.bench.placement import CpuPlacement
from hil.bench.session import run_scenario
from hil.scenario import Scenario, load_record, load_scenario
from hil.scenario.controller_outcome import Expectation
from tests.processes import live_children

pytestmark = pytest.mark.xdist_group("bench")


def _short(**bench: object) -> Scenario:
    """fig8_paper without measurements, cut short: the controller is still running when the
    bench ends the run (the outcome expected is ``running``)."""
    scenario = load_scenario("fig8_paper")
    return dataclasses.replace(scenario, measurements=(), expect=Expectation(exit="running"),
                               bench=dataclasses.replace(scenario.bench, **bench))


def _assert_nothing_left(threads_before: set[threading.Thread], run_dir: Path,
                         frames: bool = True) -> None:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (
        set(threading.enumerate()) - threads_before or live_children()
    ):
        time.sleep(0.05)
    assert set(threading.enumerate()) - threads_before == set()
    assert live_children() == set()
    record = load_record(run_dir)
    url = next((arg for arg in record.controller.argv if arg.startswith("ws://")), None)
    if url is not None:  # nobody listens on the bridge's port any more: it can be bound
        port = int(url.rsplit(":", 1)[1].strip("/"))
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is fine
            s.bind(("127.0.0.1", port))
            s.listen(1)
    for name in ("host", "drive_a", "drive_b"):
        log = run_dir / f"bus_{name}.blf"
        assert log.exists()
        count = sum(1 for _ in can.LogReader(str(log)))  # a complete, readable file
        assert count > 0 or not frames


def test_success_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    before = set(threading.enumerate())
    cpus = os.sched_getaffinity(0)
    pinned: list[list[int]] = []
    original_pin = CpuPlacement.pin

    def spy(self: CpuPlacement, pids) -> None:
        pids = list(pids)
        pinned.append(pids)
        original_pin(self, pids)

    monkeypatch.setattr(CpuPlacement, "pin", spy)
    record = run_scenario(_short(duration=4.0), tmp_path, plot=False)
    assert record.verdict == "PASS"
    _assert_nothing_left(before, tmp_path)
    # The CPU placement of the lockstep phase (where two CPUs could be claimed) took the
    # controller and the writer, and every thread has its CPUs back.
    assert all(len(pids) == 2 for pids in pinned)
    assert all(os.sched_getaffinity(int(t)) == cpus for t in os.listdir("/proc/self/task"))


def test_a_controller_that_dies_fails_the_run_with_its_stderr(tmp_path: Path) -> None:
    before = set(threading.enumerate())
    dying = [sys.executable, "-c", "import sys; print('no bus for me', file=sys.stderr); "
             "sys.exit(3)"]
    scenario = _short(duration=4.0)
    scenario = dataclasses.replace(
        scenario, controller=dataclasses.replace(scenario.controller, argv=tuple(dying)))
    record = run_scenario(scenario, tmp_path, plot=False)
    assert record.verdict == "ERROR"
    assert record.controller.exit_code == 3
    assert "no bus for me" in record.controller.stderr_tail
    assert any("exited during its boot with code 3" in note for note in record.notes)
    _assert_nothing_left(before, tmp_path, frames=False)  # bench time never started


def test_ctrl_c_aborts_cleanly_and_keeps_the_record(tmp_path: Path) -> None:
    before = set(threading.enumerate())
    stop = threading.Event()

    def interrupt_once_controlling() -> None:
        """Ctrl-C 2 s of control time into the run (40 lines of the controller's cycle
        log), however fast the lockstep runs: the whole Fig. 8 run is still ahead."""
        log = tmp_path / "controller.cycles.jsonl"
        while not stop.wait(0.02):
            with contextlib.suppress(OSError):
                if log.read_bytes().count(b"\n") >= 40:
                    os.kill(os.getpid(), signal.SIGINT)
                    return

    watcher = threading.Thread(target=interrupt_once_controlling, name="test-ctrl-c")
    watcher.start()
    try:
        record = run_scenario(_short(), tmp_path, plot=False)
    except KeyboardInterrupt:
        record = load_record(tmp_path)
    finally:
        stop.set()
        watcher.join()
    assert record.verdict == "ABORTED"
    assert load_record(tmp_path).verdict == "ABORTED"
    _assert_nothing_left(before, tmp_path)
