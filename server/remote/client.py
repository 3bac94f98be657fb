"""The master's side of the link: dial the slave, run the session, dial again after a loss.

`websockets` client over `ws://` (loopback, a test) or `wss://` (any other network: TLS, the
system's trust store or `ssl_context`), the station token in the handshake's `Authorization:
Bearer` header (a slave refuses the handshake, HTTP 403, without it). No compression (a
50-byte JSON message gains nothing, and deflate costs latency), no library keepalive (the
session's own pings are the keepalive and the watchdog). After a loss it dials again with a
backoff (0.5 s doubling to 4 s); a new session carries signals at once, but the drives stay off
until the experimenter's reset (server/remote/station.py).
"""

from __future__ import annotations

import asyncio
import logging
import ssl
from typing import Any

from server.remote.messages import MAX_BYTES
from server.remote.station import LinkStation
from server.remote.transport import WebsocketsPeer

log = logging.getLogger("teletherm.link")

#: The slave's link endpoint, under its base URL (server/api/link.py).
LINK_PATH = "/ws/link"


def link_url(slave: str) -> str:
    """`http(s)://host:port` or `ws(s)://host:port[/ws/link]` -> the link's websocket URL."""
    url = slave.rstrip("/")
    if url.startswith("http://"):
        url = "ws://" + url.removeprefix("http://")
    elif url.startswith("https://"):
        url = "wss://" + url.removeprefix("https://")
    if not url.endswith(LINK_PATH):
        url += LINK_PATH
    return url


async def dial_forever(
    station: LinkStation,
    slave: str,
    token: str,
    *,
    open_timeout_s: float = 5.0,
    backoff_s: tuple[float, float] = (0.5, 4.0),
    ssl_context: ssl.SSLContext | None = None,
) -> None:
    """Keep a session with the slave at `slave` until cancelled."""
    from websockets.asyncio.client import connect

    url = link_url(slave)
    delay = backoff_s[0]
    kwargs: dict[str, Any] = {}
    if url.startswith("wss://"):
        kwargs["ssl"] = ssl_context or ssl.create_default_context()
    while True:
        station.state = "connecting" if station.state != "lost" else "lost"
        try:
            conn = await connect(
                url,
                additional_headers={"Authorization": f"Bearer {token}"},
                open_timeout=open_timeout_s,
                close_timeout=0.5,
                ping_interval=None,
                max_size=MAX_BYTES,
                compression=None,
                **kwargs,
            )
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            station.connect_errors += 1
            station.last_connect_error = f"{type(exc).__name__}: {exc}"[:300]
            await asyncio.sleep(delay)
            delay = min(backoff_s[1], delay * 2)
            continue
        delay = backoff_s[0]
        try:
            await station.serve(WebsocketsPeer(conn), url)
        except asyncio.CancelledError:
            await WebsocketsPeer(conn).close(1001, "station stopping")
            raise
        except Exception as exc:
            log.warning("link session ended: %s", exc)
        await asyncio.sleep(delay)
