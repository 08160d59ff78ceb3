"""Bus configuration by python-can's own conventions (DESIGN "Buses").

A bus is what python-can calls a configuration: an interface, a channel, an optional
bitrate and backend keyword arguments. They come from the command line (`-i/-c/-b`, the
same flags as python-can's tools), from `CAN_INTERFACE` / `CAN_CHANNEL` / `CAN_BITRATE`
(and `CAN_CONFIG`) or from `can.conf`, resolved by `can.util.load_config` itself, so the
precedence is exactly python-can's: explicit values, then `can.rc`, then the environment,
then the config files. There is deliberately no second config language here.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import logging
import os
import socket
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import can
import can.util

__all__ = [
    "BusConfig",
    "BusConfigError",
    "BusOpenError",
    "add_bus_arguments",
    "close_bus",
    "config_from_args",
    "open_bus",
    "resolve_bus_config",
    "unique_virtual_channel",
]

log = logging.getLogger(__name__)

VCAN_SETUP_HINT = "sudo scripts/vcan-setup.sh"
REMOTE_CLOSE_S = 2.0  # s a python-can-remote bus waits for the bridge to answer its close

# Keys of load_config's result that BusConfig holds as its own fields.
_OWN_KEYS = ("interface", "channel", "bitrate")


class BusConfigError(ValueError):
    """The configuration sources do not name a usable bus."""


class BusOpenError(can.CanInitializationError):
    """A configured bus could not be opened; the message says what to do about it.

    A subclass of python-can's own initialisation error, so callers that already catch
    python-can errors keep working.
    """


@dataclass(frozen=True)
class BusConfig:
    """One CAN bus as python-can sees it: `can.Bus(interface, channel, bitrate, **kwargs)`."""

    interface: str
    channel: Any
    bitrate: int | None = None
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        # Own copy: a caller mutating its dict afterwards must not change a frozen config.
        object.__setattr__(self, "kwargs", dict(self.kwargs))

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for `can.Bus(...)`."""
        out: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.bitrate is not None:
            out["bitrate"] = self.bitrate
        out.update(self.kwargs)
        return out

    def cli_args(self) -> list[str]:
        """The same bus as command-line flags, for starting another process on it."""
        args = ["-i", self.interface, "-c", str(self.channel)]
        if self.bitrate is not None:
            args += ["-b", str(self.bitrate)]
        for key, value in self.kwargs.items():
            args += ["--bus-kwarg", f"{key}={value}"]
        return args

    def __str__(self) -> str:
        text = f"{self.interface}:{self.channel}"
        if self.bitrate is not None:
            text += f" @ {self.bitrate} bit/s"
        return text


def resolve_bus_config(
    interface: str | None = None,
    channel: Any = None,
    bitrate: int | None = None,
    *,
    config_context: str | None = None,
    ignore_config: bool = False,
    **kwargs: Any,
) -> BusConfig:
    """Complete a partial bus description from python-can's config sources.

    Explicit arguments win; whatever is missing comes from `can.util.load_config`
    (`can.rc`, the `CAN_*` environment variables, `can.conf`), with `config_context`
    selecting `CAN_INTERFACE_<ctx>` / a `[ctx]` section as python-can does. With
    `ignore_config` only the arguments count, as with `can.Bus(ignore_config=True)`.
    """
    given: dict[str, Any] = dict(kwargs)
    if interface is not None:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if bitrate is not None:
        given["bitrate"] = bitrate
    if ignore_config:
        merged = given
        merged.setdefault("interface", None)
        merged.setdefault("channel", None)
        if merged["interface"] is not None and merged["interface"] not in can.VALID_INTERFACES:
            raise BusConfigError(_unknown_interface(merged["interface"]))
    else:
        try:
            merged = dict(can.util.load_config(config=given, context=config_context))
        except can.CanInterfaceNotImplementedError as exc:
            if '"None"' in str(exc):  # no source named an interface at all
                raise BusConfigError(_no_interface_message()) from exc
            raise BusConfigError(f"{exc}; {_interface_list()}") from exc
    if merged.get("interface") is None:
        raise BusConfigError(_no_interface_message())
    if merged.get("channel") is None:
        raise BusConfigError(
            f"no CAN channel configured for interface {merged['interface']!r}: pass "
            "-c/--channel, set CAN_CHANNEL, or add 'channel' to can.conf"
        )
    rate = merged.get("bitrate")
    if rate is not None:
        try:
            rate = int(rate)
        except (TypeError, ValueError) as exc:
            raise BusConfigError(f"bitrate must be an integer, got {rate!r}") from exc
        if rate <= 0:
            raise BusConfigError(f"bitrate must be positive, got {rate}")
    extra = {k: v for k, v in merged.items() if k not in _OWN_KEYS}
    return BusConfig(str(merged["interface"]), merged["channel"], rate, extra)


def _interface_list() -> str:
    return "known interfaces: " + ", ".join(sorted(can.VALID_INTERFACES))


def _unknown_interface(name: str) -> str:
    return f"unknown CAN interface {name!r}; {_interface_list()}"


def _no_interface_message() -> str:
    return (
        "no CAN interface configured: pass -i/--interface (e.g. -i virtual, -i socketcan "
        "-c vcan0, -i remote -c ws://127.0.0.1:PORT/), set CAN_INTERFACE, or write can.conf"
    )


def add_bus_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    *,
    prefix: str | None = None,
    title: str | None = None,
) -> None:
    """Add python-can's bus flags `-i/--interface`, `-c/--channel`, `-b/--bitrate`.

    With `prefix` (e.g. "drive-a") the flags become `--drive-a-interface` etc. for a
    second bus, as python-can's own `can.cli` spells them. Every flag defaults to None
    so that missing values fall through to the environment and can.conf.
    `--bus-kwarg KEY=VALUE` (repeatable) passes backend keyword arguments.
    """
    if isinstance(parser, argparse.ArgumentParser):
        group: Any = parser.add_argument_group(
            title or (f"bus ({prefix})" if prefix else "bus (python-can)")
        )
    else:
        group = parser
    dest = _dest_prefix(prefix)
    group.add_argument(
        *([f"--{prefix}-interface"] if prefix else ["-i", "--interface"]),
        dest=f"{dest}interface",
        default=None,
        metavar="INTERFACE",
        help="python-can interface (virtual, socketcan, remote, ...); default from "
        "CAN_INTERFACE or can.conf",
    )
    group.add_argument(
        *([f"--{prefix}-channel"] if prefix else ["-c", "--channel"]),
        dest=f"{dest}channel",
        default=None,
        metavar="CHANNEL",
        help="channel (vcan0, ws://127.0.0.1:PORT/, a virtual channel name); default from "
        "CAN_CHANNEL or can.conf",
    )
    group.add_argument(
        *([f"--{prefix}-bitrate"] if prefix else ["-b", "--bitrate"]),
        dest=f"{dest}bitrate",
        type=int,
        default=None,
        metavar="BITRATE",
        help="nominal bitrate in bit/s; default from CAN_BITRATE or can.conf",
    )
    group.add_argument(
        f"--{prefix}-bus-kwarg" if prefix else "--bus-kwarg",
        dest=f"{dest}bus_kwarg",
        action="append",
        default=None,
        type=_parse_kwarg,
        metavar="KEY=VALUE",
        help="extra keyword argument for the python-can bus (repeatable)",
    )


def config_from_args(namespace: argparse.Namespace, *, prefix: str | None = None) -> BusConfig:
    """The BusConfig named by flags added with `add_bus_arguments` (plus env / can.conf)."""
    dest = _dest_prefix(prefix)
    pairs = getattr(namespace, f"{dest}bus_kwarg", None) or []
    return resolve_bus_config(
        getattr(namespace, f"{dest}interface", None),
        getattr(namespace, f"{dest}channel", None),
        getattr(namespace, f"{dest}bitrate", None),
        **dict(pairs),
    )


def _dest_prefix(prefix: str | None) -> str:
    return f"{prefix.replace('-', '_')}_" if prefix else ""


def _parse_kwarg(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    key = key.strip().replace("-", "_")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, can.util.cast_from_string(value)


def open_bus(config: BusConfig, **extra: Any) -> can.BusABC:
    """Open the configured bus, turning the usual failures into messages a user can act on.

    `extra` adds or overrides keyword arguments (e.g. `receive_own_messages=True`).
    The bus is opened with `ignore_config=True`: the BusConfig is already resolved and
    nothing from the environment may change it behind the caller's back.
    """
    kwargs = config.bus_kwargs()
    kwargs.update(extra)
    interface = config.interface
    if interface == "socketcan":
        _check_socketcan_channel(str(config.channel))
    try:
        return can.Bus(ignore_config=True, **kwargs)
    except BusOpenError:
        raise
    except Exception as exc:
        raise BusOpenError(_open_failure(config, exc)) from exc


def close_bus(bus: can.BusABC) -> None:
    """Shut a bus down without raising: teardown must not fail because the peer left.

    python-can-remote's client raises OSError from shutdown() when the bridge has already
    closed the connection, leaves its socket open, and retries (and complains) from
    `__del__`; and its shutdown waits for the bridge's close frame without a limit (a
    bridge busy writing to it answers late, or never). Here a python-can-remote bus gets
    its close frame, REMOTE_CLOSE_S for the answer, then it is marked shut down and its
    socket closed.
    """
    if hasattr(bus, "remote_protocol"):
        _close_remote(bus)
        return
    try:
        bus.shutdown()
    except Exception:
        log.debug("shutdown of %r failed; marking it shut down", bus, exc_info=True)
        can.BusABC.shutdown(bus)


def _close_remote(bus: can.BusABC) -> None:
    """python-can-remote's `RemoteBus.shutdown`, with a deadline for the close handshake."""
    if getattr(bus, "_is_shutdown", False):
        return
    from can_remote.protocol import RemoteError
    from can_remote.websocket import WebsocketClosed

    protocol = bus.remote_protocol  # type: ignore[attr-defined]
    deadline = time.monotonic() + REMOTE_CLOSE_S
    try:
        protocol.close()  # our close frame; the bridge answers with its own
        while (left := deadline - time.monotonic()) > 0:
            with contextlib.suppress(RemoteError):
                protocol.recv(min(left, 0.2))  # frames still on their way are dropped
    except (WebsocketClosed, OSError):
        pass  # closed: the answer came, or the bridge had gone already
    except Exception:
        log.debug("closing %r failed; marking it shut down", bus, exc_info=True)
    finally:
        can.BusABC.shutdown(bus)
        sock = getattr(bus, "socket", None)
        if isinstance(sock, socket.socket):
            with contextlib.suppress(OSError):
                sock.close()


def _check_socketcan_channel(channel: str) -> None:
    """Name the missing interface before the kernel's bare ENODEV/EAFNOSUPPORT does."""
    sysfs = Path("/sys/class/net")
    if sysfs.is_dir() and not (sysfs / channel).exists():
        raise BusOpenError(
            f"socketcan interface {channel!r} does not exist on this host; a bench user "
            f"creates it with `{VCAN_SETUP_HINT} {channel}` (needs the vcan kernel module). "
            "Without SocketCAN, use `-i virtual` in one process or `hil bridge` and "
            "`-i remote -c ws://127.0.0.1:PORT/` across processes."
        )


def _open_failure(config: BusConfig, exc: BaseException) -> str:
    interface, channel = config.interface, config.channel
    if interface == "socketcan":
        errno = getattr(exc, "errno", None)
        if errno == 97:  # EAFNOSUPPORT: the kernel has no AF_CAN at all
            return (
                f"cannot open socketcan channel {channel!r}: this kernel has no SocketCAN "
                "support (AF_CAN). Use `hil bridge` and `-i remote -c ws://127.0.0.1:PORT/` "
                "across processes, or `-i virtual` in one process."
            )
        if errno == 19:  # ENODEV: raced with the sysfs check, or no sysfs
            return (
                f"socketcan interface {channel!r} does not exist; create it with "
                f"`{VCAN_SETUP_HINT} {channel}`"
            )
        return f"cannot open socketcan channel {channel!r}: {exc}"
    if interface == "remote":
        url = str(channel)
        parsed = urlparse(url if "://" in url else "ws://" + url)
        where = parsed.netloc or url
        if isinstance(exc, OSError):  # refused, reset, timed out, unknown host
            return (
                f"no python-can-remote bridge answers at {url} ({where}: {exc}); start one "
                "with `hil bridge` and use the channel URL it prints"
            )
        return (
            f"{url} answered but is not a python-can-remote bridge, or refused the bus "
            f"request ({type(exc).__name__}: {exc})"
        )
    return f"cannot open {interface} bus on channel {channel!r}: {type(exc).__name__}: {exc}"


_channel_counter = itertools.count(1)
_process_tag = uuid.uuid4().hex[:8]


def unique_virtual_channel(prefix: str = "hil") -> str:
    """A virtual channel name no other bench in this process (or any other) will use.

    python-can's virtual channels are process-global by name; two benches that picked
    the same name would silently hear each other's frames.
    """
    return f"{prefix}-{os.getpid()}-{_process_tag}-{next(_channel_counter)}"
