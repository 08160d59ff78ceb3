"""BusLog: the frames go through the shared writer process into the file python-can would
write in-process, with the same bit counts; the file survives a SIGKILL of the bench
process; a bad path or a dead writer is an error naming the file, never a hang."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest

from hil.bench import buslog_writer
from hil.bench.buslog import FLUSH_PERIOD_S, BusLog, BusLogError
from hil.bench.buslog_writer import ERROR_FRAME_BITS
from hil.canopen.busload import frame_bits
from hil.canopen.hub import Direction, Tap
from tests.processes import live_children


class FakeHub:
    """The part of FrameHub a BusLog uses; `feed` plays the hub's dispatch."""

    def __init__(self) -> None:
        self.taps: list[Tap] = []

    def add_tap(self, tap: Tap) -> None:
        self.taps.append(tap)

    def remove_tap(self, tap: Tap) -> None:
        self.taps = [t for t in self.taps if t != tap]

    def feed(self, msgs: list[can.Message], direction: Direction = "tx") -> None:
        for msg in msgs:
            for tap in self.taps:
                tap(msg, direction)


def known_frames(n: int = 300) -> list[can.Message]:
    """Standard and extended, data and remote, 0–8 bytes, rx and tx, two channels."""
    out = []
    for i in range(n):
        size = i % 9
        remote = i % 23 == 5
        out.append(can.Message(
            timestamp=0.001 * i + 1e-6 * (i % 7), arbitration_id=(0x1ABCDE0 + i if i % 11 == 3
                                                                  else 0x080 + i % 0x700),
            is_extended_id=i % 11 == 3, is_remote_frame=remote,
            dlc=size, data=b"" if remote else bytes((i * 7 + k) & 0xFF for k in range(size)),
            is_rx=i % 3 == 0, channel=("vcan0" if i % 2 else 1)))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _in_process(path: Path, msgs: list[can.Message]) -> None:
    logger = can.Logger(str(path))
    for msg in msgs:
        logger.on_message_received(msg)
    logger.stop()


def _via_buslog(path: Path, msgs: list[can.Message]) -> BusLog:
    log = BusLog(path)
    hub = FakeHub()
    log.attach(hub)  # type: ignore[arg-type]
    hub.feed(msgs)
    log.close()
    assert hub.taps == []
    return log


def test_frames_and_bits_equal_the_in_process_computation(tmp_path: Path) -> None:
    msgs = known_frames()
    log = _via_buslog(tmp_path / "bus.blf", msgs)
    assert log.error is None
    assert log.frames == len(msgs)
    assert log.bits == [(m.timestamp, frame_bits(m)) for m in msgs]
    assert log.load_per_cycle([0.0], 0.1, 1_000_000) == [
        100.0 * sum(frame_bits(m) for m in msgs if m.timestamp < 0.1 - 1e-9) / 1e5]


@pytest.mark.parametrize("suffix", [".blf", ".log", ".csv"])
def test_the_file_is_what_can_logger_writes_in_process(tmp_path: Path, suffix: str) -> None:
    msgs = known_frames()
    _via_buslog(tmp_path / f"a{suffix}", msgs)
    _in_process(tmp_path / f"b{suffix}", msgs)
    assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_the_file_reads_back_as_the_frames_sent(tmp_path: Path, suffix: str) -> None:
    msgs = known_frames()
    path = tmp_path / f"bus{suffix}"
    _via_buslog(path, msgs)
    _in_process(tmp_path / f"ref{suffix}", msgs)
    back = list(can.LogReader(str(path)))
    ref = list(can.LogReader(str(tmp_path / f"ref{suffix}")))
    assert len(back) == len(msgs)
    for got, want, sent in zip(back, ref, msgs, strict=True):
        assert got.equals(want, timestamp_delta=None)
        assert got.timestamp == pytest.approx(want.timestamp, abs=1e-9)
        assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame) == (
            sent.arbitration_id, sent.is_extended_id, sent.is_remote_frame)
        assert bytes(got.data) == bytes(sent.data) or sent.is_remote_frame
    if suffix == ".blf":  # relative-time formats store times from the first frame
        assert [m.timestamp for m in back] == pytest.approx([m.timestamp for m in msgs],
                                                            abs=1e-6)


def test_logs_share_one_writer_and_leave_no_thread_or_process(tmp_path: Path) -> None:
    threads_before = set(threading.enumerate())
    logs = [BusLog(tmp_path / f"bus_{i}.blf") for i in range(3)]
    assert len({log._writer.pid for log in logs}) == 1
    assert len(live_children()) == 1
    for log in logs:
        log.close()
    assert set(threading.enumerate()) - threads_before == set()
    assert live_children() == set()


def test_several_threads_log_at_once(tmp_path: Path) -> None:
    msgs = known_frames(2000)
    logs: dict[int, BusLog] = {}

    def run(i: int) -> None:
        log = BusLog(tmp_path / f"bus_{i}.blf")
        hub = FakeHub()
        log.attach(hub)  # type: ignore[arg-type]
        for k in range(0, len(msgs), 100):
            hub.feed(msgs[k:k + 100])
            time.sleep(0.01)
        log.close()
        logs[i] = log

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(logs) == [0, 1, 2, 3]
    for i, log in logs.items():
        assert (log.error, log.frames) == (None, len(msgs))
        assert sum(1 for _ in can.LogReader(str(tmp_path / f"bus_{i}.blf"))) == len(msgs)


def test_the_file_is_complete_when_the_bench_process_is_sigkilled(tmp_path: Path) -> None:
    """The child taps N frames, waits longer than a flush period, prints the writer's pid
    and SIGKILLs itself: the writer reads EOF, completes the .blf and exits."""
    n = 5000
    path = tmp_path / "bus.blf"
    code = textwrap.dedent(f"""
        import os, signal, sys, time
        from pathlib import Path
        import can
        from hil.bench.buslog import BusLog, FLUSH_PERIOD_S
        log = BusLog(Path({str(path)!r}))
        tap = log._tap
        for i in range({n}):
            tap(can.Message(timestamp=i * 1e-4, arbitration_id=0x180 + i % 16,
                            data=i.to_bytes(4, "big"), is_extended_id=False), "tx")
        time.sleep(3 * FLUSH_PERIOD_S)
        print(log._writer.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=60, cwd=Path(__file__).resolve().parents[2])
    assert child.returncode == -signal.SIGKILL, child.stderr
    writer = int(child.stdout.split()[0])
    deadline = time.monotonic() + 30.0  # its start, the frames, the stop: a loaded machine
    while _alive(writer) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not _alive(writer), "the writer outlived its parent"
    back = list(can.LogReader(str(path)))
    assert len(back) == n
    assert [int.from_bytes(m.data, "big") for m in back] == list(range(n))
    assert back[-1].timestamp == pytest.approx((n - 1) * 1e-4)


@pytest.mark.parametrize("name", ["no/such/dir/bus.blf", "bus.xyz"])
def test_an_unwritable_path_is_an_error_naming_the_file(tmp_path: Path, name: str) -> None:
    threads_before = set(threading.enumerate())
    path = tmp_path / name
    with pytest.raises(BusLogError, match=str(path).replace(".", r"\.")):
        BusLog(path)
    assert set(threading.enumerate()) - threads_before == set()
    assert live_children() == set()


def test_a_file_the_writer_cannot_open_is_an_error_naming_it_at_close(tmp_path: Path) -> None:
    writer = buslog_writer.acquire()
    try:
        path = tmp_path / "gone" / "bus.blf"
        log_id = writer.open(path)  # the writer's can.Logger fails: no such directory
        writer.send_frames(log_id, [(0.0, 0x80, False, False, False, False, None, 0, b"",
                                     False, False, False)], path)
        frames, bits, error, stop_error = writer.close_log(log_id, path)
    finally:
        buslog_writer.release(writer)
    assert (frames, bits, stop_error) == (0, [], None)
    assert isinstance(error, BusLogError) and str(path) in str(error)


def test_a_dead_writer_is_an_error_naming_the_file_and_close_returns(tmp_path: Path) -> None:
    msgs = known_frames()
    log = BusLog(tmp_path / "bus.blf")
    other = BusLog(tmp_path / "other.blf")
    hub = FakeHub()
    log.attach(hub)  # type: ignore[arg-type]
    hub.feed(msgs[:100])
    os.kill(log._writer.pid, signal.SIGKILL)
    hub.feed(msgs[100:])
    time.sleep(2 * FLUSH_PERIOD_S)
    t0 = time.monotonic()
    log.close()
    other.close()
    assert time.monotonic() - t0 < 5.0
    for broken in (log, other):
        assert isinstance(broken.error, BusLogError)
        assert str(broken.path) in str(broken.error)
        assert "died" in str(broken.error)
    assert live_children() == set()
    fresh = _via_buslog(tmp_path / "fresh.blf", msgs)  # the next log gets a new writer
    assert (fresh.error, fresh.frames) == (None, len(msgs))


def test_error_frames_are_logged_and_counted_at_their_longest(tmp_path: Path) -> None:
    """Nothing is lost: an error frame (a faulty bus, a fault hook) is written like any
    frame and counts ERROR_FRAME_BITS of bus load; the frames after it are still logged."""
    msgs = known_frames(50)
    msgs[20] = can.Message(timestamp=msgs[20].timestamp, is_error_frame=True)
    log = _via_buslog(tmp_path / "bus.blf", msgs)
    assert log.error is None and log.frames == 50
    assert log.bits[20] == (msgs[20].timestamp, ERROR_FRAME_BITS)
    assert [b for _, b in log.bits[21:]] == [frame_bits(m) for m in msgs[21:]]
    back = list(can.LogReader(str(tmp_path / "bus.blf")))
    assert len(back) == 50 and back[20].is_error_frame


def test_the_writer_ignores_sigint_and_has_its_own_process_group(tmp_path: Path) -> None:
    msgs = known_frames()
    log = BusLog(tmp_path / "bus.blf")
    hub = FakeHub()
    log.attach(hub)  # type: ignore[arg-type]
    pid = log._writer.pid
    assert os.getpgid(pid) != os.getpgid(0)  # a terminal's Ctrl-C does not reach it
    hub.feed(msgs[:150])
    log._writer.ping()  # past the writer's start: its own SIGINT handling is in place
    os.kill(pid, signal.SIGINT)
    hub.feed(msgs[150:])
    time.sleep(2 * FLUSH_PERIOD_S)
    assert _alive(pid)
    log.close()
    assert (log.error, log.frames) == (None, len(msgs))
    assert len(list(can.LogReader(str(log.path)))) == len(msgs)


def test_frames_reach_the_writer_within_a_flush_period(tmp_path: Path) -> None:
    log = BusLog(tmp_path / "bus.log")
    hub = FakeHub()
    log.attach(hub)  # type: ignore[arg-type]
    hub.feed(known_frames(10))
    deadline = time.monotonic() + 1.0
    while log._pending and time.monotonic() < deadline:
        time.sleep(0.01)
    assert log._pending == []  # shipped by the flusher, no close needed
    log.close()
    assert log.frames == 10


def test_the_shared_writer_is_released_by_the_last_user() -> None:
    a = buslog_writer.acquire()
    b = buslog_writer.acquire()
    assert a is b and a.users == 2
    buslog_writer.release(a)
    assert _alive(a.pid)
    buslog_writer.release(b)
    assert not _alive(a.pid)
