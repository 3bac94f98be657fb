"""`/ws/link`: the slave station's end of the master-slave link (docs/remote.md "Link").

    ws(s)://slave:port/ws/link        header  Authorization: Bearer <station link token>

Only a slave station (`teletherm serve --role slave`) has it. The handshake is refused (HTTP
403, nothing accepted, counted as `link.refused` in health) without the link token
(`TELETHERM_LINK_TOKEN`, compared in constant time) — so no unauthenticated peer can reach a
drive — and while another master holds the link. The session itself is server/remote/station.py.
"""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, status

from server.api.auth import bearer_token
from server.remote.station import LinkBusy
from server.remote.transport import StarlettePeer

router = APIRouter()


@router.websocket("/ws/link")
async def link(websocket: WebSocket) -> None:
    station = websocket.app.state.link
    if station is None or station.role != "slave":
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="not a slave station")
        return
    if not station.check_token(bearer_token(websocket)):
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="link token required")
        return
    if station.peer is not None:
        station.refused += 1
        await websocket.close(code=status.WS_1013_TRY_AGAIN_LATER, reason="a master is linked")
        return
    await websocket.accept()
    client = websocket.client
    name = f"{client.host}:{client.port}" if client is not None else ""
    try:
        await station.serve(StarlettePeer(websocket), name)
    except LinkBusy:
        await websocket.close(code=status.WS_1013_TRY_AGAIN_LATER, reason="a master is linked")
