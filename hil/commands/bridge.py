"""`hil bridge`: serve a fresh virtual CAN channel to other processes until Ctrl-C.

For hosts without SocketCAN: start it, then give every process the printed flags
(`-i remote -c ws://127.0.0.1:PORT/`), e.g. a controller and `hil monitor`.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType
from typing import Any

from hil.canopen.bridge import DEFAULT_HOST, LoopbackBridge
from hil.exit_codes import EXIT_BUS, EXIT_OK, EXIT_USAGE


def register(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "bridge",
        help="share a virtual CAN channel with other processes (python-can-remote)",
        description=(
            "Serve a fresh python-can virtual channel over python-can-remote's websocket "
            "bridge, on loopback and an ephemeral port unless told otherwise. Prints the "
            "channel URL and the client flags, runs until Ctrl-C."
        ),
        epilog=(
            'exit codes: 0 stopped (Ctrl-C, SIGTERM); 2 bad input; 5 the port cannot be '
            'listened on (docs/cli.md "Exit codes")'
        ),
    )
    parser.add_argument("--host", default=DEFAULT_HOST,
                        help="address to listen on (default %(default)s)")
    parser.add_argument("--port", type=int, default=0,
                        help="TCP port (default 0: an ephemeral port)")
    parser.add_argument("--allow-non-loopback", action="store_true",
                        help="allow a --host that other machines can reach")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        bridge = LoopbackBridge(host=args.host, port=args.port,
                                allow_non_loopback=args.allow_non_loopback)
    except ValueError as exc:
        print(f"hil bridge: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bridge.start()
    except OSError as exc:
        print(f"hil bridge: error: cannot listen on {args.host}:{args.port}: {exc}",
              file=sys.stderr)
        return EXIT_BUS
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = signal.signal(signal.SIGTERM, on_signal)
    try:
        # flush: a parent process reads the URL from our stdout while we keep running.
        print(f"channel: {bridge.url}", flush=True)
        print(f"client flags: -i remote -c {bridge.url}", flush=True)
        print(f"serving python-can virtual channel {bridge.channel!r}; Ctrl-C to stop",
              flush=True)
        while not stop.wait(0.2):  # short waits keep Ctrl-C responsive
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        bridge.stop()
    print("bridge stopped", flush=True)
    return EXIT_OK
