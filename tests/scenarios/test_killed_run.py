"""A killed run keeps its record (issue 14, part 2): `hil run fig8_paper` SIGKILLed at
seeded random wall-clock points of its control phase (the bench process alone, and its
whole process group with the controller), then `hil report DIR`; and a SIGINT'ed run.

What "within 1 s of wall time before the kill" is checked against, independently of the
stream: the controller's cycle log (flushed every cycle by the controller, another
process), polled by the test while the run goes. The bench appends the row of SYNC k right
after sending that SYNC, before the controller can have answered it, so when the log
shows cycle k the bench's rows reach cycle k (less one, for a controller that logs in the
microseconds between the SYNC and the row's append). Hence: the stream's last row cycle
must be at least the cycle the log showed 1 s (wall) before the kill, minus 1.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.scenario import Series, load_record
from hil.scenario.rebuild import with_bus_loads
from hil.scenario.stream import STREAM_FILE, read_stream

pytestmark = pytest.mark.xdist_group("bench")

SEED = 14  # the kill points: random.Random(SEED)
PROMISE_S = 1.0  # the record keeps everything up to 1 s of wall time before a kill
START_S = 120.0  # wall clock for the control phase to start on a busy machine
GONE_S = 30.0  # for the controller and the writer to end after the kill
ENV = {**os.environ, "MPLBACKEND": "Agg"}
PERIOD_S = 0.05  # fig8_paper's SYNC period (hil/data/sra7.yaml)


def _kill_points(n: int) -> list[float]:
    """Seeded wall-clock delays after the control start: inside fig8_paper's control phase
    (97 bench-s, ≥ 3 s of wall time at 30× real time), away from its first cycles."""
    rng = random.Random(SEED)
    return [rng.uniform(0.3, 1.2) for _ in range(n)]


def _start(out: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", "fig8_paper", "-o", str(out), "-q",
         "--no-plot"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
        start_new_session=True)  # its own process group, so that it can be killed whole


def _last_cycle(log: Path) -> int | None:
    """The cycle of the cycle log's last complete line."""
    try:
        with open(log, "rb") as handle:
            size = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, size - 16384))
            tail = handle.read()
    except OSError:
        return None
    lines = tail.split(b"\n")[:-1]  # the part after the last newline may be half written
    for line in reversed(lines[-3:]):
        try:
            return int(json.loads(line)["cycle"])
        except (ValueError, KeyError, TypeError):
            continue
    return None


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found |= {int(p) for p in (task / "children").read_text().split()}
        except OSError:
            continue
    return found


def _alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


def _run_and_signal(out: Path, delay_s: float, sig: int, group: bool
                    ) -> tuple[subprocess.Popen[bytes], list[tuple[float, int]], float]:
    """Start the run, wait for its control phase, poll the cycle log for `delay_s`, send
    `sig` (to the process or its group); (process, samples (wall, cycle), signal time)."""
    proc = _start(out)
    log = out / "controller.cycles.jsonl"
    samples: list[tuple[float, int]] = []
    deadline = time.monotonic() + START_S
    while _last_cycle(log) is None:
        assert proc.poll() is None, "hil run ended before its control phase"
        assert time.monotonic() < deadline, "no control phase"
        time.sleep(0.02)
    end = time.monotonic() + delay_s
    while (now := time.monotonic()) < end:
        cycle = _last_cycle(log)
        if cycle is not None:
            samples.append((now, cycle))
        time.sleep(0.02)
    helpers = _children(proc.pid)  # the controller and the bus-log writer
    assert proc.poll() is None, "the run ended before the signal: pick earlier points"
    at = time.monotonic()
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    proc.wait(GONE_S)
    deadline = time.monotonic() + GONE_S
    while any(_alive(pid) for pid in helpers):  # the writer drains the pipe, then exits
        assert time.monotonic() < deadline, f"still alive: {helpers}"
        time.sleep(0.05)
    return proc, samples, at


def _report(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", "report", str(out)],
                          capture_output=True, text=True, timeout=120, env=ENV)


@pytest.mark.parametrize(("index", "group"), [(0, False), (1, True)],
                         ids=["bench process", "process group"])
def test_a_sigkilled_run_keeps_its_record_and_hil_report_rebuilds_it(
        index: int, group: bool, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc, samples, killed = _run_and_signal(out, _kill_points(2)[index], signal.SIGKILL,
                                            group)
    assert proc.returncode == -signal.SIGKILL
    assert load_record(out).measurements == []  # record.json: the start stub only

    stream = read_stream(out / STREAM_FILE)
    assert not stream.finished and stream.skipped == 0
    cycles = stream.series.column("cycle").tolist()
    assert cycles, "no row in the stream"
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # no row lost between
    before = [cycle for wall, cycle in samples if wall <= killed - PROMISE_S]
    reached = before[-1] if before else 0  # the controller's cycle 1 s before the kill
    assert cycles[-1] >= reached - 1, (cycles[-1], reached)
    assert any(e.name == "control_start" for e in stream.events)

    done = _report(out)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    record = load_record(out)
    last_t = stream.last_t
    assert last_t is not None and last_t == pytest.approx(cycles[-1] * PERIOD_S)
    assert record.verdict == "ABORTED" and record.timing.bench_s == last_t
    assert record.finished is None
    outcome, *measured = record.measurements
    assert outcome.name == "controller_outcome" and outcome.verdict == "CUT"
    assert "bench's death" in outcome.note  # the controller still ran at the kill
    assert any(m.verdict == "CUT" for m in measured)  # the windows up to the end
    rebuilt = Series.from_csv(out / "series.csv")
    assert len(rebuilt) == len(cycles)
    assert {"load_host", "load_drive_a", "load_drive_b"} <= set(rebuilt.names)
    assert 0.0 < float(np.max(rebuilt.column("load_host"))) < 100.0
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fig8_paper: ABORTED" in done.stdout and "controller_outcome" in done.stdout
    assert f"bench {last_t:.1f} s" in done.stdout
    assert set(record.bus_logs) == {"host", "drive_a", "drive_b"}


def test_a_sigint_run_records_the_bench_time_it_reached(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc, samples, _ = _run_and_signal(out, _kill_points(3)[2], signal.SIGINT, group=True)
    assert proc.returncode == 4  # ABORTED: the bench caught the Ctrl-C
    record = load_record(out)
    series = Series.from_csv(out / "series.csv")
    last_t = float(series.t[-1])
    assert record.verdict == "ABORTED"
    assert record.timing.bench_s is not None
    assert samples and record.timing.bench_s >= samples[-1][1] * PERIOD_S - PERIOD_S
    # the row of the SYNC the Ctrl-C came after may not have been appended yet
    assert -1e-9 <= record.timing.bench_s - last_t <= PERIOD_S + 1e-9  # rows: t rounded
    stream = read_stream(out)
    assert stream.finished and stream.end is not None
    assert stream.end["verdict"] == "ABORTED" and stream.end["bench_s"] == record.timing.bench_s
    # what a rebuild makes of this stream is the series the run wrote, to the last bit: its
    # rows, and the load_<bus> columns computed again from the bus logs
    rebuilt, notes = with_bus_loads(stream.series, out, record.bus_logs, stream.clock)
    assert notes == [] and rebuilt.names == series.names
    for name in series.names:
        assert np.array_equal(rebuilt.column(name), series.column(name), equal_nan=True), name
