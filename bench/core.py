"""The emulation core's benchmark table, in one run, each figure beside its baseline and target.

Why one table: the core's four promises (a bridge that carries a saturated 1 Mbit/s bus,
sub-millisecond SDO, a real-time SYNC that holds its period, lockstep far faster than
real time) are measured by different modules; run apart, their figures come from
different machine states and cannot be compared. Here they run back to back, each with
the baseline measured in the same run, and one table says which targets hold.

Measurements (the functions of bench/bridge.py and bench/timebase.py, imported):
  - bridge throughput, zero loss: remote client in another process → bench local bus, and
    back; baseline the in-process virtual bus;
  - SDO round trip: expedited upload of 0x1000 from a real EmulatedNode run by the
    `hil device` command logic, in-process (device thread, client on a 2nd virtual bus
    instance) and across the bridge (`hil device` subprocess; client on the bench's local
    bus, and as a second remote client); baseline a plain frame echo across the bridge;
  - real-time SYNC: |period error| of the bench-clock SYNC at 10 ms; baseline
    `send; sleep(period)`;
  - lockstep: cycles/s with 10 EmulatedNodes × 3 TPDOs; baseline minimal hub-API
    responders and real time.

``python -m bench core [--quick]`` (full: ~2.5 min, of which 100 s real-time SYNC).
"""

from __future__ import annotations

import argparse
import io
import os
import queue
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import can

from bench import bridge as bridge_bench
from bench import timebase
from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import close_bus, unique_virtual_channel
from hil.cli import build_parser
from hil.commands import device as device_command

NODE_ID = 5
SDO_REQUEST = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])  # upload 0x1000:00
TARGET_RATE = bridge_bench.TARGET_RATE
TARGET_SDO_MEDIAN_MS = 1.0
TARGET_SYNC_P99_MS = 1.0
TARGET_LOCKSTEP = 500.0
START_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class Profile:
    """How long each part runs."""

    rates: tuple[int, ...]
    seconds_per_rate: float
    round_trips: int
    sync_cycles: int
    lockstep_cycles: int


FULL = Profile((9_000, 15_000, 20_000), 1.0, 1_000, 10_000, 20_000)
QUICK = Profile((9_000,), 0.5, 1_000, 500, 2_000)


@dataclass
class Row:
    """One line of the table."""

    measurement: str
    figure: str
    baseline: str
    target: str
    verdict: bool | None  # None: informative, no target


# -- SDO round trips ------------------------------------------------------------------------------


def sdo_round_trips(bus: can.BusABC, n: int, node_id: int = NODE_ID) -> list[float]:
    """Seconds per expedited upload of 0x1000 (request sent → its response received)."""
    request = can.Message(arbitration_id=0x600 + node_id, data=SDO_REQUEST, is_extended_id=False)
    answer_id = 0x580 + node_id
    out: list[float] = []
    for i in range(n):
        t0 = time.perf_counter()
        bus.send(request)
        while True:
            msg = bus.recv(2.0)
            if msg is None:
                raise RuntimeError(f"no SDO answer to request {i}")
            if msg.arbitration_id == answer_id and bytes(msg.data[1:4]) == b"\x00\x10\x00":
                break
        out.append(time.perf_counter() - t0)
    return out


def canopen_round_trips(bus_kwargs: dict[str, str], n: int) -> list[float]:
    """Seconds per `SdoClient.upload(0x1000, 0)` of canopen (the controller's master)."""
    import canopen

    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(ignore_config=True, **bus_kwargs)
    try:
        node = net.add_node(NODE_ID, canopen.ObjectDictionary())
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            node.sdo.upload(0x1000, 0)
            out.append(time.perf_counter() - t0)
        return out
    finally:
        net.disconnect()


def _warm(fn: Callable[[int], list[float]], n: int) -> list[float]:
    fn(50)
    return fn(n)


@contextmanager
def device_thread(channel: str) -> Iterator[None]:
    """`hil device generic` by its command logic, in a thread of this process."""
    args = build_parser().parse_args(
        ["device", "generic", "--node-id", str(NODE_ID), "-i", "virtual", "-c", channel])
    stop, out = threading.Event(), io.StringIO()
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(
        device_command.run(args, stop=stop, out=out)), name="bench-device")
    thread.start()
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while "real time" not in out.getvalue():
            if not thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"device thread did not start: {out.getvalue()!r}")
            time.sleep(0.01)
        yield
    finally:
        stop.set()
        thread.join(10)
    if result != [0]:
        raise RuntimeError(f"device thread ended with {result}: {out.getvalue()!r}")


@contextmanager
def device_process(url: str) -> Iterator[None]:
    """`python -m hil.cli device generic` on the bridge, ended with SIGTERM (exit 0 expected)."""
    with tempfile.TemporaryFile("w+", encoding="utf-8") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "device", "generic", "--node-id", str(NODE_ID),
             "-i", "remote", "-c", url],
            stdout=subprocess.PIPE, stderr=err, text=True,
        )
        lines: queue.Queue[str] = queue.Queue()

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.put(line)

        reader = threading.Thread(target=read, name="bench-device-stdout")
        reader.start()
        try:
            try:
                banner = lines.get(timeout=START_TIMEOUT_S)
            except queue.Empty:
                banner = ""
            if "real time" not in banner:
                err.seek(0)
                raise RuntimeError(f"hil device did not start: {banner!r} {err.read()!r}")
            yield
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                rc = proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
            reader.join(5)
        if rc != 0:
            err.seek(0)
            raise RuntimeError(f"hil device exited with {rc}: {err.read()!r}")


def _ms(samples: Sequence[float]) -> tuple[float, float, float]:
    ms = sorted(s * 1e3 for s in samples)
    return statistics.median(ms), ms[min(len(ms) - 1, int(0.99 * len(ms)))], ms[-1]


def _rtt_text(samples: Sequence[float]) -> str:
    median, p99, worst = _ms(samples)
    return f"median {median:.3f} p99 {p99:.3f} max {worst:.2f} ms"


# -- the parts --------------------------------------------------------------------------------


def bridge_rows(bridge: LoopbackBridge, p: Profile) -> list[Row]:
    """Zero-loss throughput through the bridge both ways, virtual bus as the baseline."""
    virtual = [bridge_bench.throughput_virtual(r, p.seconds_per_rate) for r in p.rates]
    base = max((r.target for r in virtual if r.holds and r.target), default=0.0)
    rows = []
    for name, fn in (("in: remote client process → bench", bridge_bench.throughput_bridge_in),
                     ("out: bench → remote client process", bridge_bench.throughput_bridge_out)):
        results = [fn(bridge, r, p.seconds_per_rate) for r in p.rates]
        best = max((r.target for r in results if r.holds and r.target), default=0.0)
        at_target = next(r for r in results if r.target == TARGET_RATE)
        rows.append(Row(
            f"bridge {name}",
            f"holds {best:,.0f} frames/s (at {TARGET_RATE:,}: {at_target.lost} lost, "
            f"lag {at_target.lag_s * 1e3:.1f} ms)",
            f"virtual holds {base:,.0f}",
            f"≥ {TARGET_RATE:,} frames/s, 0 lost",
            best >= TARGET_RATE,
        ))
    return rows


def sdo_rows(bridge: LoopbackBridge, p: Profile) -> list[Row]:
    n = p.round_trips
    channel = unique_virtual_channel("bench-core-sdo")
    with device_thread(channel):
        client = can.Bus(interface="virtual", channel=channel)
        try:
            in_process = _warm(lambda k: sdo_round_trips(client, k), n)
        finally:
            client.shutdown()
    frame_echo = bridge_bench.rtt_cross_process(bridge, n)
    with device_process(bridge.url):
        local = bridge.open_local_bus()
        try:
            across = _warm(lambda k: sdo_round_trips(local, k), n)
        finally:
            close_bus(local)
        remote = bridge.open_remote_bus()
        try:
            two_hops = _warm(lambda k: sdo_round_trips(remote, k), n)
        finally:
            close_bus(remote)
        with_canopen = canopen_round_trips({"interface": "remote", "channel": bridge.url}, n)
    echo_text = f"plain frame echo across the bridge: {_rtt_text(frame_echo)}"
    target = f"median ≤ {TARGET_SDO_MEDIAN_MS:g} ms"
    rows = [
        Row("SDO upload 0x1000, in-process (device thread)", _rtt_text(in_process),
            "", target, _ms(in_process)[0] <= TARGET_SDO_MEDIAN_MS),
        Row("SDO upload 0x1000, `hil device` process ↔ bench bus",
            _rtt_text(across), echo_text, target, _ms(across)[0] <= TARGET_SDO_MEDIAN_MS),
        Row("SDO upload 0x1000, `hil device` process ↔ remote client",
            _rtt_text(two_hops), "", target, _ms(two_hops)[0] <= TARGET_SDO_MEDIAN_MS),
        Row("  the same through canopen's SdoClient", _rtt_text(with_canopen),
            "", "(informative)", None),
    ]
    return rows


def sync_row(p: Profile, rt_priority: int | None = None) -> Row:
    ours, naive, policy = timebase.measure_realtime_under(rt_priority, p.sync_cycles, 10_000)
    ok = ours.period.p99 <= TARGET_SYNC_P99_MS and ours.received == p.sync_cycles
    return Row(
        "real-time SYNC at 10 ms: |period error|",
        f"p50 {ours.period.p50:.3f} p99 {ours.period.p99:.3f} max {ours.period.max:.2f} ms, "
        f"drift {ours.drift_ms:+.2f} ms",
        f"send; sleep(period): p99 {naive.period.p99:.3f} ms, drift {naive.drift_ms:+.1f} ms"
        f" ({policy})",
        f"p99 ≤ {TARGET_SYNC_P99_MS:g} ms over 10,000 cycles"
        + (f" (quick: {p.sync_cycles:,})" if p.sync_cycles < 10_000 else ""),
        ok,
    )


def lockstep_row(p: Profile) -> Row:
    factory = timebase.emulated_node_factory()
    if factory is None:
        return Row("lockstep, 10 EmulatedNodes × 3 TPDOs", "EmulatedNode not available", "",
                   f"≥ {TARGET_LOCKSTEP:,.0f} cycles/s", False)
    ours = timebase.measure_lockstep(factory, label="EmulatedNode", nodes=10, tpdos=3,
                                     cycles=p.lockstep_cycles)
    minimal = timebase.measure_lockstep(timebase.MinimalResponder, label="minimal", nodes=10,
                                        tpdos=3, cycles=p.lockstep_cycles)
    return Row(
        "lockstep, 10 EmulatedNodes × 3 TPDOs",
        f"{ours.cycles_per_s:,.0f} cycles/s = {ours.cycles_per_s / 100:.0f}× real time, "
        f"{ours.timeouts} time-outs",
        f"minimal hub-API responders {minimal.cycles_per_s:,.0f} cycles/s; real time 100",
        f"≥ {TARGET_LOCKSTEP:,.0f} cycles/s",
        ours.cycles_per_s >= TARGET_LOCKSTEP and ours.timeouts == 0,
    )


# -- main -------------------------------------------------------------------------------------


def _print_table(rows: Sequence[Row], p: Profile) -> None:
    width = max(len(r.measurement) for r in rows)
    fig = max(len(r.figure) for r in rows)
    print(f"  {'measurement':<{width}}  {'result':<{fig}}  verdict  target")
    for row in rows:
        verdict = {True: "PASS", False: "FAIL", None: "-"}[row.verdict]
        print(f"  {row.measurement:<{width}}  {row.figure:<{fig}}  {verdict:<7}  {row.target}")
        if row.baseline:
            print(f"  {'':<{width}}    baseline: {row.baseline}")
    print(f"  ({p.round_trips:,} SDO requests per row after 50 warm-up; bridge rates "
          f"{', '.join(f'{r:,}' for r in p.rates)} frames/s, {p.seconds_per_rate:g} s each; "
          f"lockstep {p.lockstep_cycles:,} cycles)")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench core", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="short versions (~30 s)")
    parser.add_argument(
        "--rt-priority", type=int, default=None, metavar="N",
        help="the real-time SYNC row under SCHED_FIFO N (Linux, root or CAP_SYS_NICE), as a "
        "bench host would run a real-time session",
    )
    args = parser.parse_args(argv)
    p = QUICK if args.quick else FULL
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"emulation core benchmark{' (quick)' if args.quick else ''}: "
          f"{os.cpu_count()} CPUs, load average {load}; python-can {can.__version__}")
    t0 = time.perf_counter()
    rows: list[Row] = []
    with LoopbackBridge() as bridge:
        rows += bridge_rows(bridge, p)
        rows += sdo_rows(bridge, p)
    rows.append(sync_row(p, args.rt_priority))
    rows.append(lockstep_row(p))
    _print_table(rows, p)
    failed = [r.measurement for r in rows if r.verdict is False]
    print(f"  {len(rows) - len(failed)} of {len(rows)} rows pass or are informative; "
          f"{time.perf_counter() - t0:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
