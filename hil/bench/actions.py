"""Timeline actions of a scenario as bench operations (hil/scenario/spec.py FAULTS, ACTIONS).

Each fault uses a hook of the emulation core or of a device, never a shortcut into the
controller: what the controller sees of it comes over the bus.

* drive_fault {joint, code}: the joint's Elmo raises that fault (EMCY, 0x603F, CiA 402
  fault); 0x8611 (following error) is caused physically: the joint is blocked and its
  servo falls behind the commanded stream.
* ft_dropout {cycles}: the tool F/T sensor publishes no new sample (stale counter) for
  that many SYNCs.
* lost_heartbeat {node}: the node stops sending its heartbeat.
* lost_sync {duration}: the SYNC producer stops for `duration` s of wall clock (bench
  time holds; frames are still delivered).
* frame_loss {probability, duration}: each device frame on the host bus is dropped with
  that probability (seeded), for `duration` s of SYNC time or to the end.
* node_reboot {node}: the node power-cycles (boot-up frame, defaults back).
* ft_bias_step {force}: the tool sensor's zero drift jumps by `force` N on its Fz.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from hil.bench.runner import Bench, BenchError
from hil.canopen.faults import FaultRule

FOLLOWING_ERROR = 0x8611


def _drive_fault(bench: Bench, args: Mapping[str, Any]) -> None:
    from drives.elmo import FAULTS  # the device package: hil may import it

    assert bench.arm is not None
    joint, code = int(args["joint"]), int(args.get("code", FOLLOWING_ERROR))
    if not 1 <= joint <= len(bench.arm.drives):
        raise BenchError(f"drive_fault: no joint {joint}")
    drive = bench.arm.drives[joint - 1]
    if code == FOLLOWING_ERROR:
        drive.block_joint(True)
        return
    names = [name for name, fault in FAULTS.items() if fault.code == code]
    if not names:
        known = ", ".join(f"0x{f.code:04X} {n}" for n, f in FAULTS.items())
        raise BenchError(f"drive_fault: code 0x{code:04X} is not injectable "
                         f"(0x8611 or {known})")
    drive.inject_fault(names[0])


def _ft_dropout(bench: Bench, args: Mapping[str, Any]) -> None:
    assert bench.arm is not None
    sensor = bench.arm.sensors["tool"]
    sensor.inject_dropout(True)
    bench.after_cycles(int(args["cycles"]), lambda: sensor.inject_dropout(False))


def _lost_heartbeat(bench: Bench, args: Mapping[str, Any]) -> None:
    bench.node(str(args["node"])).silence_heartbeat(True)


def _lost_sync(bench: Bench, args: Mapping[str, Any]) -> None:
    bench.freeze_time(float(args["duration"]))


def _frame_loss(bench: Bench, args: Mapping[str, Any]) -> None:
    handle = bench.add_frame_fault(FaultRule("drop", probability=float(args["probability"])))
    duration = args.get("duration")
    if duration is not None:
        cycles = round(float(duration) / bench.period_s)
        bench.after_cycles(cycles, lambda: bench.injector().remove(handle))


def _node_reboot(bench: Bench, args: Mapping[str, Any]) -> None:
    bench.node(str(args["node"])).power_cycle()


def _ft_bias_step(bench: Bench, args: Mapping[str, Any]) -> None:
    bench.wrench_offset[2] += float(args["force"])


FAULT_ACTIONS: Mapping[str, Callable[[Bench, Mapping[str, Any]], None]] = {
    "drive_fault": _drive_fault,
    "ft_dropout": _ft_dropout,
    "lost_heartbeat": _lost_heartbeat,
    "lost_sync": _lost_sync,
    "frame_loss": _frame_loss,
    "node_reboot": _node_reboot,
    "ft_bias_step": _ft_bias_step,
}


def fault_action(name: str, args: Mapping[str, Any]) -> Callable[[Bench], None]:
    """The bench operation of fault `name` with its (validated) arguments."""
    if name not in FAULT_ACTIONS:
        raise BenchError(f"no bench action for fault {name!r} (known: {', '.join(FAULT_ACTIONS)})")
    action = FAULT_ACTIONS[name]
    return lambda bench: action(bench, args)
