"""Bus configuration follows python-can's conventions; open_bus errors say what to do."""

from __future__ import annotations

import argparse
import errno
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import can.util
import pytest

from hil.canopen import busconfig
from hil.canopen.busconfig import (
    BusConfig,
    BusConfigError,
    BusOpenError,
    add_bus_arguments,
    close_bus,
    config_from_args,
    open_bus,
    resolve_bus_config,
    unique_virtual_channel,
)

CAN_ENV = [
    "CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG",
    "CAN_INTERFACE_HOST", "CAN_CHANNEL_HOST", "CAN_BITRATE_HOST", "CAN_CONFIG_HOST",
]


@pytest.fixture(autouse=True)
def hermetic_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No CAN_* variables, no can.rc, and can.conf only where the test writes it."""
    for name in CAN_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(can, "rc", {})
    conf = tmp_path / "can.conf"
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(conf)])
    return conf


def test_explicit_arguments_win() -> None:
    cfg = resolve_bus_config("virtual", "ch-a", 500_000, receive_own_messages=True)
    assert cfg == BusConfig("virtual", "ch-a", 500_000, {"receive_own_messages": True})


def test_environment_fills_what_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "env-channel")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    cfg = resolve_bus_config()
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "env-channel", 250_000)
    # an explicit value still beats the environment, field by field
    cfg = resolve_bus_config(channel="mine")
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "mine", 250_000)


def test_can_config_json_and_context(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE_HOST", "virtual")
    monkeypatch.setenv("CAN_CHANNEL_HOST", "host-bus")
    monkeypatch.setenv("CAN_CONFIG_HOST", '{"receive_own_messages": true}')
    cfg = resolve_bus_config(config_context="HOST")
    assert cfg == BusConfig("virtual", "host-bus", None, {"receive_own_messages": True})


def test_config_file_is_read(hermetic_config: Path) -> None:
    hermetic_config.write_text(
        "[default]\ninterface = virtual\nchannel = from-file\nbitrate = 125000\n"
        "[drive]\ninterface = virtual\nchannel = drive-file\n"
    )
    assert resolve_bus_config() == BusConfig("virtual", "from-file", 125_000)
    assert resolve_bus_config(config_context="drive").channel == "drive-file"


def test_environment_beats_file(hermetic_config: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    hermetic_config.write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert resolve_bus_config().channel == "from-env"


def test_ignore_config_uses_arguments_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_BITRATE", "250000")
    cfg = resolve_bus_config("virtual", "x", ignore_config=True)
    assert cfg.bitrate is None


def test_no_interface_anywhere_says_how_to_configure() -> None:
    with pytest.raises(BusConfigError, match="no CAN interface configured") as info:
        resolve_bus_config(channel="x")
    assert "-i/--interface" in str(info.value) and "CAN_INTERFACE" in str(info.value)


def test_unknown_interface_lists_the_known_ones() -> None:
    with pytest.raises(BusConfigError, match="virtual"):
        resolve_bus_config("nosuchcan", "x")


def test_missing_channel_is_an_error() -> None:
    with pytest.raises(BusConfigError, match="no CAN channel"):
        resolve_bus_config("virtual")


@pytest.mark.parametrize("bad", ["fast", "-5", "0"])
def test_bad_bitrate(monkeypatch: pytest.MonkeyPatch, bad: str) -> None:
    monkeypatch.setenv("CAN_BITRATE", bad)
    with pytest.raises(BusConfigError, match="bitrate"):
        resolve_bus_config("virtual", "x")


def test_config_is_frozen_hashable_and_owns_its_kwargs() -> None:
    extra = {"receive_own_messages": True}
    cfg = BusConfig("virtual", "c", None, extra)
    extra["receive_own_messages"] = False
    assert cfg.kwargs == {"receive_own_messages": True}
    with pytest.raises(AttributeError):
        cfg.channel = "other"  # type: ignore[misc]
    assert hash(cfg) == hash(BusConfig("virtual", "c", None, {"other": 1}))
    assert str(BusConfig("socketcan", "vcan0", 500_000)) == "socketcan:vcan0 @ 500000 bit/s"


def _parser(prefix: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser, prefix=prefix)
    return parser


def test_cli_flags_are_python_cans() -> None:
    args = _parser().parse_args(
        ["-i", "virtual", "-c", "cli", "-b", "1000000", "--bus-kwarg", "receive_own_messages=True",
         "--bus-kwarg", "rx_queue_size=10"]
    )
    assert config_from_args(args) == BusConfig(
        "virtual", "cli", 1_000_000, {"receive_own_messages": True, "rx_queue_size": 10}
    )
    long_form = _parser().parse_args(["--interface", "virtual", "--channel", "c", "--bitrate", "5"])
    assert config_from_args(long_form) == BusConfig("virtual", "c", 5)


def test_cli_missing_flags_fall_back_to_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    assert config_from_args(_parser().parse_args([])) == BusConfig("virtual", "envchan")


def test_prefixed_flags_for_a_second_bus() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    add_bus_arguments(parser, prefix="drive-a")
    args = parser.parse_args(["-i", "virtual", "-c", "host",
                              "--drive-a-interface", "virtual", "--drive-a-channel", "da"])
    assert config_from_args(args).channel == "host"
    assert config_from_args(args, prefix="drive-a").channel == "da"


def test_bad_bus_kwarg_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["--bus-kwarg", "no-equals-sign"])
    assert "KEY=VALUE" in capsys.readouterr().err


def test_cli_args_round_trip() -> None:
    cfg = BusConfig("remote", "ws://127.0.0.1:4711/", 500_000, {"receive_own_messages": True})
    assert cfg.cli_args()[:4] == ["-i", "remote", "-c", "ws://127.0.0.1:4711/"]
    assert config_from_args(_parser().parse_args(cfg.cli_args())) == cfg


def test_unique_virtual_channels_differ_within_and_across_processes() -> None:
    names = {unique_virtual_channel("bench") for _ in range(1000)}
    assert len(names) == 1000 and all(n.startswith("bench-") for n in names)
    code = "from hil.canopen.busconfig import unique_virtual_channel as u; print(u('bench'))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True, timeout=60).stdout.strip()
    assert other.startswith("bench-") and other not in names


def test_open_bus_virtual_round_trip() -> None:
    cfg = BusConfig("virtual", unique_virtual_channel("t"))
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01"
    finally:
        close_bus(a)
        close_bus(b)


def test_open_bus_extra_overrides() -> None:
    cfg = BusConfig("virtual", unique_virtual_channel("t"))
    bus = open_bus(cfg, receive_own_messages=True)
    try:
        bus.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        assert bus.recv(1.0) is not None  # only with receive_own_messages
    finally:
        close_bus(bus)


def test_open_bus_ignores_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    # A resolved config is final: CAN_CONFIG must not sneak in other arguments.
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": true}')
    bus = open_bus(BusConfig("virtual", unique_virtual_channel("t")))
    try:
        bus.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        assert bus.recv(0.1) is None
    finally:
        close_bus(bus)


def test_missing_socketcan_interface_names_it_and_the_setup_script() -> None:
    name = "vcanhilnone9"
    assert not Path(f"/sys/class/net/{name}").exists()
    with pytest.raises(BusOpenError) as info:
        open_bus(BusConfig("socketcan", name))
    text = str(info.value)
    assert f"'{name}'" in text and f"sudo scripts/vcan-setup.sh {name}" in text
    assert isinstance(info.value, can.CanInitializationError)


def test_kernel_without_socketcan_is_explained(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_af_can(**kwargs: object) -> can.BusABC:
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    monkeypatch.setattr(busconfig, "_check_socketcan_channel", lambda channel: None)
    monkeypatch.setattr(can, "Bus", no_af_can)
    with pytest.raises(BusOpenError, match="no SocketCAN support") as info:
        open_bus(BusConfig("socketcan", "vcan0"))
    assert "-i remote" in str(info.value)


def _dead_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])  # closed again: nothing listens there


def test_remote_without_bridge_names_the_url() -> None:
    url = f"ws://127.0.0.1:{_dead_port()}/"
    with pytest.raises(BusOpenError) as info:
        open_bus(BusConfig("remote", url))
    assert url in str(info.value) and "hil bridge" in str(info.value)


# python-can-remote leaves its HTTP connection to the garbage collector when the
# handshake fails; the ResourceWarning is the library's, not ours.
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_remote_on_a_non_bridge_server() -> None:
    # Something listens, but answers no websocket: not "nobody answers".
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        import threading

        def answer() -> None:
            conn, _ = srv.accept()
            with conn:
                conn.recv(4096)
                conn.sendall(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")

        t = threading.Thread(target=answer, daemon=True)
        t.start()
        with pytest.raises(BusOpenError, match="not a python-can-remote bridge"):
            open_bus(BusConfig("remote", f"ws://127.0.0.1:{port}/"))
        t.join(5)


@pytest.mark.vcan
@pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"),
                    reason="no vcan0 on this host (create it with sudo scripts/vcan-setup.sh)")
def test_socketcan_vcan0_round_trip() -> None:
    cfg = resolve_bus_config("socketcan", "vcan0", ignore_config=True)
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        a.send(can.Message(arbitration_id=0x321, data=b"\xAA\x55", is_extended_id=False))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x321 and bytes(got.data) == b"\xAA\x55"
    finally:
        close_bus(a)
        close_bus(b)


def test_close_bus_bounds_the_wait_for_a_bridge_that_never_answers_the_close(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """python-can-remote's own shutdown would wait for the close answer for ever."""
    from hil.canopen.bridge import LoopbackBridge
    from hil.canopen.bridge_direct import DirectClient
    from hil.canopen.busconfig import REMOTE_CLOSE_S

    with LoopbackBridge() as bridge:
        owner = bridge.open_attached_bus()
        quick = open_bus(BusConfig("remote", bridge.url))
        deaf = open_bus(BusConfig("remote", bridge.url))
        release = threading.Event()
        try:
            deadline = time.monotonic() + 5
            while bridge.client_count < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            t0 = time.monotonic()
            close_bus(quick)  # answered at once
            assert time.monotonic() - t0 < 1.0
            # From now the bridge reads nothing more: the close frame is never answered.
            monkeypatch.setattr(DirectClient, "_read_available",
                                lambda self: release.wait(10.0) or True)
            t0 = time.monotonic()
            close_bus(deaf)
            took = time.monotonic() - t0
            assert REMOTE_CLOSE_S - 0.05 <= took < REMOTE_CLOSE_S + 1.5
            assert deaf._is_shutdown
        finally:
            monkeypatch.undo()
            release.set()
            close_bus(owner)
