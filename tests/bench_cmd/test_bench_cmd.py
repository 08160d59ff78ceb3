"""`hil bench`: a real-time session on a python-can bus or a bridge, faults typed at stdin.

Each session runs the command function (or `hil.cli.main`) in a thread with a stdin the
test feeds line by line, on a virtual channel of its own (no SocketCAN here), and checks
the faults on the bus itself: a second virtual bus on the same channel, or a
python-can-remote client of the printed bridge URL.
"""

from __future__ import annotations

import io
import queue
import re
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import pytest

from hil.bench.interactive import CLEAR_SCREEN, BenchFaults
from hil.canopen.busconfig import close_bus, unique_virtual_channel
from hil.cli import build_parser, main
from hil.commands import bench as bench_cmd
from hil.live.commands import apply_command, parse_command
from hil.topology import load_topology

# One bench at a time across xdist workers (tox: --dist loadgroup): real-time runs need
# the CPU a second bench and its controller would take on a 2-core machine.
pytestmark = pytest.mark.xdist_group("bench")

NMT_START_ALL = can.Message(arbitration_id=0x000, data=bytes((0x01, 0x00)), is_extended_id=False)
HB_MAESTRO_A, HB_MAESTRO_B = 0x701, 0x702
TPDO1_MAESTRO_A = 0x181
UP_S = 20.0  # wall clock for a bench to come up (it takes about 1.5 s)


class LineFeed:
    """A stdin the test writes lines into; `readline` blocks like a terminal's."""

    def __init__(self) -> None:
        self._lines: queue.SimpleQueue[str] = queue.SimpleQueue()

    def send(self, line: str) -> None:
        self._lines.put(line + "\n")

    def close(self) -> None:
        self._lines.put("")

    def readline(self) -> str:
        return self._lines.get()


class Capture(io.TextIOBase):
    """A stdout other threads write to while the test reads it."""

    def __init__(self, tty: bool = False) -> None:
        self._parts: list[str] = []
        self._lock = threading.Lock()
        self._tty = tty

    def write(self, text: str) -> int:
        with self._lock:
            self._parts.append(text)
        return len(text)

    def isatty(self) -> bool:
        return self._tty

    def text(self) -> str:
        with self._lock:
            return "".join(self._parts)

    def wait_for(self, pattern: str, timeout: float = UP_S) -> re.Match[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = re.search(pattern, self.text())
            if found:
                return found
            time.sleep(0.02)
        raise AssertionError(f"{pattern!r} not in the output:\n{self.text()}")


class Session:
    """`hil bench ARGS` in a thread, with a LineFeed stdin and a Capture stdout."""

    def __init__(self, argv: list[str], *, tty: bool = False) -> None:
        self.stdin = LineFeed()
        self.out = Capture(tty)
        self.code: int | None = None
        args = build_parser().parse_args(["bench", *argv])
        self.thread = threading.Thread(target=self._run, args=(args,), daemon=True)
        self.thread.start()

    def _run(self, args: Any) -> None:
        self.code = bench_cmd.run(args, stdin=self.stdin, out=self.out)  # type: ignore[arg-type]

    def command(self, line: str, answer: str) -> None:
        """Type `line`, wait for its result line (`answer`, a regex)."""
        self.stdin.send(line)
        self.out.wait_for(rf"> {re.escape(line)}: {answer}", timeout=5.0)

    def finish(self, timeout: float = 15.0) -> int | None:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), f"the session did not end:\n{self.out.text()}"
        return self.code


def frames(bus: can.BusABC, seconds: float) -> set[int]:
    """COB-IDs received within `seconds`."""
    seen: set[int] = set()
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.1))
        if msg is not None:
            seen.add(msg.arbitration_id)
    return seen


def log_ids(path: Path) -> set[int]:
    with can.LogReader(str(path)) as reader:
        return {msg.arbitration_id for msg in reader}


@pytest.fixture
def channel() -> str:
    return unique_virtual_channel("bench-cmd")


def test_faults_typed_at_the_prompt_act_on_the_host_bus(tmp_path: Path, channel: str) -> None:
    probe = can.Bus(interface="virtual", channel=channel)
    try:
        session = Session(["-i", "virtual", "-c", channel, "--no-view", "--duration", "30",
                           "--log-dir", str(tmp_path)])
        session.out.wait_for("fault> ")
        probe.send(NMT_START_ALL)  # the test plays the NMT master: TPDOs start
        before = frames(probe, 0.6)
        assert {HB_MAESTRO_A, HB_MAESTRO_B, TPDO1_MAESTRO_A} <= before

        session.command("drop 0x181", "drop 0x181 frames")
        session.command("frobnicate 3", "error: unknown command 'frobnicate'")
        session.command("silence maestro_b", "maestro_b: heartbeat silenced")
        frames(probe, 0.15)  # frames already on their way
        during = frames(probe, 0.6)
        assert HB_MAESTRO_B not in during and TPDO1_MAESTRO_A not in during
        assert HB_MAESTRO_A in during  # everything else goes on

        session.command("clear", "every fault withdrawn")
        frames(probe, 0.15)
        assert {HB_MAESTRO_B, TPDO1_MAESTRO_A} <= frames(probe, 0.6)

        session.stdin.send("quit")
        assert session.finish() == 0
    finally:
        close_bus(probe)
    text = session.out.text()
    assert "stopped (quit)" in text
    logs = {name: tmp_path / f"bus_{name}.blf" for name in ("host", "drive_a", "drive_b")}
    for name, path in logs.items():
        assert f"bus log {name}: {path}" in text
        assert path.is_file()
    host = log_ids(logs["host"])
    assert {0x000, HB_MAESTRO_A, HB_MAESTRO_B, TPDO1_MAESTRO_A} <= host  # the NMT: rx too
    assert log_ids(logs["drive_a"])  # the drive bus ran too


def test_bridge_url_serves_the_host_bus(tmp_path: Path) -> None:
    session = Session(["--bridge", "--no-view", "--duration", "30", "--log-dir", str(tmp_path)])
    url = session.out.wait_for(r"served at (ws://127\.0\.0\.1:\d+/)").group(1)
    assert f"sra-controller run --config {tmp_path / 'controller.yaml'} -i remote -c {url}" \
        in session.out.text()
    assert (tmp_path / "controller.yaml").is_file()  # the config that fits the plant
    client = can.Bus(interface="remote", channel=url)
    try:
        assert {HB_MAESTRO_A, HB_MAESTRO_B} <= frames(client, 1.0)
    finally:
        close_bus(client)
    session.stdin.close()  # end of input ends the session too
    assert session.finish() == 0
    assert "stopped (end of input)" in session.out.text()
    assert HB_MAESTRO_A in log_ids(tmp_path / "bus_host.blf")


def test_cli_main_with_a_scripted_stdin(tmp_path: Path, channel: str,
                                        monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    script = "# a scripted session\nhelp silence\nsilence ft_tool\nbusoff 0x63\nquit\nclear\n"
    monkeypatch.setattr(sys, "stdin", io.StringIO(script))
    code = main(["bench", "-i", "virtual", "-c", channel, "--no-view", "--duration", "3",
                 "--log-dir", str(tmp_path)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "silence NODE\n    stop the node's heartbeat" in text
    assert "> silence ft_tool: ft_tool: heartbeat silenced" in text
    assert "> busoff 0x63: error: busoff: no node 99 in topology 'sra7'" in text
    assert "stopped (quit)" in text and "> clear" not in text  # nothing after quit
    for name in ("host", "drive_a", "drive_b"):
        with can.LogReader(str(tmp_path / f"bus_{name}.blf")) as reader:
            list(reader)


def test_duration_ends_the_session_and_the_view_is_drawn(tmp_path: Path, channel: str) -> None:
    session = Session(["-i", "virtual", "-c", channel, "--duration", "1.5", "--refresh", "0.2",
                       "--log-dir", str(tmp_path)], tty=True)
    assert session.finish(UP_S) == 0
    text = session.out.text()
    assert "stopped (duration 1.5 s)" in text
    assert CLEAR_SCREEN in text  # a terminal gets the screen redrawn in place
    screen = text.rsplit(CLEAR_SCREEN, 1)[1]
    assert "NODES" in screen and "maestro_a" in screen and "ft_tool" in screen
    assert f"host bus virtual:{channel}" in screen
    assert "control: waiting for the controller's first set-point" in screen
    assert "plant not armed" in screen and f"logs: {tmp_path}" in screen


def test_a_controller_set_point_starts_the_control_phase(tmp_path: Path, channel: str) -> None:
    controller = can.Bus(interface="virtual", channel=channel)
    try:
        session = Session(["-i", "virtual", "-c", channel, "--no-view", "--duration", "30",
                           "--log-dir", str(tmp_path)])
        session.out.wait_for("fault> ")
        controller.send(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False))
        session.out.wait_for(r"event control_start at t=", timeout=5.0)
        session.stdin.send("quit")
        code = session.finish()
    finally:
        close_bus(controller)
    assert "no controller set-point seen" not in session.out.text()
    assert code == 0, session.out.text()


@pytest.mark.parametrize(("argv", "message"), [
    (["--bridge", "-i", "virtual"], "--bridge serves the host bus itself"),
    (["--refresh", "0"], "--refresh: expected seconds > 0"),
    (["--duration", "-1"], "--duration: expected seconds > 0"),
    (["--plant", "no_such_plant"], "--plant no_such_plant: no such file"),
    (["--topology", "no_such_topology"], "--topology no_such_topology: no such file"),
    (["--scenario", "no_such_scenario"], "no_such_scenario: no such file"),
    (["-i", "no_such_interface", "-c", "x"], "known interfaces: "),
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], message: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", *argv, "--log-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil bench: error: ") and message in err
    assert len(err.strip().splitlines()) == 1


def test_a_bench_that_fails_is_exit_1(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                     channel: str) -> None:
    """The bench itself failing (here its run raises before anything is up) is exit 1
    with the error named (docs/cli.md "Exit codes")."""
    from hil.bench import runner

    def broken(self: runner.Bench) -> None:
        raise RuntimeError("no plant today")

    monkeypatch.setattr(runner.Bench, "run", broken)
    args = build_parser().parse_args(["bench", "--no-view", "-i", "virtual", "-c", channel,
                                      "--log-dir", str(tmp_path)])
    out = Capture()
    assert bench_cmd.run(args, stdin=LineFeed(), out=out) == 1
    assert "hil bench: error: bench: RuntimeError: no plant today" in out.text()


# -- the FaultTarget on its own: a stand-in bench ---------------------------------------------


class _Node:
    def __init__(self, name: str) -> None:
        self.name = name
        self.calls: list[tuple[str, Any]] = []

    def inject_dropout(self, on: bool) -> None:
        self.calls.append(("dropout", on))

    def silence_heartbeat(self, on: bool) -> None:
        self.calls.append(("silence", on))


class _StandIn:
    """What BenchFaults uses of a Bench, recording what it is asked to do."""

    def __init__(self) -> None:
        self.settings = SimpleNamespace(topology=load_topology())
        self.nodes = {n.name: _Node(n.name) for n in self.settings.topology.nodes}
        self.rules: list[tuple[Any, str | None]] = []
        loop = SimpleNamespace(call=lambda fn, timeout=None: fn())
        self.arm = SimpleNamespace(loop=loop, drives=(), nodes=self.nodes, sensors={})

    def add_frame_fault(self, rule: Any, bus: str | None = None) -> None:
        self.rules.append((rule, bus))

    def node(self, name: str) -> _Node:
        return self.nodes[name]


def test_frame_faults_go_on_the_bus_of_the_nodes_they_name() -> None:
    bench = _StandIn()
    faults = BenchFaults(bench)  # type: ignore[arg-type]
    topology = bench.settings.topology
    for line in ("drop HB@joint3", "drop 0x181", "delay TPDO1 5", "corrupt EMCY@joint6"):
        apply_command(parse_command(line, topology), faults)
    assert [bus for _rule, bus in bench.rules] == ["drive_a", "host", "host", "drive_b"]


def test_node_faults_without_a_node_reach_every_host_node() -> None:
    bench = _StandIn()
    apply_command(parse_command("silence maestro_a"), BenchFaults(bench))  # type: ignore[arg-type]
    assert bench.nodes["maestro_a"].calls == [("silence", True)]
    with pytest.raises(ValueError, match="no fault hook"):
        BenchFaults(bench).node_fault(None, "bus_off", duration_us=1)  # type: ignore[arg-type]


def test_ft_dropout_ends_after_that_many_host_syncs() -> None:
    bench = _StandIn()
    faults = BenchFaults(bench)  # type: ignore[arg-type]
    hub = SimpleNamespace(sync_count=10, add_tap=lambda tap: tap)
    faults.attach(hub)  # type: ignore[arg-type]
    apply_command(parse_command("ft-dropout ft_tool 3", bench.settings.topology), faults)
    sensor = bench.nodes["ft_tool"]
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    for count in (11, 12):
        hub.sync_count = count
        faults._tap(sync, "tx")
    assert sensor.calls == [("dropout", True)]
    hub.sync_count = 13
    faults._tap(sync, "tx")
    assert sensor.calls == [("dropout", True), ("dropout", False)]
