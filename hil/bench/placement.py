"""CPU placement for a lockstep control phase: the bench process on one CPU, the controller
and the bus-log writer on another.

Why: in lockstep the bench's loop thread is the critical path of every cycle, and on a
2-vCPU machine the kernel often wakes the controller (a socket write of the bench wakes it)
on the CPU the loop thread runs on, where it preempts it. Measured on the full fig8_paper
run (docs/benchmarks.md, session 5): cycle p90 3.2 → 2.4 ms, real-time factor +9 % (median
of alternating runs), and a narrower spread.

Only where it cannot hurt anybody else: a bench pins only when it can claim two CPUs of its
allowed set, each by an exclusive lock file (flock, released when the file closes or the
process dies), so two benches on one machine (two pytest-xdist workers, two `hil run`)
never pin onto the same CPU; a bench that cannot claim two leaves placement to the kernel.
`SRA_HIL_CPU_PLACEMENT=off` switches it off. `release` gives every thread of the bench process
the CPU set the process had before (threads started meanwhile too) and drops the locks.
Real-time runs are not pinned (their jitter is the kernel's scheduling latency; see `bench
core --rt-priority`).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO

__all__ = ["ENV_SWITCH", "CpuPlacement", "default_lock_dir", "pin_process"]

ENV_SWITCH = "SRA_HIL_CPU_PLACEMENT"  # "off": never pin


def default_lock_dir() -> Path:
    """Where benches of this user claim CPUs (one lock file per CPU)."""
    return Path(tempfile.gettempdir()) / f"sra-hil-cpus-{os.getuid()}"


def pin_process(pid: int, cpus: set[int]) -> None:
    """Every thread of process `pid` onto `cpus` (threads it starts later inherit it). A
    thread or process that is gone meanwhile is skipped."""
    with contextlib.suppress(OSError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), cpus)


class CpuPlacement:
    """Two claimed CPUs: `bench_cpu` for this process, `other_cpu` for its helpers."""

    def __init__(self, bench_cpu: int, other_cpu: int, locks: list[IO[bytes]],
                 original: set[int]) -> None:
        self.bench_cpu = bench_cpu
        self.other_cpu = other_cpu
        self._locks = locks
        self._original = original

    @classmethod
    def claim(cls, lock_dir: Path | None = None) -> CpuPlacement | None:
        """Two CPUs nobody else claimed, or None (then nothing is pinned)."""
        if os.environ.get(ENV_SWITCH, "").strip().lower() in ("off", "0", "no", "false"):
            return None
        try:
            allowed = os.sched_getaffinity(0)
        except (AttributeError, OSError):
            return None
        if len(allowed) < 2:
            return None
        directory = default_lock_dir() if lock_dir is None else lock_dir
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
        locks: list[IO[bytes]] = []
        cpus: list[int] = []
        for cpu in sorted(allowed):
            try:
                lock = open(directory / f"cpu{cpu}.lock", "ab")  # noqa: SIM115 (kept)
            except OSError:
                continue
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                lock.close()  # another bench has it
                continue
            locks.append(lock)
            cpus.append(cpu)
            if len(cpus) == 2:
                return cls(cpus[0], cpus[1], locks, set(allowed))
        for lock in locks:
            lock.close()
        return None

    def pin(self, helper_pids: Iterable[int]) -> None:
        """This process onto `bench_cpu`, each helper process onto `other_cpu`."""
        pin_process(os.getpid(), {self.bench_cpu})
        for pid in helper_pids:
            pin_process(pid, {self.other_cpu})

    def release(self) -> None:
        """Every thread of this process back on its former CPU set; the locks dropped.
        (The helpers keep their CPU: they end with the run.)"""
        pin_process(os.getpid(), self._original)
        for lock in self._locks:
            lock.close()
        self._locks = []
