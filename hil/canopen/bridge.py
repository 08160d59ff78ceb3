"""Loopback bridge: one python-can virtual channel shared with other processes.

Where the kernel has no SocketCAN (the machines that build and test this project), a
bench serves a fresh `virtual` channel through python-can-remote's websocket server so
that the controller, a canopen master in a test, or `hil monitor` in another process can
open it with `-i remote -c ws://127.0.0.1:PORT/`. In the bench process itself, nodes
should open the same channel directly (`local_config()`): in-process frames then never
pay for the websocket.

python-can-remote's `RemoteServer` runs one handler thread per client (plus one thread
that forwards bus frames to it) and does not track them (`daemon_threads`). This module
tracks every accepted connection and thread so that `stop()` leaves nothing behind: no
listening socket, no client connection, no thread. It binds 127.0.0.1 on an ephemeral
port unless told otherwise, so two benches never share a port.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import queue
import socket
import threading
from types import TracebackType
from typing import Any

import can
from can_remote import RemoteServer
from can_remote.server import ClientRequestHandler
from can_remote.websocket import get_accept_key

from hil.canopen.bridge_direct import AttachedBus, DirectClient, DirectFanout
from hil.canopen.busconfig import BusConfig, open_bus, unique_virtual_channel

__all__ = ["LoopbackBridge", "is_loopback_host"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
# serve_forever's poll interval bounds how long stop() waits for the accept loop.
_POLL_INTERVAL_S = 0.05


def is_loopback_host(host: str) -> bool:
    """True if every address `host` names is a loopback address."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


_previous_excepthook: Any = None


def _quiet_vanished_client(args: threading.ExceptHookArgs) -> None:
    """python-can-remote 0.3.0's per-client send thread dies with BrokenPipeError (or a
    reset) when its client process exits mid-stream, and prints a traceback although a
    controller that stops is normal on a bench. Only that case is logged at debug level;
    everything else goes to the previous hook."""
    if (isinstance(args.exc_value, BrokenPipeError | ConnectionResetError)
            and _runs_send_to_client(args.thread)):
        log.debug("bridge: a client went away while frames were sent to it: %s",
                  args.exc_value)
        return
    _previous_excepthook(args)


def _runs_send_to_client(thread: threading.Thread | None) -> bool:
    """Whether `thread` is python-can-remote's forwarder. Its target is gone by the time
    the hook runs (Thread.run deletes it), so the name threading gives a thread with an
    unnamed target, `Thread-N (_send_to_client)`, says it."""
    target = getattr(thread, "_target", None)
    name = getattr(thread, "name", "") or ""
    return (getattr(target, "__name__", "") == "_send_to_client"
            or name.endswith("(_send_to_client)"))


def _install_quiet_hook() -> None:
    """Once per process, when the first bridge starts (not at import)."""
    global _previous_excepthook
    if _previous_excepthook is None:
        _previous_excepthook = threading.excepthook
        threading.excepthook = _quiet_vanished_client


_BINARY_PROTOCOL, _JSON_PROTOCOL = "can.binary+json.v1", "can.json.v1"


class _Handler(ClientRequestHandler):
    """python-can-remote's request handler; with an attached bus, the direct path
    (hil/canopen/bridge_direct.py) serves the websocket instead of a virtual bus of its own."""

    server: _TrackedRemoteServer

    def start_websocket(self) -> None:
        fanout = self.server.fanout
        if fanout is None or fanout.bus is None:
            super().start_websocket()
            return
        offered = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol",
                                                        _JSON_PROTOCOL).split(",")]
        protocol = _BINARY_PROTOCOL if _BINARY_PROTOCOL in offered else _JSON_PROTOCOL
        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
        self.send_header("Sec-WebSocket-Protocol", protocol)
        self.end_headers()
        client = DirectClient(self.request, protocol == _BINARY_PROTOCOL, fanout,
                              str(self.client_address[1]))
        fanout.add(client)
        try:
            client.serve()
        finally:
            fanout.remove(client)
            client.close(1000)
            if client.writer is not None:
                client.writer.join(5.0)
        self.close_connection = True


class _TrackedRemoteServer(RemoteServer):
    """RemoteServer that remembers its connections and threads so it can end them."""

    def __init__(self, host: str, port: int, **config: Any) -> None:
        self._track_lock = threading.Lock()
        self._connections: set[socket.socket] = set()
        self._client_threads: set[threading.Thread] = set()
        self.fanout: DirectFanout | None = None
        super().__init__(host, port, **config)
        self.RequestHandlerClass = _Handler

    def process_request(self, request: Any, client_address: Any) -> None:
        thread = threading.Thread(
            target=self._serve_client,
            args=(request, client_address),
            name=f"hil-bridge-client-{client_address[1]}",
            daemon=True,
        )
        with self._track_lock:
            self._connections.add(request)
            self._client_threads.add(thread)
        thread.start()

    def _serve_client(self, request: Any, client_address: Any) -> None:
        try:
            self.process_request_thread(request, client_address)
        finally:
            with self._track_lock:
                self._connections.discard(request)
                self._client_threads.discard(threading.current_thread())

    def handle_error(self, request: Any, client_address: Any) -> None:
        # A client that vanishes mid-stream is normal on a bench; not worth a traceback.
        log.debug("bridge client %s ended with an error", client_address, exc_info=True)

    def tracked(self) -> tuple[list[socket.socket], list[threading.Thread]]:
        with self._track_lock:
            return list(self._connections), list(self._client_threads)


class _TrackedRemoteServer6(_TrackedRemoteServer):
    address_family = socket.AF_INET6


class LoopbackBridge:
    """Serve a fresh python-can virtual channel to other processes over a websocket.

    Use as a context manager, or call `start()` / `stop()`. `url` is the channel for
    clients (`interface="remote"`); `channel` is the virtual channel for this process.
    """

    def __init__(
        self,
        channel: str | None = None,
        *,
        host: str = DEFAULT_HOST,
        port: int = 0,
        allow_non_loopback: bool = False,
        bus_kwargs: dict[str, Any] | None = None,
        join_timeout_s: float = 5.0,
    ) -> None:
        if not allow_non_loopback and not is_loopback_host(host):
            raise ValueError(
                f"bridge host {host!r} is not a loopback address: the bridge would be "
                "reachable from other machines; pass allow_non_loopback=True "
                "(hil bridge --allow-non-loopback) if that is really wanted"
            )
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        self.host = host
        self.requested_port = port
        self.channel = channel or unique_virtual_channel("bridge")
        self.bus_kwargs = dict(bus_kwargs or {})
        self.join_timeout_s = join_timeout_s
        self._server: _TrackedRemoteServer | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> LoopbackBridge:
        """Bind the port and serve in a daemon thread; returns self."""
        _install_quiet_hook()
        with self._lock:
            if self._server is not None:
                return self
            host = self.host.strip("[]")
            cls = _TrackedRemoteServer6 if ":" in host else _TrackedRemoteServer
            server = cls(host, self.requested_port, interface="virtual",
                         channel=self.channel, **self.bus_kwargs)
            thread = threading.Thread(
                target=server.serve_forever,
                kwargs={"poll_interval": _POLL_INTERVAL_S},
                name=f"hil-bridge-{server.server_address[1]}",
                daemon=True,
            )
            thread.start()
            self._server, self._thread = server, thread
            log.info("bridge serving virtual channel %r at %s", self.channel, self.url)
            return self

    def stop(self) -> None:
        """Stop accepting, drop every client, close the port and join every thread."""
        with self._lock:
            server, thread = self._server, self._thread
            self._server = self._thread = None
        if server is None:
            return
        server.shutdown()  # returns once the accept loop has left serve_forever
        if thread is not None:
            thread.join(self.join_timeout_s)
        server.server_close()  # the listening socket
        forwarders = [p._send_thread for p in list(server.clients)]
        for protocol in list(server.clients):
            _close_client(protocol)
        direct = server.fanout.clients if server.fanout is not None else ()
        for client in direct:
            client.close(1001, "bridge stopped")
        forwarders += [c.writer for c in direct if c.writer is not None]
        connections, threads = server.tracked()
        for conn in connections:
            # Wakes a handler blocked in recv (also one still in its handshake).
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        for t in [*threads, *forwarders]:
            if t.ident is not None:
                t.join(self.join_timeout_s)
        leftover = [t.name for t in [*threads, *forwarders] if t.is_alive()]
        if leftover:
            log.warning("bridge threads still alive after %.1f s: %s",
                        self.join_timeout_s, leftover)

    def __enter__(self) -> LoopbackBridge:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # -- what clients need -------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when 0 was asked for)."""
        return int(self._require().server_address[1])

    @property
    def url(self) -> str:
        """The channel URL for `interface="remote"` clients."""
        host = self._require().server_address[0]
        if ":" in host:
            host = f"[{host}]"
        return f"ws://{host}:{self.port}/"

    @property
    def client_count(self) -> int:
        """Clients that completed the websocket handshake and hold a bus."""
        server = self._require()
        direct = server.fanout.clients if server.fanout is not None else ()
        return len(server.clients) + sum(1 for c in direct if c.requested)

    def bus_config(self) -> BusConfig:
        """The bus for other processes (or threads) reaching it through the websocket."""
        return BusConfig(interface="remote", channel=self.url)

    def local_config(self) -> BusConfig:
        """The same bus for this process: the virtual channel itself, no websocket."""
        return BusConfig(interface="virtual", channel=self.channel, kwargs=self.bus_kwargs)

    def open_local_bus(self, **extra: Any) -> can.BusABC:
        return open_bus(self.local_config(), **extra)

    def open_attached_bus(self) -> AttachedBus:
        """The channel for the one in-process owner (the bench's hub) that should talk to
        the clients without threads in between (bridge_direct.py). Clients connecting from
        now on use that path; the virtual channel stays served for everyone else."""
        server = self._require()
        if server.fanout is not None and server.fanout.bus is not None:
            raise RuntimeError(f"{self!r} already has an attached bus")
        if server.fanout is None:
            server.fanout = DirectFanout(f"virtual channel {self.channel!r} via {self.url}")
        return AttachedBus(self.channel, server.fanout, **self.bus_kwargs)

    def open_remote_bus(self, **extra: Any) -> can.BusABC:
        return open_bus(self.bus_config(), **extra)

    def _require(self) -> _TrackedRemoteServer:
        server = self._server
        if server is None:
            raise RuntimeError("bridge is not running (call start() or use `with`)")
        return server

    def __repr__(self) -> str:
        where = self.url if self._server is not None else "stopped"
        return f"LoopbackBridge(channel={self.channel!r}, {where})"


def _close_client(protocol: Any) -> None:
    """End one python-can-remote client session politely, then wake its forwarder."""
    protocol.running = False
    with contextlib.suppress(OSError):
        # Sends a websocket close and half-closes; marks the socket closed so the
        # forwarder thread's sends become no-ops instead of errors.
        protocol._ws.close(1001, "bridge stopped")
    # The forwarder polls its virtual bus with a 0.5 s timeout; an item in its queue
    # wakes it now. It is never sent (the websocket is closed).
    bus_queue = getattr(getattr(protocol, "bus", None), "queue", None)
    if isinstance(bus_queue, queue.Queue):
        with contextlib.suppress(queue.Full):
            bus_queue.put_nowait(can.Message(arbitration_id=0, data=b""))
