"""`serve`'s listening socket: what its accepted connections get (issue 14 item 14).

A real uvicorn server (the same `uvicorn.Server.run(sockets=[...])` path as `teletherm serve`)
on `listening_socket()`, a real client connection over loopback, and the option read on the
server's side of that connection (`getsockopt` on the socket uvicorn's protocol holds).
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import uvicorn

from server.commands.serve import SEND_BUFFER_BYTES, listening_socket


async def _app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": b"ok"})


def _server_side_sockets(server: uvicorn.Server) -> list[socket.socket]:
    out = []
    for protocol in list(server.server_state.connections):
        transport = getattr(protocol, "transport", None)
        sock = transport.get_extra_info("socket") if transport is not None else None
        if sock is not None:
            out.append(sock)
    return out


def test_accepted_connections_have_nodelay_and_the_bounded_send_buffer() -> None:
    sock = listening_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    config = uvicorn.Config(_app, lifespan="off", log_level="warning", access_log=False)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    client = None
    try:
        deadline = time.monotonic() + 30
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.started
        client = socket.create_connection(("127.0.0.1", port), timeout=10)
        client.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # keep-alive: stays open
        assert client.recv(4096).startswith(b"HTTP/1.1 200")
        accepted: list[socket.socket] = []
        while not accepted and time.monotonic() < deadline:
            accepted = _server_side_sockets(server)
            time.sleep(0.01)
        assert len(accepted) == 1, accepted
        (peer,) = accepted
        assert peer.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        # Linux doubles the value it was given
        assert peer.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) <= 2 * SEND_BUFFER_BYTES
    finally:
        if client is not None:
            client.close()
        server.should_exit = True
        thread.join(10)
        sock.close()
