"""The two ends of a websocket, behind one small interface (`Peer`).

The slave accepts the link on its own server (Starlette's WebSocket, server/api/link.py); the
master dials it with the `websockets` client (server/remote/client.py). The session
(server/remote/station.py) only needs `send`, `recv` and `close`.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any, Protocol


class PeerClosed(Exception):
    """The peer's connection ended (closed, reset, or aborted by us)."""


class Peer(Protocol):
    async def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...

    async def close(self, code: int = 1000, reason: str = "") -> None: ...


class StarlettePeer:
    """The accepting end (a `starlette.websockets.WebSocket`, already accepted)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws

    async def send(self, data: bytes) -> None:
        try:
            await self.ws.send_bytes(data)
        except Exception as exc:
            raise PeerClosed(str(exc)) from exc

    async def recv(self) -> bytes:
        try:
            msg = await self.ws.receive()
        except Exception as exc:
            raise PeerClosed(str(exc)) from exc
        if msg.get("type") == "websocket.disconnect":
            raise PeerClosed(f"closed ({msg.get('code')})")
        data = msg.get("bytes")
        if data is None:
            text = msg.get("text") or ""
            data = text.encode()
        return bytes(data)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.ws.close(code=code, reason=reason), 1.0)


class WebsocketsPeer:
    """The dialling end (a `websockets.asyncio.client.ClientConnection`)."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn

    async def send(self, data: bytes) -> None:
        try:
            await self.conn.send(data)
        except Exception as exc:
            raise PeerClosed(str(exc)) from exc

    async def recv(self) -> bytes:
        try:
            data = await self.conn.recv()
        except Exception as exc:
            raise PeerClosed(str(exc)) from exc
        return data.encode() if isinstance(data, str) else bytes(data)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.conn.close(code, reason), 1.0)
        with contextlib.suppress(Exception):
            self.conn.transport.abort()
