"""A websocket client that can stop reading, for stuck-client tests (RFC 6455, minimal).

Library clients read the socket in the background; a truly stuck client is a TCP socket that
completed the handshake and then never calls recv(). `StuckClient` is exactly that, with a
tiny receive buffer (so the kernel does not hide the problem behind megabytes of buffer), and
`read_frames()` to start reading later and look at what the server queued for it.
"""

from __future__ import annotations

import base64
import contextlib
import os
import socket
import struct
import time


class StuckClient:
    def __init__(self, port: int, path: str, rcvbuf: int = 4096, timeout_s: float = 20.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(timeout_s)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status:
            raise ConnectionError(f"handshake refused: {status!r}")
        self._buf = b""

    def _need(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def read_frame(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next frame from the server (server frames are unmasked)."""
        b0, b1 = self._need(2)
        length = b1 & 0x7F
        if length == 126:
            (length,) = struct.unpack("!H", self._need(2))
        elif length == 127:
            (length,) = struct.unpack("!Q", self._need(8))
        return b0 & 0x0F, self._need(length)

    def read_frames(self, max_frames: int = 100_000, timeout_s: float = 20.0) -> list[bytes]:
        """Text/binary payloads until `max_frames` or the timeout."""
        out: list[bytes] = []
        deadline = time.monotonic() + timeout_s
        while len(out) < max_frames and time.monotonic() < deadline:
            try:
                opcode, payload = self.read_frame()
            except (TimeoutError, ConnectionError):
                break
            if opcode in (1, 2):
                out.append(payload)
            elif opcode == 8:
                break
        return out

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


def rss_bytes(pid: int) -> int:
    """Resident set size of a process, bytes (from /proc; 0 when gone)."""
    try:
        text = open(f"/proc/{pid}/status").read()  # noqa: SIM115 - /proc, read at once
    except OSError:
        return 0
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0
