"""Bridge benchmark: python-can-remote loopback bridge beside the in-process virtual bus.

(a) One-way throughput with zero loss. A sender paces K frames (sequence number in the
    data) at target rates; the receiver counts them, checks their order, and notes when
    the last one arrived. A rate "holds" when nothing is lost or reordered and the
    receiver keeps up (the last frame arrives < 50 ms after the last send). Transports:
    - virtual: sender and receiver threads on one python-can virtual channel;
    - bridge in: sender is a `remote` client in another process (the controller's
      side), receiver the bench's local virtual bus on the bridged channel;
    - bridge out: the bench sends on its local bus, a `remote` client in another process
      receives;
    - bridge client→client: both ends `remote` clients, sender in another process.
(b) Request/response round trip: a client sends a frame, an echo peer answers on the same
    bus; median / p99 / max over N round trips. virtual: echo thread; bridge: client and
    echo peer are `remote` clients in threads of this process; bridge x-proc: the bench's
    local bus against an echo peer in another process (bench ↔ controller).

Targets: the bridge carries ≥ 9,000 frames/s (a saturated 1 Mbit/s bus) with nothing
lost, and its round trip median is ≤ 1 ms.

``python -m bench bridge [--frames-per-rate-s S] [--round-trips N]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import close_bus, unique_virtual_channel

RATES = (2_000, 5_000, 9_000, 15_000, 20_000)
TARGET_RATE = 9_000
TARGET_RTT_MEDIAN_MS = 1.0
KEEP_UP_LAG_S = 0.050
DRAIN_S = 3.0
DATA_ID, ECHO_ID, STOP_ID = 0x181, 0x182, 0x7F0


def _frame(seq: int, can_id: int = DATA_ID) -> can.Message:
    return can.Message(arbitration_id=can_id, data=seq.to_bytes(4, "little") + b"\0\0\0\0",
                       is_extended_id=False)


# -- sending and receiving ------------------------------------------------------------------


def paced_send(bus: can.BusABC, count: int, rate: float | None) -> float:
    """Send `count` frames at `rate` frames/s (None: as fast as possible); returns duration.

    Frames that are due go out back to back, then the sender sleeps ~0.1 ms: the average
    rate is exact and the GIL is free for receivers most of the time.
    """
    t0 = time.perf_counter()
    seq = 0
    while seq < count:
        due = count if rate is None else min(count, int((time.perf_counter() - t0) * rate) + 1)
        while seq < due:
            bus.send(_frame(seq))
            seq += 1
        if rate is not None and seq < count:
            time.sleep(0.0001)
    return time.perf_counter() - t0


@dataclass
class Received:
    count: int = 0
    in_order: bool = True
    first_s: float | None = None
    last_s: float | None = None


def receive(bus: can.BusABC, count: int, stop_after_idle_s: float = DRAIN_S,
            ready: threading.Event | None = None) -> Received:
    """Count data frames until `count` arrived or nothing came for `stop_after_idle_s`."""
    got = Received()
    expected = 0
    if ready is not None:
        ready.set()
    idle_deadline = None
    while got.count < count:
        msg = bus.recv(0.05)
        now = time.perf_counter()
        if msg is None:
            if got.count and idle_deadline is not None and now > idle_deadline:
                break
            if not got.count and idle_deadline is None:
                idle_deadline = now + 30  # the sender may still be starting
            elif not got.count and now > idle_deadline:
                break
            continue
        if msg.arbitration_id != DATA_ID:
            continue
        seq = int.from_bytes(msg.data[:4], "little")
        if seq != expected:
            got.in_order = False
        expected = seq + 1
        got.count += 1
        got.first_s = got.first_s or now
        got.last_s = now
        idle_deadline = now + stop_after_idle_s
    return got


@dataclass
class RateResult:
    target: float | None
    sent: int
    send_s: float
    received: int
    in_order: bool
    lag_s: float  # last receive − last send

    @property
    def lost(self) -> int:
        return self.sent - self.received

    @property
    def send_rate(self) -> float:
        return self.sent / self.send_s if self.send_s > 0 else float("inf")

    @property
    def holds(self) -> bool:
        return self.lost == 0 and self.in_order and self.lag_s < KEEP_UP_LAG_S

    def row(self) -> str:
        target = "max" if self.target is None else f"{self.target:,.0f}"
        effective = self.sent / (self.send_s + max(self.lag_s, 0.0))
        return (f"{target:>8} {self.send_rate:>10,.0f} {effective:>11,.0f} {self.sent:>7} "
                f"{self.lost:>6} {'yes' if self.in_order else 'NO':>6} "
                f"{self.lag_s * 1e3:>9.1f}   {'ok' if self.holds else '--'}")


def _count_for(rate: float | None, seconds: float) -> int:
    return max(2_000, int((rate or 20_000) * seconds))


# -- (a) throughput: virtual --------------------------------------------------------------------


def throughput_virtual(rate: float | None, seconds: float) -> RateResult:
    channel = unique_virtual_channel("bench-bridge")
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    count = _count_for(rate, seconds)
    box: list[Received] = []
    ready = threading.Event()
    reader = threading.Thread(target=lambda: box.append(receive(rx, count, ready=ready)))
    reader.start()
    ready.wait()
    try:
        t_start = time.perf_counter()
        duration = paced_send(tx, count, rate)
        t_end = t_start + duration
        reader.join()
    finally:
        tx.shutdown()
        rx.shutdown()
    got = box[0]
    return RateResult(rate, count, duration, got.count, got.in_order,
                      (got.last_s or t_end) - t_end)


# -- (a) throughput through the bridge, with a peer process ---------------------------------------


class Peer:
    """A `python -m bench.bridge --peer MODE URL ...` process, talked to line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.bridge", "--peer", *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        line = self.readline()
        if line != "ready":
            raise RuntimeError(f"peer did not start: {line!r}")

    def readline(self) -> str:
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def say(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def throughput_bridge_in(bridge: LoopbackBridge, rate: float | None, seconds: float,
                         receiver_remote: bool = False) -> RateResult:
    count = _count_for(rate, seconds)
    rx = bridge.open_remote_bus() if receiver_remote else bridge.open_local_bus()
    peer = Peer("send", bridge.url, str(count), str(rate or 0))
    box: list[Received] = []
    ready = threading.Event()
    reader = threading.Thread(target=lambda: box.append(receive(rx, count, ready=ready)))
    reader.start()
    ready.wait()
    try:
        peer.say("go")
        sent = json.loads(peer.readline())  # {"duration": s, "end": perf_counter at end}
        reader.join()
    finally:
        peer.close()
        close_bus(rx)
    got = box[0]
    # Same host, same perf_counter clock (CLOCK_MONOTONIC) in both processes.
    t_end = sent["end"]
    return RateResult(rate, count, sent["duration"], got.count, got.in_order,
                      (got.last_s or t_end) - t_end)


def throughput_bridge_out(bridge: LoopbackBridge, rate: float | None,
                          seconds: float) -> RateResult:
    count = _count_for(rate, seconds)
    tx = bridge.open_local_bus()
    peer = Peer("recv", bridge.url, str(count))
    try:
        t_start = time.perf_counter()
        duration = paced_send(tx, count, rate)
        t_end = t_start + duration
        got = json.loads(peer.readline())
    finally:
        peer.close()
        close_bus(tx)
    last = got["last"] if got["last"] is not None else t_end
    return RateResult(rate, count, duration, got["count"], got["in_order"], last - t_end)


# -- (b) round trips ----------------------------------------------------------------------------


def _echo_loop(bus: can.BusABC, stop: threading.Event, ready: threading.Event) -> None:
    ready.set()
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == DATA_ID:
            bus.send(can.Message(arbitration_id=ECHO_ID, data=msg.data, is_extended_id=False))


def round_trips(client: can.BusABC, n: int) -> list[float]:
    """Seconds per request/response; the response must carry the request's number."""
    out: list[float] = []
    for seq in range(n):
        t0 = time.perf_counter()
        client.send(_frame(seq))
        while True:
            msg = client.recv(2.0)
            if msg is None:
                raise RuntimeError(f"no answer to round trip {seq}")
            if msg.arbitration_id == ECHO_ID and int.from_bytes(msg.data[:4], "little") == seq:
                break
        out.append(time.perf_counter() - t0)
    return out


def rtt_threads(open_bus: Callable[[], can.BusABC], n: int) -> list[float]:
    client, echo = open_bus(), open_bus()
    stop, ready = threading.Event(), threading.Event()
    peer = threading.Thread(target=_echo_loop, args=(echo, stop, ready), daemon=True)
    peer.start()
    ready.wait()
    try:
        round_trips(client, 50)  # warm-up
        return round_trips(client, n)
    finally:
        stop.set()
        peer.join(5)
        close_bus(client)
        close_bus(echo)


def rtt_cross_process(bridge: LoopbackBridge, n: int) -> list[float]:
    client = bridge.open_local_bus()
    peer = Peer("echo", bridge.url)
    try:
        round_trips(client, 50)
        return round_trips(client, n)
    finally:
        client.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
        peer.close()
        close_bus(client)


def _rtt_row(name: str, samples: list[float]) -> tuple[str, float]:
    ms = sorted(s * 1e3 for s in samples)
    p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
    median = statistics.median(ms)
    return (f"    {name:28} {median:>8.3f} {p99:>8.3f} {ms[-1]:>8.3f} {len(ms):>6}", median)


# -- peer process ---------------------------------------------------------------------------------


def peer_main(mode: str, url: str, rest: Sequence[str]) -> int:
    bus = can.Bus(interface="remote", channel=url, ignore_config=True)
    try:
        print("ready", flush=True)
        if mode == "send":
            count, rate = int(rest[0]), float(rest[1]) or None
            sys.stdin.readline()  # "go"
            duration = paced_send(bus, count, rate)
            print(json.dumps({"duration": duration, "end": time.perf_counter()}), flush=True)
        elif mode == "recv":
            got = receive(bus, int(rest[0]))
            print(json.dumps({"count": got.count, "in_order": got.in_order,
                              "last": got.last_s}), flush=True)
        elif mode == "echo":
            while True:
                msg = bus.recv(1.0)
                if msg is None:
                    continue
                if msg.arbitration_id == STOP_ID:
                    break
                if msg.arbitration_id == DATA_ID:
                    bus.send(can.Message(arbitration_id=ECHO_ID, data=msg.data,
                                         is_extended_id=False))
        else:
            raise SystemExit(f"unknown peer mode {mode!r}")
    finally:
        close_bus(bus)
    return 0


# -- main -----------------------------------------------------------------------------------------


def _throughput_table(name: str, results: list[RateResult]) -> float:
    print(f"    {name}")
    for r in results:
        print(f"      {r.row()}")
    holding = [r.target for r in results if r.holds and r.target is not None]
    best = max(holding, default=0.0)
    unpaced = [r for r in results if r.target is None]
    if unpaced:
        u = unpaced[0]
        print(f"      → zero-loss sustained rate ≥ {best:,.0f} frames/s (paced); "
              f"unpaced: {u.sent / (u.send_s + max(u.lag_s, 0.0)):,.0f} frames/s end to end")
    return best


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in and args_in[0] == "--peer":
        return peer_main(args_in[1], args_in[2], args_in[3:])
    parser = argparse.ArgumentParser(prog="python -m bench bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames-per-rate-s", type=float, default=1.0,
                        help="seconds of frames per target rate (at least 2,000 frames)")
    parser.add_argument("--round-trips", type=int, default=2_000)
    parser.add_argument("--rates", type=lambda s: [int(x) for x in s.split(",")],
                        default=list(RATES), help="comma-separated target rates, frames/s")
    args = parser.parse_args(args_in)
    rates: list[float | None] = [*args.rates, None]

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"machine: {os.cpu_count()} CPUs, load average {load}; python-can {can.__version__}")
    print(f"(a) one-way throughput: ≥ {args.frames_per_rate_s:g} s of frames per rate "
          f"(≥ 2,000), 8-byte frames; 'holds' = none lost, in order, last frame "
          f"< {KEEP_UP_LAG_S * 1e3:.0f} ms after the last send")
    header = (f"      {'target':>8} {'sent/s':>10} {'end-to-end':>11} {'frames':>7} "
              f"{'lost':>6} {'order':>6} {'lag ms':>9}   holds")
    print(header)
    best_virtual = _throughput_table(
        "virtual (in-process, baseline)",
        [throughput_virtual(r, args.frames_per_rate_s) for r in rates])
    with LoopbackBridge() as bridge:
        best_in = _throughput_table(
            "bridge in: remote client (other process) → bench local bus",
            [throughput_bridge_in(bridge, r, args.frames_per_rate_s) for r in rates])
        best_out = _throughput_table(
            "bridge out: bench local bus → remote client (other process)",
            [throughput_bridge_out(bridge, r, args.frames_per_rate_s) for r in rates])
        best_cc = _throughput_table(
            "bridge client→client: remote (other process) → remote (this process)",
            [throughput_bridge_in(bridge, r, args.frames_per_rate_s, receiver_remote=True)
             for r in rates])

        print(f"(b) round trip, {args.round_trips} requests (after 50 warm-up), ms")
        print(f"    {'':28} {'median':>8} {'p99':>8} {'max':>8} {'n':>6}")
        virtual_channel = unique_virtual_channel("bench-rtt")
        row, _ = _rtt_row("virtual (threads)", rtt_threads(
            lambda: can.Bus(interface="virtual", channel=virtual_channel), args.round_trips))
        print(row)
        row, median_threads = _rtt_row("bridge (remote, threads)",
                                       rtt_threads(bridge.open_remote_bus, args.round_trips))
        print(row)
        row, median_xproc = _rtt_row("bridge x-proc (local↔remote)",
                                     rtt_cross_process(bridge, args.round_trips))
        print(row)

    bridge_best = min(best_in, best_out)
    ok_rate = bridge_best >= TARGET_RATE
    ok_rtt = max(median_threads, median_xproc) <= TARGET_RTT_MEDIAN_MS
    print(f"virtual baseline holds ≥ {best_virtual:,.0f} frames/s")
    print(f"target bridge ≥ {TARGET_RATE:,} frames/s with nothing lost (in and out): "
          f"{bridge_best:,.0f} → {'PASS' if ok_rate else 'FAIL'}"
          f" (client→client {best_cc:,.0f})")
    print(f"target bridge round trip median ≤ {TARGET_RTT_MEDIAN_MS:g} ms: "
          f"{max(median_threads, median_xproc):.3f} ms → {'PASS' if ok_rtt else 'FAIL'}")
    return 0 if ok_rate and ok_rtt else 1


if __name__ == "__main__":
    sys.exit(main())
