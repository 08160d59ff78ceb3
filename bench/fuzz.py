"""Fuzz campaign: ≥ 100,000 seeded random frames into one EmulatedNode, in every NMT state.

Why a campaign beside the hypothesis property (tests/canopen/test_node_fuzz.py): the
property shrinks to a minimal failing script but runs short scripts; this runs one long,
reproducible stream (``random.Random(seed)``, no hypothesis) through a single node, so
states that only arise after thousands of frames (half-finished transfers, remapped PDOs,
odd SYNC/heartbeat configurations written by earlier frames) are reached too, and it
says how much of the node the frames actually exercised.

Frames: any COB-ID 0..0x7FF with 0–8 random bytes, biased toward the node's own COB-IDs
(NMT, SYNC, SDO request, RPDO1–4, its own heartbeat id, the watched peer's heartbeat)
with mostly well-formed SDO requests. Every ``--switch-every`` frames a real NMT frame
moves the node on through pre-operational, operational, stopped and the two resets.
Bench time moves in manual mode between frames (small steps, sometimes long ones, so
timers fire: heartbeats, heartbeat-consumer loss, event timers, SDO time-outs).

Counted: frames per kind and per NMT state, SDO answers by response and aborts by code
name, EMCY frames by code, NMT transitions. Must be 0: exceptions in node code (the
loop's error list and errors logged by the core), OD-invariant violations (read-only
values unchanged, every value of its type and inside its EDS limits; checked at every
state switch and at the end), frames other than heartbeats sent while STOPPED.

``python -m bench fuzz [--frames N] [--seed S] [--switch-every N]``
"""

from __future__ import annotations

import argparse
import logging
import math
import random
import struct
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
from canopen.objectdictionary import datatypes

from hil.canopen.decode import decode_frame, emcy_code_name
from hil.canopen.eds import load_od
from hil.canopen.loop import EmulationLoop
from hil.canopen.nmt import NmtState, ResetKind
from hil.canopen.node import EmulatedNode
from hil.canopen.od import ObjectStore
from hil.canopen.sdo_abort import abort_name

EDS = Path(__file__).resolve().parents[1] / "hil" / "canopen" / "data" / "generic_301.eds"
NODE_ID = 5
PEER_ID = 1  # the node watches this peer's heartbeat (0x1016:1)
SDO_RX, SDO_TX, EMCY, HB = 0x600 + NODE_ID, 0x580 + NODE_ID, 0x80 + NODE_ID, 0x700 + NODE_ID
RPDOS = tuple(base + NODE_ID for base in (0x200, 0x300, 0x400, 0x500))
OWN_IDS = frozenset({0x000, 0x080, SDO_RX, HB, 0x700 + PEER_ID, *RPDOS})
#: Status objects: read-only for SDO, written by the node itself (EMCY producer).
STATUS_OBJECTS = frozenset({0x1001, 0x1003})
#: NMT commands of the state schedule: pre-op, operational, stopped, operational, reset
#: communication, operational, stopped, reset node (each preceded by what it leaves).
SCHEDULE = (0x80, 0x01, 0x02, 0x01, 0x82, 0x01, 0x02, 0x81)
#: Client command bytes, expedited requests weighted up (a block download initiate turns the
#: next frames into segments, so too many of them would starve every other path).
SDO_COMMANDS = (0x20, 0x21, 0x22, 0x23, 0x27, 0x2B, 0x2F, 0x23, 0x2B, 0x2F, 0x40, 0x40, 0x40,
                0x40, 0x60, 0x70, 0x00, 0x10, 0x80, 0xA0, 0xA1, 0xA3, 0xA4, 0xC0, 0xC2, 0xC4,
                0xC6)


class FuzzNode(EmulatedNode):
    """The generic node, configured at every reset as a device would be, transitions counted.

    Heartbeat 10 ms, watching peer 1 at 20 ms, TPDO2 event timer 5 ms: without them most
    timers would never run, and a random reset would switch them off for good.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.transitions: Counter[str] = Counter()

    def on_reset(self, kind: ResetKind) -> None:
        self.od.set(0x1017, 0, 10)
        self.od.set(0x1016, 1, (PEER_ID << 16) | 20)
        self.od.set(0x1801, 5, 5)

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        self.transitions[f"{old.name} → {new.name}"] += 1


class _Records(logging.Handler):
    """Log records of the core, kept out of the output and counted."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.errors: list[logging.LogRecord] = []
        self.warnings = 0

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= logging.ERROR:
            self.errors.append(record)
        else:
            self.warnings += 1


class FrameSource:
    """The seeded frame stream (see the module docstring for the bias)."""

    def __init__(self, rng: random.Random, indices: Sequence[int]) -> None:
        self.rng = rng
        self.indices = list(indices)

    def frame(self) -> tuple[int, bytes]:
        rng = self.rng
        if rng.random() < 0.4:
            return rng.randrange(0x800), rng.randbytes(rng.randrange(9))
        pick = rng.random()
        if pick < 0.45:
            return SDO_RX, self._sdo()
        if pick < 0.55:
            return 0x000, self._nmt()
        if pick < 0.70:
            data = b"" if rng.random() < 0.5 else bytes((rng.randrange(256),))
            return 0x080, data if rng.random() < 0.9 else rng.randbytes(rng.randrange(9))
        if pick < 0.90:
            return rng.choice(RPDOS), rng.randbytes(rng.choice((rng.randrange(9), 6, 7, 8)))
        cob = 0x700 + PEER_ID if rng.random() < 0.7 else HB
        state = rng.choice((0x00, 0x04, 0x05, 0x7F, rng.randrange(256)))
        return cob, bytes((state,)) if rng.random() < 0.9 else rng.randbytes(rng.randrange(9))

    def _sdo(self) -> bytes:
        rng = self.rng
        if rng.random() < 0.15:
            return rng.randbytes(rng.choice((8, 8, rng.randrange(9))))
        cmd = rng.choice(SDO_COMMANDS) if rng.random() < 0.85 else rng.randrange(256)
        index = rng.choice(self.indices) if rng.random() < 0.9 else rng.randrange(0x10000)
        sub = rng.randrange(9) if rng.random() < 0.9 else rng.randrange(256)
        payload = rng.choice((rng.randbytes(4), bytes(4), b"\x01\x00\x00\x00",
                              struct.pack("<L", rng.randrange(128) | (PEER_ID << 16))))
        return struct.pack("<BHB", cmd, index, sub) + payload

    def _nmt(self) -> bytes:
        rng = self.rng
        if rng.random() < 0.2:
            return rng.randbytes(rng.randrange(9))
        cs = rng.choice((0x01, 0x02, 0x80, 0x81, 0x82, rng.randrange(256)))
        return bytes((cs, rng.choice((0, NODE_ID, rng.randrange(128)))))

    def step_us(self) -> int:
        roll = self.rng.random()
        if roll < 0.0005:
            return 1_200_000  # past the SDO server's 1 s time-out
        if roll < 0.01:
            return self.rng.randrange(50_000)
        if roll < 0.3:
            return self.rng.randrange(2_000)
        return 0


class Invariants:
    """Read-only values unchanged; every value of its type and inside its EDS limits."""

    def __init__(self, store: ObjectStore) -> None:
        self.store = store
        self.frozen = {
            key: store.get_raw(*key) for key in store
            if "w" not in (store.entry(*key).access_type or "").lower()
            and key[0] not in STATUS_OBJECTS
        }
        self.limits: list[tuple[Any, ...]] = []
        for key in store:
            var = store.entry(*key)
            self.limits.append((key, store.size_of(*key), var.STRUCT_TYPES.get(var.data_type),
                                var.min, var.max, var.data_type == datatypes.BOOLEAN))

    def violations(self) -> list[str]:
        store, out = self.store, []
        for key, raw in self.frozen.items():
            if store.get_raw(*key) != raw:
                out.append(f"read-only 0x{key[0]:04X}:{key[1]:02X} changed")
        for key, size, codec, low, high, boolean in self.limits:
            raw = store.get_raw(*key)
            name = f"0x{key[0]:04X}:{key[1]:02X}"
            if size is None:
                if len(raw) > store.max_length(*key):
                    out.append(f"{name}: {len(raw)} bytes, more than its maximum")
                continue
            if len(raw) != size or codec is None:
                out.append(f"{name}: {len(raw)} bytes for a {size}-byte type")
                continue
            if boolean and raw[0] > 1:  # struct's "?" would read any byte as True
                out.append(f"{name}: BOOLEAN byte {raw[0]}")
            value = codec.unpack(raw)[0]
            if isinstance(value, float) and math.isnan(value):
                continue
            if (low is not None and value < low) or (high is not None and value > high):
                out.append(f"{name}: {value} outside [{low}, {high}]")
        return out


def campaign(frames: int, seed: int, switch_every: int) -> dict[str, Any]:
    """Run the campaign; every count the table shows."""
    rng = random.Random(seed)
    od = load_od(EDS, NODE_ID)
    records = _Records()
    core_log = logging.getLogger("hil")
    core_log.addHandler(records)
    propagate, core_log.propagate = core_log.propagate, False
    injected: Counter[tuple[str, bool]] = Counter()
    by_state: Counter[str] = Counter()
    counts = Outcomes()
    stopped_frames: list[str] = []
    violations: list[str] = []
    raised: list[str] = []
    loop = EmulationLoop()
    try:
        bus = can.Bus(interface="virtual", channel=f"bench-fuzz-{seed}-{time.monotonic_ns()}")
        hub = loop.add_hub("fuzz", bus, own_bus=True, reader=False)
        node = FuzzNode(od, NODE_ID, hub, loop.clock)
        out: list[can.Message] = []
        out_all: list[can.Message] = []  # everything sent since the frame was injected

        def tap(msg: can.Message, direction: str) -> None:
            if direction == "tx":
                out.append(msg)
                out_all.append(msg)

        hub.add_tap(tap)
        node.power_on()
        source = FrameSource(rng, [i for i in od if isinstance(i, int)])
        invariants = Invariants(node.od)
        schedule = 0
        t0 = time.perf_counter()
        for n in range(frames):
            if n % switch_every == 0:
                cs = SCHEDULE[schedule % len(SCHEDULE)]
                schedule += 1
                cob, data = 0x000, bytes((cs, NODE_ID))
                violations += invariants.violations()
            else:
                cob, data = source.frame()
            state = node.state
            by_state[state.name] += 1
            msg = can.Message(arbitration_id=cob, data=data, is_extended_id=False)
            injected[(decode_frame(msg).kind, cob in OWN_IDS)] += 1
            del out[:]
            try:
                hub.receive(msg)
                _account(out, _sending_block_segments(node), counts)
                del out[:]
                step = source.step_us()
                if step:
                    loop.advance_by(step)  # time-outs, heartbeats, event timers
                    _account(out, False, counts)
            except Exception as exc:  # the hub and clock catch node errors; this is a bug
                raised.append(f"frame {n}: {exc!r}")
            if state is NmtState.STOPPED and node.state is NmtState.STOPPED:
                stopped_frames += [f"frame {n}: sent 0x{m.arbitration_id:03X} in STOPPED"
                                   for m in out_all if m.arbitration_id != HB]
            del out_all[:]
        wall = time.perf_counter() - t0
        violations += invariants.violations()
        bench_s = loop.clock.now_us / 1e6
        transitions = node.transitions
    finally:
        loop.close()
        core_log.removeHandler(records)
        core_log.propagate = propagate
    errors = [str(e) for e in loop.errors] + [r.getMessage() for r in records.errors] + raised
    return {
        "frames": frames, "seed": seed, "wall_s": wall, "bench_s": bench_s,
        "injected": injected, "by_state": by_state, "answers": counts.answers,
        "aborts": counts.aborts, "emcys": counts.emcys, "sent": counts.sent,
        "transitions": transitions, "errors": errors,
        "violations": violations, "stopped": stopped_frames, "warnings": records.warnings,
    }


class Outcomes:
    """What the node sent, by kind; SDO answers by response, aborts by code, EMCY by code."""

    def __init__(self) -> None:
        self.answers: Counter[str] = Counter()
        self.aborts: Counter[str] = Counter()
        self.emcys: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()


def _sending_block_segments(node: EmulatedNode) -> bool:
    """True while the SDO server sends block-upload segments.

    A segment's first byte is a sequence number, not a command, and no frame says which
    it is; a stateless decoder cannot tell, and a stream decoder can be led astray by a
    fuzzed stream. The server's own state is the ground truth (read, never changed).
    """
    state = getattr(node.sdo, "_state", None)
    return getattr(state, "name", "") == "BLK_UP_ACK"


def _account(frames: Sequence[can.Message], block_segments: bool, counts: Outcomes) -> None:
    for msg in frames:
        data = bytes(msg.data)
        cob = msg.arbitration_id
        if cob == SDO_TX:
            counts.sent["SDO_TX"] += 1
            fields = decode_frame(msg).fields
            if block_segments:
                counts.answers["block upload segment"] += 1
            elif fields.get("command") == "abort":
                code = fields["abort_code"]
                counts.aborts[f"0x{code:08X} {abort_name(code)}"] += 1
            else:
                counts.answers[str(fields.get("command", "malformed"))] += 1
        elif cob == EMCY and len(data) >= 2:
            code = int.from_bytes(data[:2], "little")
            counts.emcys[f"0x{code:04X} {emcy_code_name(code)}"] += 1
            counts.sent["EMCY"] += 1
        else:
            kind = decode_frame(msg).kind
            counts.sent["boot-up" if kind == "HEARTBEAT" and data == b"\x00" else kind] += 1


def _table(title: str, counts: Counter[Any], width: int) -> None:
    print(f"  {title}")
    if not counts:
        print("    (none)")
    for key, value in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        print(f"    {key!s:<{width}} {value:>9,}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench fuzz", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=20250101)
    parser.add_argument("--switch-every", type=int, default=2_000, metavar="N",
                        help="frames between two scheduled NMT state changes")
    args = parser.parse_args(argv)
    r = campaign(args.frames, args.seed, max(1, args.switch_every))
    print(f"fuzz campaign: {r['frames']:,} frames, seed {r['seed']}, EmulatedNode "
          f"({EDS.name}, node {NODE_ID}), manual bench time; NMT schedule every "
          f"{args.switch_every:,} frames")
    tables = ("by_state", "transitions", "sent", "answers", "aborts", "emcys")
    width = max(52, *(len(str(k)) for t in tables for k in r[t]))
    print(f"  {'injected frames by kind':<{width - 10}} {'to this node':>14} {'other':>9}")
    kinds = sorted({k for k, _ in r["injected"]})
    for kind in kinds:
        print(f"    {kind:<{width - 12}} {r['injected'][(kind, True)]:>14,} "
              f"{r['injected'][(kind, False)]:>9,}")
    _table("injected frames by NMT state at arrival", r["by_state"], width)
    _table("NMT transitions", r["transitions"], width)
    _table("frames the node sent, by kind", r["sent"], width)
    _table("SDO answers, by response", r["answers"], width)
    _table("SDO aborts, by code", r["aborts"], width)
    _table("EMCY frames, by code", r["emcys"], width)
    print("  checks (each must be 0)")
    ok = True
    for name, found in (("exceptions in node code", r["errors"]),
                        ("OD-invariant violations", r["violations"]),
                        ("frames other than heartbeat sent while STOPPED", r["stopped"])):
        ok &= not found
        print(f"    {name:<{width}} {len(found):>9,}  {'PASS' if not found else 'FAIL'}")
        for line in found[:5]:
            print(f"      {line}")
    print(f"    (core warnings logged, not counted: {r['warnings']:,})")
    rate = r["frames"] / r["wall_s"] if r["wall_s"] else float("inf")
    print(f"  speed: {r['frames']:,} frames in {r['wall_s']:.2f} s = {rate:,.0f} frames/s "
          f"(bench time covered: {r['bench_s']:.1f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
