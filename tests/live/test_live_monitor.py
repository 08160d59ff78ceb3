"""`hil monitor` and LiveView: in-process on a virtual channel, and as a process for the
exit paths (python-can virtual channels do not cross processes)."""

from __future__ import annotations

import io
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import can.interfaces.virtual
import pytest
from live_frames import frame, heartbeat

from hil.canopen.busconfig import unique_virtual_channel
from hil.cli import build_parser, main
from hil.commands import monitor
from hil.commands.monitor import CLEAR_SCREEN, LiveView

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _no_can_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONPATH"] = str(REPO)
    return env


def _wait_for_listener(channel: str, count: int, timeout: float = 5.0) -> None:
    """Until `count` buses are open on a virtual channel (frames before that are lost)."""
    deadline = time.monotonic() + timeout
    while len(can.interfaces.virtual.channels.get(channel, ())) < count:
        assert time.monotonic() < deadline, "the monitor never opened its bus"
        time.sleep(0.01)


def _frames() -> list[can.Message]:
    return [
        heartbeat(1, 0x05),
        heartbeat(20, 0x05),
        frame(0x080),
        frame(0x181, struct.pack("<Hib", 0x1237, 4242, 7)),
        frame(0x194, struct.pack("<ii", 30_000, 0)),
        frame(0x08B, struct.pack("<HBB4x", 0x8611, 0x20, 0)),
    ]


def test_monitor_shows_and_logs_the_frames_of_its_bus(tmp_path: Path) -> None:
    channel = unique_virtual_channel("monitor")
    log = tmp_path / "bus.blf"
    args = build_parser().parse_args(
        ["monitor", "-i", "virtual", "-c", channel, "-b", "500000", "--topology", "sra7",
         "--duration", "1", "--once", "--log", str(log)])
    out = io.StringIO()
    result: dict[str, int] = {}
    with can.Bus(interface="virtual", channel=channel) as sender:
        thread = threading.Thread(target=lambda: result.update(rc=args.func(args, out=out)))
        thread.start()
        _wait_for_listener(channel, 2)
        sent = _frames()
        for msg in sent:
            sender.send(msg)
        thread.join(timeout=10)
    assert not thread.is_alive()
    assert result["rc"] == 0
    screen = out.getvalue()
    assert screen.count("NODES") == 1  # --once: a single screen, at the end
    assert CLEAR_SCREEN not in screen  # not a TTY
    assert "virtual:" in screen and "500000 bit/s" in screen
    row = next(line for line in screen.splitlines() if line.lstrip().startswith("1 maestro_a"))
    assert "OPER" in row and "operation enabled" in row and "4242" in row
    assert "following error" in screen and "3.000" in screen
    logged = list(can.BLFReader(str(log)))
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [
        (m.arbitration_id, bytes(m.data)) for m in sent]


class _InterruptedBus:
    """A bus that delivers some frames, then raises KeyboardInterrupt as Ctrl-C would."""

    def __init__(self, frames: list[can.Message]) -> None:
        self.frames = list(frames)
        self.closed = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.frames:
            return self.frames.pop(0)
        raise KeyboardInterrupt

    def shutdown(self) -> None:
        self.closed = True


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_ctrl_c_exits_0_closes_the_bus_and_completes_the_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    frames = _frames()
    for k, msg in enumerate(frames):
        msg.timestamp = time.time() + 0.001 * k
    bus = _InterruptedBus(frames)
    monkeypatch.setattr(monitor, "open_bus", lambda config, **kw: bus)
    log = tmp_path / f"bus{suffix}"
    out = io.StringIO()
    args = build_parser().parse_args(["monitor", "-i", "virtual", "-c", "unused",
                                      "--log", str(log)])
    assert monitor.run(args, out=out) == 0
    assert bus.closed
    logged = list(can.LogReader(str(log)))
    assert [m.arbitration_id for m in logged] == [m.arbitration_id for m in frames]


def test_sigint_on_the_command_line(tmp_path: Path) -> None:
    log = tmp_path / "bus.blf"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "monitor", "-i", "virtual", "-c",
         unique_virtual_channel("sigint"), "--refresh", "0.1", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_clean_env(), cwd=REPO)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # the first screen: the command runs
        assert "nominal" in first
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert list(can.BLFReader(str(log))) == []  # a complete, readable (empty) file


def test_bad_interface_exits_2_naming_the_flag() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "monitor", "-i", "no-such-interface", "-c", "x",
         "--duration", "1"],
        capture_output=True, text=True, env=_clean_env(), cwd=REPO, timeout=30)
    assert proc.returncode == 2
    assert "-i/--interface" in proc.stderr and "no-such-interface" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_bus_that_is_not_there_exits_5_naming_the_flag(
        capsys: pytest.CaptureFixture[str]) -> None:
    """A channel the host does not have is a bus that cannot be opened, as a bridge
    nobody serves: exit 5 (docs/cli.md "Exit codes"), one line naming the flag."""
    assert main(["monitor", "-i", "socketcan", "-c", "nosuchcan7", "--duration", "0.1"]) == 5
    err = capsys.readouterr().err
    assert err.startswith("hil monitor: error: -c/--channel") and "nosuchcan7" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("argv", "env", "expected"), [
    (["-c", "x"], {"CAN_INTERFACE": "bogus"}, "CAN_INTERFACE"),
    (["-i", "virtual"], {}, "-c/--channel"),
    (["-i", "virtual", "-c", "x", "--log", "frames.unknown"], {}, "--log"),
    (["-i", "virtual", "-c", "x", "--log", "frames"], {}, "frames.blf"),
    (["-i", "virtual", "-c", "x", "--topology", "no-such-bench"], {}, "--topology"),
    (["-i", "virtual", "-c", "x", "--bus", "drive_a"], {}, "--topology"),
    (["-i", "virtual", "-c", "x", "--topology", "sra7", "--bus", "nope"], {}, "--bus nope"),
    (["-i", "virtual", "-c", "x", "--refresh", "0"], {}, "--refresh"),
])
def test_bad_input_exits_2(
    argv: list[str], env: dict[str, str], expected: str, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str], tmp_path: Path,
) -> None:
    monkeypatch.chdir(tmp_path)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert main(["monitor", *argv, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil monitor: error:") and expected in err
    assert not (tmp_path / "frames.unknown").exists()


def test_live_view_with_a_clock_and_threads() -> None:
    now = [100.0]
    view = LiveView(clock=lambda: now[0], label="bench host")
    view.tap(heartbeat(5, 0x05), "rx")
    now[0] = 100.5
    view.feed(heartbeat(5, 0x05))
    assert view.state.nodes[5].last_heartbeat == 100.5
    now[0] = 101.0

    def feeder() -> None:
        for k in range(500):
            view.feed(frame(0x080), 100.0 + k * 1e-3)

    threads = [threading.Thread(target=feeder) for _ in range(2)]
    for thread in threads:
        thread.start()
    screens = [view.screen() for _ in range(20)]
    for thread in threads:
        thread.join()
    assert all("bench host" in s for s in screens)
    assert view.state.sync.count == 1000
    assert "0.500s" in view.screen()  # heartbeat age as of the clock
    assert all(len(line) <= 80 for line in view.screen(width=80).splitlines())


def test_watch_redraws_with_clear_screen_on_a_tty() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    class Quiet:
        def recv(self, timeout: float | None = None) -> Any:
            time.sleep(timeout or 0)
            return None

    out = Tty()
    monitor.watch(Quiet(), LiveView(), refresh=0.05, duration=0.3, out=out,  # type: ignore[arg-type]
                  stop=threading.Event())
    assert out.getvalue().count(CLEAR_SCREEN) >= 3
