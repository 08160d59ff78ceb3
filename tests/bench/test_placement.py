"""CPU placement of a lockstep run (hil/bench/placement.py): two CPUs claimed by lock files,
the bench and its helpers pinned apart, everything given back."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from hil.bench.placement import ENV_SWITCH, CpuPlacement, pin_process

pytestmark = pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                                reason="needs two CPUs in this process's affinity mask")


def _threads_affinity() -> dict[int, set[int]]:
    return {int(t): os.sched_getaffinity(int(t)) for t in os.listdir("/proc/self/task")}


def test_claims_two_cpus_once_and_again_after_release(tmp_path: Path) -> None:
    first = CpuPlacement.claim(tmp_path)
    assert first is not None and first.bench_cpu != first.other_cpu
    assert {first.bench_cpu, first.other_cpu} <= os.sched_getaffinity(0)
    assert CpuPlacement.claim(tmp_path) is None  # both locks held: a second bench waits
    first.release()
    again = CpuPlacement.claim(tmp_path)
    assert again is not None
    again.release()


def test_another_process_holding_a_cpu_leaves_placement_to_the_kernel(tmp_path: Path) -> None:
    """With all but one CPU claimed elsewhere, nothing is pinned."""
    allowed = sorted(os.sched_getaffinity(0))
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import fcntl, sys, time\n"
         f"fs = [open(r'{tmp_path}/cpu%d.lock' % c, 'ab') for c in {allowed[1:]!r}]\n"
         "[fcntl.flock(f, fcntl.LOCK_EX) for f in fs]\n"
         "print('held', flush=True); time.sleep(30)\n"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        assert CpuPlacement.claim(tmp_path) is None
    finally:
        holder.kill()
        holder.wait()
    placement = CpuPlacement.claim(tmp_path)  # its locks went with it
    assert placement is not None
    placement.release()


def test_switched_off_by_the_environment(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(ENV_SWITCH, "off")
    assert CpuPlacement.claim(tmp_path) is None


def test_pins_apart_and_gives_every_thread_its_cpus_back(tmp_path: Path) -> None:
    before = os.sched_getaffinity(0)
    helper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    placement = CpuPlacement.claim(tmp_path)
    assert placement is not None
    started = threading.Event()
    stop = threading.Event()
    late: list[int] = []

    def worker() -> None:
        late.append(threading.get_native_id())
        started.set()
        stop.wait(10)

    thread = threading.Thread(target=worker)
    try:
        placement.pin([helper.pid])
        assert all(cpus == {placement.bench_cpu} for cpus in _threads_affinity().values())
        assert os.sched_getaffinity(helper.pid) == {placement.other_cpu}
        thread.start()  # started while pinned: inherits the bench's CPU
        assert started.wait(5)
        assert os.sched_getaffinity(late[0]) == {placement.bench_cpu}
        placement.release()
        assert all(cpus == before for cpus in _threads_affinity().values())
        assert os.sched_getaffinity(late[0]) == before
    finally:
        stop.set()
        if thread.ident is not None:
            thread.join()
        helper.kill()
        helper.wait()
        pin_process(os.getpid(), before)


def test_pinning_a_process_that_is_gone_is_no_error() -> None:
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    pin_process(gone.pid, {0})
