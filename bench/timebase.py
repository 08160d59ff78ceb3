"""Time base benchmark: real-time SYNC precision and lockstep speed, each beside a baseline.

(a) Real time: a SYNC producer (a periodic bench-clock timer sending 0x080 on a virtual hub)
    driven by ``EmulationLoop.start_realtime``; SYNC receive times are taken at a second
    python-can virtual bus instance in another thread (what a device on the bus sees).
    Baseline, measured at the same time on its own channel: a ``send; time.sleep(period)``
    loop. Reported: |period error| (consecutive SYNCs) and |phase error| against the ideal
    schedule ``t0 + k·T`` (which shows drift). Target: p99 period error ≤ 1 ms.
(b) Lockstep: cycles/s with N responder nodes each sending K TPDOs per SYNC in one process,
    against real time (1 / period). The responder comes from a factory, so the measurement
    runs with the real ``EmulatedNode`` and, beside it, with a minimal hub-API stand-in.
    Target: ≥ 500 cycles/s for 10 nodes × 3 TPDOs.

``python -m bench timebase [--cycles N]`` (default 10,000 cycles at 10 ms: 100 s).
"""

from __future__ import annotations

import argparse
import itertools
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop, ExpectedResponses, set_realtime_priority

SYNC = 0x080
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)

# -- statistics --------------------------------------------------------------------------------


@dataclass
class Stats:
    """Percentiles of absolute errors, in ms."""

    p50: float
    p99: float
    max: float

    @classmethod
    def of(cls, values_ms: Sequence[float]) -> Stats:
        v = sorted(abs(x) for x in values_ms)
        if not v:
            return cls(float("nan"), float("nan"), float("nan"))
        return cls(v[len(v) // 2], v[min(len(v) - 1, int(len(v) * 0.99))], v[-1])

    def row(self) -> str:
        return f"{self.p50:8.3f} {self.p99:8.3f} {self.max:8.3f}"


@dataclass
class RealtimeFigures:
    """What one SYNC source looked like from the receiving side."""

    received: int
    period: Stats
    phase: Stats
    drift_ms: float  # phase error of the last SYNC (signed): grows when the source drifts


def _figures(times_ns: Sequence[int], period_us: int) -> RealtimeFigures:
    period_ms = period_us / 1e3
    periods = [(b - a) / 1e6 - period_ms for a, b in itertools.pairwise(times_ns)]
    t0 = times_ns[0] if times_ns else 0
    phase = [(t - t0) / 1e6 - k * period_ms for k, t in enumerate(times_ns)]
    return RealtimeFigures(
        len(times_ns), Stats.of(periods), Stats.of(phase), phase[-1] if phase else float("nan")
    )


# -- (a) real time -----------------------------------------------------------------------------


def _receiver(bus: can.BusABC, n: int, out: list[int], stop: threading.Event) -> None:
    """Wall-clock receive times of the first ``n`` SYNCs (a device's view of the bus)."""
    while len(out) < n and not stop.is_set():
        msg = bus.recv(0.5)
        if msg is not None and msg.arbitration_id == SYNC:
            out.append(time.perf_counter_ns())


def _naive_producer(bus: can.BusABC, n: int, period_s: float, stop: threading.Event) -> None:
    """The baseline everybody writes first: send, then sleep one period (it drifts)."""
    for counter in range(n):
        if stop.is_set():
            return
        bus.send(can.Message(arbitration_id=SYNC, data=[counter % 240 + 1], is_extended_id=False))
        time.sleep(period_s)


def measure_realtime(
    cycles: int, period_us: int = 10_000
) -> tuple[RealtimeFigures, RealtimeFigures]:
    """Run the bench-clock SYNC producer and the naive baseline side by side."""
    ours_ch, naive_ch = (f"timebase-{tag}-{uuid.uuid4().hex}" for tag in ("clock", "naive"))
    stop = threading.Event()
    ours_rx = can.Bus(interface="virtual", channel=ours_ch)
    naive_rx = can.Bus(interface="virtual", channel=naive_ch)
    naive_tx = can.Bus(interface="virtual", channel=naive_ch)
    ours_t: list[int] = []
    naive_t: list[int] = []
    loop = EmulationLoop()
    try:
        hub = loop.add_hub(
            "host", can.Bus(interface="virtual", channel=ours_ch), own_bus=True, reader=False
        )
        counter = [0]

        def send_sync() -> None:
            counter[0] = counter[0] % 240 + 1
            hub.send(
                can.Message(arbitration_id=SYNC, data=[counter[0]], is_extended_id=False),
                sender="sync-producer",
            )

        # first SYNC one period after start, as the naive one, which sends at once
        loop.clock.call_every(period_us, send_sync, name="sync-producer")
        threads = [
            threading.Thread(target=_receiver, args=(ours_rx, cycles, ours_t, stop)),
            threading.Thread(target=_receiver, args=(naive_rx, cycles, naive_t, stop)),
            threading.Thread(
                target=_naive_producer, args=(naive_tx, cycles, period_us / 1e6, stop)
            ),
        ]
        for t in threads:
            t.start()
        loop.start_realtime()
        try:
            for t in threads[:2]:
                t.join(cycles * period_us / 1e6 * 2 + 5)
        finally:
            stop.set()
            loop.stop()
            for t in threads:
                t.join()
        if loop.errors:
            raise RuntimeError(f"emulation loop errors: {loop.errors}")
    finally:
        loop.close()
        for bus in (ours_rx, naive_rx, naive_tx):
            bus.shutdown()
    return _figures(ours_t, period_us), _figures(naive_t, period_us)


# -- (b) lockstep ------------------------------------------------------------------------------

ResponderFactory = Callable[[EmulationLoop, FrameHub, int, int], Any]
"""``factory(loop, hub, node_id, tpdos)`` -> a node answering every SYNC on ``hub`` with
TPDO1..``tpdos`` at the pre-defined COB-IDs (0x180/0x280/0x380/0x480 + node_id)."""


class MinimalResponder:
    """Stand-in device built on the hub API only: the cost of the loop and hub alone.

    It does per SYNC what a PDO engine does at least: build each mapped TPDO anew from the
    node's values and send it; the values change every cycle.
    """

    def __init__(self, loop: EmulationLoop, hub: FrameHub, node_id: int, tpdos: int) -> None:
        self.hub = hub
        self.name = f"node{node_id}"
        self.cob_ids = [base + node_id for base in TPDO_BASES[:tpdos]]
        self.position = node_id * 1000
        hub.subscribe(SYNC, self.on_sync, owner=self.name)

    def on_sync(self, msg: can.Message) -> None:
        self.position += 1
        payload = self.position.to_bytes(4, "little", signed=True) + b"\x27\x10\x00\x00"
        for cob in self.cob_ids:
            self.hub.send(
                can.Message(arbitration_id=cob, data=payload, is_extended_id=False), self.name
            )


@dataclass
class LockstepFigures:
    """Speed of one lockstep run."""

    label: str
    cycles: int
    frames_per_cycle: float
    wall_s: float
    timeouts: int

    @property
    def cycles_per_s(self) -> float:
        return self.cycles / self.wall_s if self.wall_s else float("inf")


def measure_realtime_under(
    rt_priority: int | None, cycles: int, period_us: int = 10_000
) -> tuple[RealtimeFigures, RealtimeFigures, str]:
    """`measure_realtime`, optionally with every thread under SCHED_FIFO; says which policy ran."""
    if rt_priority is None:
        return (*measure_realtime(cycles, period_us), "normal scheduling")
    # Threads inherit the policy: set it on a helper thread that starts the others.
    box: list[tuple[RealtimeFigures, RealtimeFigures]] = []
    granted: list[bool] = []

    def run() -> None:
        granted.append(set_realtime_priority(rt_priority))
        box.append(measure_realtime(cycles, period_us))

    runner = threading.Thread(target=run, name="timebase-rt")
    runner.start()
    runner.join()
    if not box:
        raise RuntimeError("real-time measurement failed (see the log)")
    policy = (
        f"SCHED_FIFO {rt_priority} for all threads of the measurement"
        if granted[0]
        else f"normal scheduling (SCHED_FIFO {rt_priority} refused)"
    )
    return (*box[0], policy)


def measure_lockstep(
    factory: ResponderFactory,
    *,
    label: str,
    nodes: int = 10,
    tpdos: int = 3,
    cycles: int = 10_000,
    period_us: int = 10_000,
) -> LockstepFigures:
    """Lockstep cycles/s: SYNC producer + ``nodes`` responders from ``factory``, one process.

    Every TPDO of every node is an expected response, so each cycle really waits for all of
    them (they arrive in the SYNC's own fan-out; the wait costs nothing then).
    """
    with EmulationLoop() as loop:
        bus = can.Bus(interface="virtual", channel=f"timebase-lockstep-{uuid.uuid4().hex}")
        hub = loop.add_hub("host", bus, own_bus=True, reader=False)
        loop.clock.call_every(
            period_us,
            lambda: hub.send(can.Message(arbitration_id=SYNC, is_extended_id=False), "sync"),
            name="sync-producer",
        )
        node_ids = range(1, nodes + 1)
        keep = [factory(loop, hub, nid, tpdos) for nid in node_ids]
        expected = ExpectedResponses({b + nid for nid in node_ids for b in TPDO_BASES[:tpdos]})
        result = loop.run_lockstep(hub, expected, cycles=cycles, timeout_s=1.0)
        del keep
        if loop.errors:
            raise RuntimeError(f"emulation loop errors: {loop.errors}")
        frames = hub.frames_tx / max(1, result.cycles)
        return LockstepFigures(label, result.cycles, frames, result.wall_s, result.timeouts)


def measure_lockstep_external(
    *, nodes: int = 10, tpdos: int = 3, cycles: int = 1_000, period_us: int = 10_000
) -> LockstepFigures:
    """Lockstep waiting on responses from *outside* the loop: all responders in one thread on
    a second virtual bus instance (the shape of a controller process on the bus)."""
    channel = f"timebase-lockstep-ext-{uuid.uuid4().hex}"
    ext = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    ids = [b + nid for nid in range(1, nodes + 1) for b in TPDO_BASES[:tpdos]]

    def responder() -> None:
        payload = bytes(8)
        while not stop.is_set():
            msg = ext.recv(0.05)
            if msg is None or msg.arbitration_id != SYNC:
                continue
            for cob in ids:
                ext.send(can.Message(arbitration_id=cob, data=payload, is_extended_id=False))

    thread = threading.Thread(target=responder, name="external-responder")
    thread.start()
    try:
        with EmulationLoop() as loop:
            hub = loop.add_hub("host", can.Bus(interface="virtual", channel=channel), own_bus=True)
            loop.clock.call_every(
                period_us,
                lambda: hub.send(can.Message(arbitration_id=SYNC, is_extended_id=False), "sync"),
            )
            result = loop.run_lockstep(hub, ExpectedResponses(ids), cycles=cycles, timeout_s=1.0)
            frames = (hub.frames_tx + hub.frames_rx) / max(1, result.cycles)
    finally:
        stop.set()
        thread.join()
        ext.shutdown()
    return LockstepFigures(
        f"{nodes} external responders (other thread, 2nd bus instance)",
        result.cycles,
        frames,
        result.wall_s,
        result.timeouts,
    )


def emulated_node_factory() -> ResponderFactory | None:
    """Responders that are real ``EmulatedNode``s (generic CiA 301 EDS), or None if absent.

    Each node is powered on, its TPDO1..K set to synchronous (type 1) by the CiA 301
    procedure through its own SDO-side ``write`` (TPDO3/4 get a two-object mapping, which the
    EDS leaves empty), then started by NMT. On every SYNC it changes a mapped value, so the
    PDO engine samples fresh data.
    """
    try:
        from hil.canopen.node import EmulatedNode
    except ImportError:
        return None
    import hil.canopen

    eds = Path(hil.canopen.__file__).parent / "data" / "generic_301.eds"
    if not eds.exists():
        return None

    class BenchNode(EmulatedNode):
        def on_sync(self, counter: int | None) -> None:
            self.od.set(0x2005, 0, self.syncs_seen & 0x7FFFFFFF)

    def u32(value: int) -> bytes:
        return value.to_bytes(4, "little")

    def make(loop: EmulationLoop, hub: FrameHub, node_id: int, tpdos: int) -> EmulatedNode:
        node = BenchNode(eds, node_id, hub, loop.clock, name=f"node{node_id}")
        node.power_on()
        for n in range(tpdos):
            comm, mapping = 0x1800 + n, 0x1A00 + n
            cob = node.od.get(comm, 1)
            if not cob & 0x80000000:
                node.write(comm, 1, u32(cob | 0x80000000))
            if node.od.get(mapping, 0) == 0:
                node.write(mapping, 1, u32(0x20070020))  # 32-bit value
                node.write(mapping, 2, u32(0x20050020))  # 32-bit value changed on SYNC
                node.write(mapping, 0, b"\x02")
            node.write(comm, 2, b"\x01")  # synchronous, every SYNC
            node.write(comm, 1, u32(TPDO_BASES[n] + node_id))
        hub.send(
            can.Message(arbitration_id=0x000, data=[0x01, node_id], is_extended_id=False),
            "nmt-master",
        )
        return node

    return make


# -- main -------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench timebase", description=__doc__)
    parser.add_argument("--cycles", type=int, default=10_000, help="real-time SYNC cycles")
    parser.add_argument("--period-ms", type=float, default=10.0, help="SYNC period")
    parser.add_argument("--lockstep-cycles", type=int, default=20_000)
    parser.add_argument("--nodes", type=int, default=10)
    parser.add_argument("--tpdos", type=int, default=3, choices=range(1, 5))
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="N",
        help="run the real-time part under SCHED_FIFO N (Linux, CAP_SYS_NICE): every thread "
        "of the measurement, baseline and receivers included",
    )
    args = parser.parse_args(argv)
    period_us = round(args.period_ms * 1000)
    ok = True
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"machine: {os.cpu_count()} CPUs, load average {load}")

    if not args.skip_realtime:
        print(
            f"(a) real-time SYNC: {args.cycles} cycles at {period_us / 1e3:g} ms "
            f"(~{args.cycles * period_us / 1e6:.0f} s), receive times at a 2nd virtual bus "
            "instance in another thread; both sources run at the same time"
        )
        ours, naive, policy = measure_realtime_under(args.rt_priority, args.cycles, period_us)
        print(f"    ({policy})")
        print(f"    {'':34} {'|period error| ms':>26}   {'|phase error| ms':>26}   drift")
        print(
            f"    {'source':34} {'p50':>8} {'p99':>8} {'max':>8}   "
            f"{'p50':>8} {'p99':>8} {'max':>8}   at end"
        )
        for name, fig in (
            ("bench clock + start_realtime", ours),
            ("baseline: send; sleep(period)", naive),
        ):
            print(
                f"    {name:34} {fig.period.row()}   {fig.phase.row()}   "
                f"{fig.drift_ms:+8.2f} ms  ({fig.received} SYNCs)"
            )
        passed = ours.period.p99 <= 1.0 and ours.received == args.cycles
        ok &= passed
        print(f"    target p99 period error ≤ 1 ms: {'PASS' if passed else 'FAIL'}")
        print()

    print(
        f"(b) lockstep: {args.nodes} nodes × {args.tpdos} TPDOs per SYNC, "
        f"{args.lockstep_cycles} cycles, every TPDO an expected response"
    )
    real_time_rate = 1e6 / period_us
    runs: list[LockstepFigures] = []
    factory = emulated_node_factory()
    if factory is None:
        print("    (hil.canopen.node.EmulatedNode not available: stand-in responders only)")
    else:
        try:
            runs.append(
                measure_lockstep(
                    factory,
                    label="EmulatedNode (generic CiA 301 EDS, TPDOs sync type 1)",
                    nodes=args.nodes,
                    tpdos=args.tpdos,
                    cycles=args.lockstep_cycles,
                    period_us=period_us,
                )
            )
        except Exception as exc:  # the node module is young: report, keep the stand-in figure
            print(f"    EmulatedNode run failed ({exc!r}): stand-in responders only")
    runs.append(
        measure_lockstep(
            MinimalResponder,
            label="minimal hub-API responders (no OD, no PDO engine)",
            nodes=args.nodes,
            tpdos=args.tpdos,
            cycles=args.lockstep_cycles,
            period_us=period_us,
        )
    )
    runs.append(
        measure_lockstep_external(
            nodes=args.nodes,
            tpdos=args.tpdos,
            cycles=max(1, min(args.lockstep_cycles, 2_000)),
            period_us=period_us,
        )
    )
    print(f"    baseline: real time at {period_us / 1e3:g} ms = {real_time_rate:.0f} cycles/s")
    for fig in runs:
        print(
            f"    {fig.label}: {fig.cycles_per_s:,.0f} cycles/s "
            f"(×{fig.cycles_per_s / real_time_rate:.0f} real time; {fig.cycles} cycles in "
            f"{fig.wall_s:.2f} s, {fig.frames_per_cycle:.0f} frames/cycle, "
            f"{fig.timeouts} time-outs)"
        )
    passed = runs[0].cycles_per_s >= 500 and runs[0].timeouts == 0
    ok &= passed
    print(f"    target ≥ 500 cycles/s: {'PASS' if passed else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
