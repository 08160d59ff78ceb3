"""The bus-log writer process: python-can encoding, file writing and bit counting, off the
bench process's GIL; it also writes the run's record stream (JSON lines,
hil/bench/record_stream.py), for the same reasons.

In lockstep, a writer *thread* cost ~1 ms of every 5.8 ms bench cycle: its Python work
(`can.Logger`, `frame_bits`) competed for the GIL with the loop and the bridge threads. So
the bench process only queues compact tuples (hil/bench/buslog.py) and ships them in
batches to one writer process, which rebuilds each `can.Message` with the same fields,
hands it to `can.Logger` (so the file is byte for byte what an in-process logger writes)
and counts its bits. One process serves every open log of the bench process (an id per
log), because starting a Python that imports `can` costs a few tenths of a second.

Why `subprocess.Popen([sys.executable, "-P", "-m", __name__])` and not multiprocessing:

- not fork: the bench process has threads (loop, bridge, readers) whose locks a forked
  child would inherit held;
- not multiprocessing's "spawn" either: it re-imports the parent's `__main__` as
  `__mp_main__`, which re-runs any unguarded script (a benchmark script, a notebook) in
  the child, and hides the pipe behind its own connection protocol. With a plain pipe the
  lifetime rule is the kernel's: when the bench process ends, even by SIGKILL, the writer
  reads EOF, stops (completes) every open logger and exits, so it never outlives its
  parent and a .blf is always readable;
- Popen's `process_group=0` puts the writer in its own process group: a Ctrl-C in the
  terminal (SIGINT to the foreground group) never reaches it, and it ignores SIGINT
  anyway. It finishes on EOF or on an explicit close, after flushing;
- `-P` and PYTHONPATH: the child imports this very `hil` tree, never one from its cwd.

Lifetime: the process lives while at least one BusLog is open (`acquire`/`release`
count users) and is closed when the last one closes. It is not kept for the life of the
bench process because tests/scenarios/test_bench_shutdown.py asserts that a finished bench
leaves no child process behind; so a bench (its three logs) pays one start. An `atexit`
handler closes a writer still open at interpreter exit.

Protocol, both ways: 4-byte big-endian length, then a pickle. Requests ("open", id, path)
and ("frames", id, [tuple, ...]) have no reply (frame tuples in `FIELDS` order), nor have
("lines_open", id, path) and ("lines", id, [object, ...]) (a JSON-lines file: each object
one line, the batch handed to the kernel at once; ("lines_close", id) → ("lines_closed", id,
first error) after an fsync); ("close",
id) → ("closed", id, frames, times, bits, first error, error of the logger's stop), times
and bits as arrays (compact: a long session has millions of frames); ("ping", 0)
→ ("pong", 0). Nobody waits for the writer's start (~0.3 s): BusLog tries the path
in-process first, so a bad one still raises at construction, and the bench's start is not
delayed. Every wait of the bench side is bounded; a writer that dies or hangs is reported
as a `BusLogError` naming the log file.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import math
import os
import pickle
import select
import signal
import subprocess
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from hil.bench.blf_fast import FastBlf
from hil.canopen.busload import ERROR_FRAME_BITS, logged_frame_bits

__all__ = ["ERROR_FRAME_BITS", "FIELDS", "BusLogError", "WriterProcess", "acquire", "json_line",
           "release"]

FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
          "is_error_frame", "is_rx", "channel", "dlc", "data", "is_fd", "bitrate_switch",
          "error_state_indicator")
"""The `can.Message` fields the python-can writers read, in frame-tuple order."""

START_TIMEOUT_S = 30.0  # s: start + `import can`, on a loaded machine
CLOSE_TIMEOUT_S = 30.0  # s: the frames still in the pipe, then the logger's stop
SEND_TIMEOUT_S = 30.0  # s without the writer taking a byte of a full pipe: it is hung
EXIT_TIMEOUT_S = 30.0  # s to exit after EOF: the frames still in the pipe, the loggers' stop
PIPE_BYTES = 1 << 20  # the pipe to the writer: ~28,000 frames (Linux's default maximum)
WRITER_NICE = 5  # a lower priority (CFS weight ~1/3 of the bench's)
BATCH_FRAMES = 500  # frames per message: a SIGKILL mid-write loses at most one message
_HEADER = 4


class BusLogError(Exception):
    """The writer process cannot serve a log (it died, hung, or refused the file)."""


def _portable(exc: BaseException) -> BaseException:
    """`exc` if it survives pickling, else a RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc


# -- the bench side -----------------------------------------------------------------------


class WriterProcess:
    """The bench process's handle on one writer process; thread safe (one pipe lock)."""

    def __init__(self) -> None:
        root = str(Path(__file__).resolve().parents[2])  # the directory holding `hil`
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-P", "-m", __name__], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, bufsize=0, env=env, close_fds=True, process_group=0)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._wfd = self._proc.stdin.fileno()
        self._rfd = self._proc.stdout.fileno()
        os.set_blocking(self._wfd, False)  # writes wait in select, with a deadline
        with contextlib.suppress(OSError):  # a shipped batch is safe in the kernel even if
            fcntl.fcntl(self._wfd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)  # the writer still starts
        self._lock = threading.Lock()
        self._next_id = 0
        self.users = 0
        self.broken: str | None = None  # why the pipe is unusable, once it is

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def usable(self) -> bool:
        """Neither marked broken nor exited."""
        return self.broken is None and self._proc.poll() is None

    # -- requests (any thread) ------------------------------------------------------------

    def open(self, path: Path) -> int:
        """Have the writer open `path` (it runs `can.Logger(path)`); the log's id. No reply:
        BusLog has tried the path in-process already, so the bench does not wait for the
        writer's start; a failure in the writer comes back with `close_log`."""
        with self._lock:
            self._next_id += 1
            log_id = self._next_id
            self._check(path)
            self._write(pickle.dumps(("open", log_id, str(path))), SEND_TIMEOUT_S, path)
        return log_id

    def ping(self, timeout: float = START_TIMEOUT_S) -> None:
        """Wait until the writer has started and handled every earlier request."""
        with self._lock:
            self._transact(("ping", 0), timeout, Path("(ping)"))

    def send_frames(self, log_id: int, batch: Sequence[tuple[Any, ...]], path: Path) -> None:
        """Ship a batch of frame tuples (no reply: the writer reports at close)."""
        messages = [pickle.dumps(("frames", log_id, batch[i:i + BATCH_FRAMES]),
                                 protocol=pickle.HIGHEST_PROTOCOL)
                    for i in range(0, len(batch), BATCH_FRAMES)]
        with self._lock:
            self._check(path)
            for data in messages:
                self._write(data, SEND_TIMEOUT_S, path)

    def open_lines(self, path: Path) -> int:
        """Have the writer create (truncate) the JSON-lines file `path`; its id. No reply,
        like `open`: a failure comes back with `close_lines`."""
        with self._lock:
            self._next_id += 1
            lines_id = self._next_id
            self._check(path)
            self._write(pickle.dumps(("lines_open", lines_id, str(path))), SEND_TIMEOUT_S,
                        path)
        return lines_id

    def send_lines(self, lines_id: int, items: Sequence[Any], path: Path) -> None:
        """Ship objects to append to the file as JSON lines (no reply)."""
        data = pickle.dumps(("lines", lines_id, list(items)), protocol=pickle.HIGHEST_PROTOCOL)
        with self._lock:
            self._check(path)
            self._write(data, SEND_TIMEOUT_S, path)

    def close_lines(self, lines_id: int, path: Path) -> BaseException | None:
        """Close the file (flushed and fsynced); the first error writing it, if any."""
        with self._lock:
            reply = self._transact(("lines_close", lines_id), CLOSE_TIMEOUT_S, path)
        error: BaseException | None = reply[2]
        return error

    def close_log(self, log_id: int, path: Path) -> tuple[
            int, list[tuple[float, int]], BaseException | None, BaseException | None]:
        """Stop the log: (frames written, bits, first write error, error of the logger's
        stop)."""
        with self._lock:
            reply = self._transact(("close", log_id), CLOSE_TIMEOUT_S, path)
        _, _, frames, times, bits, error, stop_error = reply
        return frames, list(zip(times, bits, strict=True)), error, stop_error

    # -- the pipe (under the lock) --------------------------------------------------------

    def _check(self, path: Path) -> None:
        if self.broken is not None:
            raise BusLogError(f"bus log {path}: {self.broken}")

    def _transact(self, request: tuple[Any, ...], timeout: float, path: Path) -> tuple[Any, ...]:
        self._check(path)
        self._write(pickle.dumps(request, protocol=pickle.HIGHEST_PROTOCOL), timeout, path)
        deadline = time.monotonic() + timeout
        size = int.from_bytes(self._read(_HEADER, deadline, path), "big")
        reply: tuple[Any, ...] = pickle.loads(self._read(size, deadline, path))
        return reply

    def _fail(self, why: str, path: Path) -> BusLogError:
        """Mark the pipe unusable (a half-written or unanswered request desynchronises it),
        stop a hung process, and the error to raise."""
        if self.broken is None:
            code = self._proc.poll()
            if code is None and "timed out" in why:
                self._proc.kill()  # hung: nothing more will come out of it
            elif code is not None:
                why += f" (exit code {code})"
            self.broken = why
        return BusLogError(f"bus log {path}: {self.broken}")

    def _write(self, data: bytes, stall_s: float, path: Path) -> None:
        """All of `data`, waiting while the pipe is full; a writer that takes none of it
        for `stall_s` is hung (a slow one, behind a loaded machine, is waited for)."""
        view = memoryview(len(data).to_bytes(_HEADER, "big") + data)
        deadline = time.monotonic() + stall_s
        while view:
            try:
                view = view[os.write(self._wfd, view):]
                deadline = time.monotonic() + stall_s
            except BlockingIOError:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise self._fail("the bus log writer process timed out", path) from None
                select.select([], [self._wfd], [], min(remaining, 0.5))
            except OSError as exc:  # EPIPE: it is gone
                raise self._fail(f"the bus log writer process died ({exc})", path) from exc

    def _read(self, size: int, deadline: float, path: Path) -> bytes:
        chunks, left = [], size
        while left:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._fail("the bus log writer process timed out", path)
            ready, _, _ = select.select([self._rfd], [], [], min(remaining, 0.5))
            if not ready:
                continue
            chunk = os.read(self._rfd, min(left, 1 << 20))
            if not chunk:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.wait(1.0)  # for its exit code
                raise self._fail("the bus log writer process died", path)
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)

    # -- the end --------------------------------------------------------------------------

    def shutdown(self) -> None:
        """EOF to the writer (it stops any open logger and exits), then reap it."""
        with self._lock:
            if self.broken is None:
                self.broken = "the bus log writer process was shut down"
            for stream in (self._proc.stdin, self._proc.stdout):
                if stream is not None:
                    stream.close()
            try:
                self._proc.wait(EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(EXIT_TIMEOUT_S)


_shared_lock = threading.Lock()
_shared: WriterProcess | None = None


def acquire() -> WriterProcess:
    """The writer process shared by this process's open logs (started if there is none or
    the last one broke or died); pair with `release`."""
    global _shared
    with _shared_lock:
        if _shared is None or not _shared.usable:
            _shared = WriterProcess()
        _shared.users += 1
        return _shared


def release(writer: WriterProcess) -> None:
    """One user fewer; the last one shuts the process down."""
    global _shared
    with _shared_lock:
        writer.users -= 1
        if writer.users > 0:
            return
        if _shared is writer:
            _shared = None
    writer.shutdown()


@atexit.register
def _close_at_exit() -> None:
    """An interpreter exiting with a log still open: EOF closes its file properly."""
    with _shared_lock:
        writer = _shared
    if writer is not None:
        writer.shutdown()


# -- the writer side ----------------------------------------------------------------------


class _Log:
    """One open log in the writer: the python-can logger, the count and the bits."""

    def __init__(self, path: str) -> None:
        import can

        self.frames = 0
        self.times = array("d")  # bench time s of each frame written
        self.bits = array("q")  # its exact bits
        self.error: BaseException | None = None
        self.logger: can.io.MessageWriter | None = None
        try:
            self.logger = can.Logger(path)
        except Exception as exc:  # reported at close; the frames are dropped
            self.error = BusLogError(f"cannot write the bus log {path}: {exc}")
        self._fast = FastBlf.of(self.logger)  # .blf: one struct pack a frame (blf_fast.py)

    def write(self, batch: list[tuple[Any, ...]]) -> None:
        from can import Message

        if self.error is not None or self.logger is None:
            return
        write, add_time, add_bits = (self.logger.on_message_received, self.times.append,
                                     self.bits.append)
        fast = self._fast.add if self._fast is not None else None
        for (timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame,
             is_rx, channel, dlc, data, is_fd, bitrate_switch,
             error_state_indicator) in batch:
            try:
                if fast is not None and channel is None and not (is_error_frame or is_fd):
                    fast(timestamp, arbitration_id, is_extended_id, is_remote_frame, is_rx,
                         dlc, data)
                else:
                    write(Message(timestamp=timestamp, arbitration_id=arbitration_id,
                                  is_extended_id=is_extended_id,
                                  is_remote_frame=is_remote_frame,
                                  is_error_frame=is_error_frame, channel=channel, dlc=dlc,
                                  data=data, is_fd=is_fd, is_rx=is_rx,
                                  bitrate_switch=bitrate_switch,
                                  error_state_indicator=error_state_indicator))
            except Exception as exc:  # a full disk: keep the first error, stop writing
                self.error = exc
                return
            self.frames += 1
            add_time(timestamp)
            # An error frame or a CAN FD frame is logged like any frame; the load it counts:
            # busload.logged_frame_bits.
            add_bits(logged_frame_bits(arbitration_id, is_extended_id, is_remote_frame, is_fd,
                                       is_error_frame, dlc, data))

    def stop(self) -> BaseException | None:
        if self.logger is None:
            return None
        try:
            self.logger.stop()
        except Exception as exc:
            return exc
        return None


def _plain(value: Any) -> Any:
    """JSON types, non-finite floats as the strings nan/inf/-inf (record.json's form)."""
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (math.inf, -math.inf):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def json_line(item: Any) -> bytes:
    """One object as one JSON line (strict JSON, keys in the order given)."""
    return (json.dumps(_plain(item), ensure_ascii=False, allow_nan=False,
                       separators=(",", ":"), default=float) + "\n").encode("utf-8")


class _Lines:
    """One open JSON-lines file in the writer (the record stream)."""

    def __init__(self, path: str) -> None:
        self.error: BaseException | None = None
        self.file: IO[bytes] | None = None
        try:
            self.file = open(path, "wb")  # noqa: SIM115 (closed in close)
        except OSError as exc:
            self.error = exc

    def write(self, items: list[Any]) -> None:
        if self.file is None or self.error is not None:
            return
        try:
            self.file.write(b"".join(json_line(item) for item in items))
            self.file.flush()  # in the kernel now: it survives any process's death
        except (OSError, TypeError, ValueError) as exc:
            self.error = exc

    def close(self, sync: bool = True) -> BaseException | None:
        if self.file is None:
            return self.error
        try:
            self.file.flush()
            if sync:
                os.fsync(self.file.fileno())
            self.file.close()
        except OSError as exc:
            self.error = self.error or exc
        self.file = None
        return self.error


def _read_message(stream: IO[bytes]) -> tuple[Any, ...] | None:
    """The next request, or None at EOF (a request cut short by the parent's death too)."""
    header = stream.read(_HEADER)
    if len(header) < _HEADER:
        return None
    size = int.from_bytes(header, "big")
    data = stream.read(size)
    if len(data) < size:
        return None
    message: tuple[Any, ...] = pickle.loads(data)
    return message


def serve(requests: IO[bytes], replies: IO[bytes]) -> None:
    """Answer requests until EOF; then stop every logger still open, so each file is
    complete whatever happened to the bench process."""
    logs: dict[int, _Log] = {}
    lines: dict[int, _Lines] = {}

    def reply(message: tuple[Any, ...]) -> None:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            replies.write(len(data).to_bytes(_HEADER, "big") + data)
            replies.flush()
        except OSError:
            pass  # the bench process is gone: EOF follows

    try:
        while (message := _read_message(requests)) is not None:
            kind, log_id = message[0], message[1]
            if kind == "lines":
                target = lines.get(log_id)
                if target is not None:
                    target.write(message[2])
            elif kind == "lines_open":
                lines[log_id] = _Lines(message[2])
            elif kind == "lines_close":
                target = lines.pop(log_id, None)
                error = RuntimeError("unknown file") if target is None else target.close()
                reply(("lines_closed", log_id, None if error is None else _portable(error)))
            elif kind == "frames":
                log = logs.get(log_id)
                if log is not None:
                    log.write(message[2])
            elif kind == "open":
                logs[log_id] = _Log(message[2])
            elif kind == "ping":
                reply(("pong", log_id))
            elif kind == "close":
                log = logs.pop(log_id, None)
                if log is None:
                    reply(("closed", log_id, 0, array("d"), array("q"),
                           RuntimeError("unknown log"), None))
                    continue
                stop_error = log.stop()
                error = None if log.error is None else _portable(log.error)
                reply(("closed", log_id, log.frames, log.times, log.bits, error,
                       None if stop_error is None else _portable(stop_error)))
    finally:
        for log in logs.values():
            log.stop()
        for target in lines.values():
            target.close(sync=False)


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # finish on EOF, never half-way
    with contextlib.suppress(OSError):  # a batch job behind a 1 MB pipe: the bench and the
        os.nice(WRITER_NICE)  # controller (deadlines in real time) get the CPU first
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # a stray print must not corrupt the replies
    serve(sys.stdin.buffer, replies)


if __name__ == "__main__":  # run as hil.bench.buslog_writer, so its classes unpickle
    from hil.bench.buslog_writer import main as _main

    _main()
