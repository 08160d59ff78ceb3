"""The text screen of a `LiveBusState`: `render(state, width=120, now=None) -> str`.

Plain text with fixed column widths, so successive screens line up and a test can look
for cells; no terminal control here (the command clears the screen when stdout is a TTY).
Lines longer than `width` are cut. Times are seconds since the first frame seen.
"""

from __future__ import annotations

from collections.abc import Iterable

from hil.live.state import AxisView, FtView, LiveBusState, NodeState

__all__ = ["NMT_SHORT", "render"]

#: NMT states as the node table shows them (7 characters at most).
NMT_SHORT: dict[str, str] = {
    "operational": "OPER",
    "pre-operational": "PRE-OP",
    "stopped": "STOPPED",
    "boot-up": "BOOT",
}

_NODE_HEADER = (
    f"{'id':>3} {'name':<12} {'kind':<10} {'NMT':<7} {'HB age':>7} {'ax':<5} "
    f"{'CiA 402 state':<22} {'position':>11} {'foll.err':>8} {'controlword':<15} "
    f"{'mode':<4} {'EMCY':<5}"
)
_FT_HEADER = (
    f"{'id':>3} {'name':<12} {'Fx N':>9} {'Fy N':>9} {'Fz N':>9} {'Tx N·m':>9} {'Ty N·m':>9} "
    f"{'Tz N·m':>9} {'status':<10} {'counter':>10} flags"
)
_EMCY_HEADER = f"{'t s':>10} {'id':>3} {'node':<12} {'code':<6} {'name':<36} {'reg':<4} elmo"


def render(state: LiveBusState, width: int = 120, now: float | None = None) -> str:
    """The whole screen: header, node table, F/T rows, recent EMCYs."""
    now = state.last_t if now is None else now
    lines = [*_header(state, now), "", "NODES", _NODE_HEADER]
    nodes = [state.nodes[k] for k in sorted(state.nodes)]
    if not nodes:
        lines.append("  (no node seen yet)")
    for node in nodes:
        lines.extend(_node_rows(node, now))
    sensors = [(node, ft) for node in nodes if (ft := node.ft()) is not None]
    if sensors:
        lines += ["", "F/T SENSORS", _FT_HEADER]
        lines.extend(_ft_row(node, ft) for node, ft in sensors)
    lines += ["", f"EMCY (last {state.emcys.maxlen})", _EMCY_HEADER]
    if not state.emcys:
        lines.append("  (none)")
    for rec in reversed(state.emcys):
        elmo = "-" if rec.elmo_error is None else f"0x{rec.elmo_error:02X}"
        if rec.elmo_error_name:
            elmo += f" {rec.elmo_error_name}"
        node_id = "-" if rec.node_id is None else str(rec.node_id)
        lines.append(f"{_rel(state, rec.t):>10} {node_id:>3} {_cut(rec.node, 12):<12} "
                     f"{rec.code:04X}   {_cut(rec.name, 36):<36} 0x{rec.register:02X} {elmo}")
    return "\n".join(_clip(lines, width)) + "\n"


def _header(state: LiveBusState, now: float | None) -> list[str]:
    label = state.label or (f"topology bus {state.bus_name}" if state.bus_name else "CAN bus")
    if state.frames_total == 0:
        return [f"{label}  nominal {state.bitrate} bit/s  (no frames yet)"]
    load = state.load(now)
    first = (f"{label}  nominal {state.bitrate} bit/s  load {load.percent:5.1f} %  "
             f"{load.frames_per_s:7.1f} frames/s  {state.frames_total} frames  "
             f"t {_rel(state, now)} s")
    sync = state.sync
    if sync.count:
        period = sync.period
        counter = "" if sync.counter is None else f" (counter {sync.counter})"
        second = (f"SYNC {sync.count}{counter}  period "
                  + ("-" if period is None else f"{period * 1e3:.2f} ms"))
    else:
        second = "SYNC none"
    if state.last_nmt is not None:
        nmt = state.last_nmt
        target = "all nodes" if nmt.target is None else f"node {nmt.target}"
        second += f"  last NMT {nmt.command} → {target} at {_rel(state, nmt.t)} s"
    extra = []
    if state.unmapped_pdos:
        extra.append(f"{state.unmapped_pdos} PDOs of unknown mapping")
    if state.error_frames:
        extra.append(f"{state.error_frames} error frames")
    if state.unknown_frames:
        extra.append(f"{state.unknown_frames} other frames")
    if extra:
        second += "  " + ", ".join(extra)
    return [first, second]


def _node_rows(node: NodeState, now: float | None) -> Iterable[str]:
    kind = node.kind or "?"
    if node.kind_guessed:
        kind += "?"
    nmt = "-" if node.nmt is None else NMT_SHORT.get(node.nmt, node.nmt)
    age = None if now is None else node.heartbeat_age(now)
    if age is None:
        hb = "-"
    elif now is not None and node.heartbeat_lost(now):
        hb = "LOST"
        nmt = nmt if nmt != "-" else "?"
    else:
        hb = f"{age:.3f}s" if age < 10 else f"{age:.0f}s"
    emcy = "-" if node.emcy_code is None else f"{node.emcy_code:04X}"
    head = f"{node.node_id:>3} {_cut(node.name, 12):<12} {_cut(kind, 10):<10} {nmt:<7} {hb:>7} "
    tail = f" {emcy:<5}"
    axes = node.axes()
    if not axes:
        yield head + f"{'':<5} {'':<22} {'':>11} {'':>8} {'':<15} {'':<4}" + tail
        return
    blank = " " * len(head)
    for i, axis in enumerate(axes):
        yield (head if i == 0 else blank) + _axis_cells(axis) + (tail if i == 0 else "")


def _axis_cells(axis: AxisView) -> str:
    ax = f"{axis.axis} {axis.label}".strip()
    cw = "" if axis.controlword is None else f"{axis.controlword:04X} {axis.controlword_name}"
    return (f"{ax:<5} {axis.state:<22} {_num(axis.position):>11} {_num(axis.following_error):>8} "
            f"{cw:<15} {axis.mode_name:<4}")


def _ft_row(node: NodeState, ft: FtView) -> str:
    cells = [_force(v) for v in (*ft.forces, *ft.torques)]
    if ft.counts_per_n is None and any(c is not None for c in ft.counts):
        cells = [_num(c) for c in ft.counts]  # no calibration known: raw counts
    status = "-" if ft.status is None else f"0x{ft.status:08X}"
    flags = ",".join(ft.flags) or "-"
    return (f"{node.node_id:>3} {_cut(node.name, 12):<12} "
            + " ".join(f"{c:>9}" for c in cells)
            + f" {status:<10} {_num(ft.counter):>10} {flags}")


def _force(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _num(value: object) -> str:
    return "-" if value is None else str(value)


def _rel(state: LiveBusState, t: float | None) -> str:
    if t is None or state.first_t is None:
        return "-"
    return f"+{t - state.first_t:.3f}"


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def _clip(lines: Iterable[str], width: int) -> list[str]:
    return [line[:width].rstrip() for line in lines]
