"""`teletherm serve`: run the control loop and the web server (console, subject page, API).

    teletherm serve                                   simulator, ./data, http://127.0.0.1:8000
    teletherm serve --master-port /dev/ttyUSB0 --slave-port /dev/ttyUSB1
    teletherm serve --master-port /dev/pts/5          one two-channel board (or the emulator)
    teletherm serve --master-port /dev/ttyACM0        a display-only board: the slave is the
                                                      simulator's finger on virtual objects (hybrid)
    teletherm serve --role slave --port 8001          the robot finger's station (docs/remote.md)
    teletherm serve --role master --slave http://slave:8001   the display's station

Every flag has a `TELETHERM_*` variable (server/settings.py); a flag wins over the variable.
Prints the console's login URL (with the experimenter token) once the server is up. Ctrl-C
stops the server: the loop puts both sides in the safe state before the boards are closed.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import sys
from collections.abc import Iterator
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "serve",
        help="run the control loop and the web server (console, subject page, API)",
        description="run the control loop and the web server (console, subject page, API).",
    )
    parser.add_argument("--master-port", metavar="PORT", help="serial port or pyserial URL")
    parser.add_argument("--slave-port", metavar="PORT", help="serial port or pyserial URL")
    parser.add_argument("--rate", type=float, metavar="HZ", help="loop rate, 100-2000 Hz")
    parser.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    parser.add_argument("--db", metavar="URL", help="SQLAlchemy URL (default SQLite in data dir)")
    parser.add_argument("--data-dir", metavar="DIR", help="data directory (default ./data)")
    parser.add_argument(
        "--role",
        choices=("one-host", "master", "slave"),
        help="one-host (default: both sides here), or one station of two (docs/remote.md); "
        "a station needs TELETHERM_LINK_TOKEN, the same on both",
    )
    parser.add_argument("--slave", metavar="URL", help="the slave station's URL (role master)")
    parser.add_argument(
        "--link-watchdog",
        type=float,
        metavar="S",
        help="no message from the peer this long: link lost, both drives off (default 0.3)",
    )
    parser.add_argument(
        "--passivity-guard",
        choices=("on", "off"),
        help="a station's exergy passivity guard at start-up (default off; docs/remote.md)",
    )
    parser.add_argument("--ssl-certfile", metavar="PEM", help="serve over TLS (https, wss)")
    parser.add_argument("--ssl-keyfile", metavar="PEM", help="the TLS certificate's key")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.commands.errors import UsageError

    try:
        from server.settings import Settings

        settings = Settings().with_overrides(
            master_port=args.master_port,
            slave_port=args.slave_port,
            rate=args.rate,
            host=args.host,
            port=args.port,
            db=args.db,
            data_dir=args.data_dir,
            role=args.role,
            slave_url=args.slave,
            link_watchdog_s=args.link_watchdog,
            passivity_guard=None if args.passivity_guard is None else args.passivity_guard == "on",
            ssl_certfile=args.ssl_certfile,
            ssl_keyfile=args.ssl_keyfile,
        )
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors()
        )
        raise UsageError(problems) from exc
    check_writable(settings.database_url())
    return serve(settings)


def check_writable(url: str) -> None:
    """A read-only SQLite database (file or directory: WAL needs both) is a one-line usage error
    before anything starts, not a traceback from inside the lifespan (issue 8)."""
    import os
    from pathlib import Path

    from server.commands.errors import UsageError

    if not url.startswith("sqlite:///"):
        return
    path = Path(url.removeprefix("sqlite:///"))
    directory = path.parent
    while not directory.exists() and directory != directory.parent:
        directory = directory.parent
    for target in (path, directory):
        if target.exists() and not os.access(target, os.W_OK):
            raise UsageError(
                f"the database {path} is read-only (no write access to {target}); "
                "teletherm needs writable storage to record (check the mount and --data-dir)"
            )


#: Kernel send buffer of every accepted connection (inherited from the listening socket).
#: Setting it turns off Linux's send-buffer autotuning, which otherwise lets a websocket client
#: that stopped reading park up to 4 MiB (tcp_wmem max) in the kernel before any backpressure
#: reaches the per-client queue (server.runtime.fanout). 256 KiB (the kernel doubles it) keeps
#: loopback and LAN throughput far above the telemetry's ~0.4 MB/s per full-rate JSON client.
SEND_BUFFER_BYTES = 256 * 1024


def listening_socket(host: str, port: int) -> socket.socket:
    """The server's listening socket, with the options its accepted connections inherit.

    The bounded send buffer (`SEND_BUFFER_BYTES`), and TCP_NODELAY: `create_server()` makes a
    socket of proto 0, and asyncio only switches Nagle's algorithm off on sockets of proto
    IPPROTO_TCP (`base_events._set_nodelay`), so without this every telemetry frame smaller
    than a segment waited for the client's delayed ACK (+21-29 ms at p90-p99, issue 14). Linux
    copies both options from the listening socket to each accepted one (tests/server/
    test_serve_socket.py checks the server's side of a real connection).
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.create_server((host, port), family=family, backlog=2048)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


#: Addresses that only this machine can reach.
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})


def warn_if_exposed(host: str) -> None:
    """Warn (stderr) when listening beyond loopback: the server speaks plain HTTP, so the token,
    the login cookie and the subjects' answers would cross the network unencrypted (issue 8)."""
    if host in LOOPBACK_HOSTS or host.startswith("127."):
        return
    print(
        f"teletherm serve: WARNING: listening on {host or 'all addresses'} without TLS: the "
        "experimenter token and the data travel unencrypted; put a TLS reverse proxy in front "
        "or bind 127.0.0.1 (docs/deployment.md)",
        file=sys.stderr,
        flush=True,
    )


def _server_class() -> type:
    import uvicorn

    class CleanExitServer(uvicorn.Server):
        """uvicorn re-raises the SIGINT/SIGTERM it caught once it has shut down (so the
        process dies of the signal: exit 130 or -15). Our lifespan has by then put both sides
        in the safe state and closed everything: a signal-initiated stop is a clean stop, exit 0.
        """

        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:
            with super().capture_signals():
                try:
                    yield
                finally:
                    captured = getattr(self, "_captured_signals", None)
                    if isinstance(captured, list):
                        captured.clear()

    return CleanExitServer


def serve(settings: Any) -> int:
    import uvicorn

    from server.api.auth import login_url
    from server.app import create_app

    tls = settings.ssl_certfile is not None
    if not tls:
        warn_if_exposed(settings.host)
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        ws="websockets-sansio",
        ws_per_message_deflate=False,  # REFERENCES.md section 7: deflate cut JSON throughput 4x
        lifespan="on",
        log_level="info",
        access_log=False,
        ssl_certfile=str(settings.ssl_certfile) if tls else None,
        ssl_keyfile=str(settings.ssl_keyfile) if tls else None,
    )
    server = _server_class()(config)
    url = login_url(settings.host, settings.port, app.state.token)
    if tls:
        url = "https://" + url.removeprefix("http://")
    mode = "simulator" if settings.simulated else "boards"
    if settings.role != "one-host":
        mode += f", {settings.role} station"

    original_startup = server.startup

    async def startup(sockets: Any = None) -> None:
        await original_startup(sockets)
        if server.started:
            print(f"teletherm: console ({mode}, {settings.rate:g} Hz): {url}", flush=True)
            if settings.role == "slave":  # the page for whoever stands by the robot finger
                print(f"teletherm: station page: {url}&next=/station", flush=True)

    server.startup = startup  # type: ignore[method-assign]
    try:
        sock = listening_socket(settings.host, settings.port)
    except OSError as exc:
        from server.commands.errors import UsageError

        raise UsageError(f"cannot listen on {settings.host}:{settings.port}: {exc}") from exc
    with sock:
        server.run(sockets=[sock])
    return 0 if server.started else 1
