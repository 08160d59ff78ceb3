"""render(): the screen holds the expected cells, in stable columns, within the width."""

from __future__ import annotations

import struct

from live_frames import emcy, frame, heartbeat

from hil.live.render import render
from hil.live.state import LiveBusState
from hil.topology import load_topology


def busy_state() -> LiveBusState:
    state = LiveBusState(load_topology(), label="virtual:test")
    state.feed(heartbeat(1, 0x00), 0.0)
    for k in range(1, 11):
        t = 0.05 * k
        state.feed(frame(0x080), t)
        state.feed(heartbeat(1, 0x05), t)
        state.feed(heartbeat(20, 0x05), t)
    state.feed(frame(0x181, struct.pack("<Hib", 0x1237, -123456, 7)), 0.51)
    state.feed(frame(0x201, struct.pack("<Hi", 0x000F, 0)), 0.51)
    state.feed(frame(0x194, struct.pack("<ii", 12_345, -20_000)), 0.52)
    state.feed(frame(0x494, struct.pack("<II", 1 << 30, 42)), 0.52)
    state.feed(emcy(11, 0x8611, 0x20), 0.53)
    return state


def _line(screen: str, start: str) -> str:
    return next(line for line in screen.splitlines() if line.lstrip().startswith(start))


def test_screen_has_the_expected_cells() -> None:
    screen = render(busy_state(), now=0.55)
    header = screen.splitlines()[0]
    assert "virtual:test" in header and "1000000 bit/s" in header and "frames/s" in header
    assert "SYNC 10" in screen and "period 50.00 ms" in screen
    row = _line(screen, "1 maestro_a")
    for cell in ("maestro", "OPER", "0.050s", "1 J1", "operation enabled", "-123456",
                 "000F enable op", "IP"):
        assert cell in row, cell
    ft = _line(screen, "20 ft_tool")  # the node table row comes first, then the F/T row
    assert "ft-sensor" in ft
    ft_row = [line for line in screen.splitlines() if line.lstrip().startswith("20 ft_tool")][1]
    assert "1.234" in ft_row and "-2.000" in ft_row and "range" in ft_row and "42" in ft_row
    emcy_row = _line(screen, "+0.530")
    assert "8611" in emcy_row and "following error" in emcy_row and "joint1" in emcy_row


def test_lines_fit_the_width_and_columns_are_stable() -> None:
    state = busy_state()
    for width in (120, 80):
        assert all(len(line) <= width for line in render(state, width=width).splitlines())
    first = render(state, now=0.55)
    state.feed(frame(0x181, struct.pack("<Hib", 0x0218, 5, 7)), 0.6)
    second = render(state, now=0.6)
    head1, head2 = _line(first, "id name"), _line(second, "id name")
    assert head1 == head2
    end = head1.index("position") + len("position")
    assert _line(first, "1 maestro_a")[:end].endswith("-123456")
    assert _line(second, "1 maestro_a")[:end].endswith(" 5")
    assert "fault" in _line(second, "1 maestro_a")


def test_silent_node_is_shown_lost() -> None:
    state = busy_state()
    assert "LOST" in _line(render(state, now=2.0), "1 maestro_a")


def test_empty_state_renders() -> None:
    screen = render(LiveBusState())
    assert "no frames yet" in screen and "no node seen yet" in screen and "(none)" in screen
