"""Messages between the control process and the server process (one Unix SOCK_SEQPACKET pair).

A seqpacket socket keeps message boundaries, is reliable and in order, and reports EOF when
the peer dies — the control process uses that EOF to go safe when the server is killed.
Every message is one packet whose first byte says what it is:

- `S` + u32 row count + rows of float64 little-endian, row-major (`columns` from the hello).
  A sample batch: struct-packed, no per-sample object in either process (REFERENCES.md
  section 7: `struct.pack` 0.4 us per sample against `json.dumps` 5 us).
- `J` + one orjson object `{"kind": ..., "body": {...}}`:
  control -> server: `hello` (columns, rate, t0, mode, board info), `stats` (loop timing, links,
  safety), `event` (contact, mode change, safety trip), `reply` (to a command, by `id`),
  `bye` (loop ended; drive is off).
  server -> control: `command` (`id`, `op`, `args`).

orjson writes NaN and infinities as null, so every JSON message is valid JSON.
"""

from __future__ import annotations

import socket
import struct
from typing import Any

import numpy as np
import orjson

SAMPLES = b"S"
JSON = b"J"
_COUNT = struct.Struct("<I")
#: Socket buffer size each way. The control process never blocks on send: when the server does
#: not drain the socket, batches are dropped (counted), so this bounds how long the server may
#: be starved of CPU before samples are lost. Measured here: with a 2 MiB buffer 911 packets of
#: 5 samples fit (4.5 s at 1 kHz; each packet costs ~2.3 KB of kernel accounting); 8 MiB (set
#: with SO_SNDBUFFORCE, which needs CAP_NET_ADMIN, else capped at net.core.wmem_max) ~36 s.
SOCKET_BUFFER_BYTES = 8 << 20
_SO_SNDBUFFORCE = getattr(socket, "SO_SNDBUFFORCE", 32)


def socketpair() -> tuple[socket.socket, socket.socket]:
    """A connected (server end, control end) pair with large buffers."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        try:
            s.setsockopt(socket.SOL_SOCKET, _SO_SNDBUFFORCE, SOCKET_BUFFER_BYTES)
        except OSError:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
    return a, b


def encode_json(kind: str, body: dict[str, Any]) -> bytes:
    """A `J` message: {"kind": kind, "body": body} (body keys are free, even "kind")."""
    return JSON + orjson.dumps({"kind": kind, "body": body}, option=orjson.OPT_SERIALIZE_NUMPY)


def decode(packet: bytes, ncols: int) -> tuple[str, Any]:
    """("samples", ndarray rows x ncols) or (kind, dict). Raises ValueError on a bad packet."""
    tag = packet[:1]
    if tag == SAMPLES:
        (n,) = _COUNT.unpack_from(packet, 1)
        body = memoryview(packet)[1 + _COUNT.size :]
        if len(body) != n * ncols * 8:
            raise ValueError(f"sample batch of {n} rows has {len(body)} bytes for {ncols} columns")
        return "samples", np.frombuffer(body, dtype="<f8").reshape(n, ncols)
    if tag == JSON:
        msg = orjson.loads(packet[1:])
        if not isinstance(msg, dict) or "kind" not in msg or not isinstance(msg.get("body"), dict):
            raise ValueError("JSON message without a kind or a body")
        return str(msg["kind"]), msg["body"]
    raise ValueError(f"unknown message tag {tag!r}")


class BatchPacker:
    """Packs sample rows into one preallocated `S` packet without allocating per row."""

    def __init__(self, ncols: int, capacity: int) -> None:
        self.ncols = ncols
        self.capacity = capacity
        self._row = struct.Struct(f"<{ncols}d")
        self._buf = bytearray(1 + _COUNT.size + capacity * self._row.size)
        self._buf[0:1] = SAMPLES
        self.n = 0

    def add(self, row: list[float]) -> bool:
        """Append a row; True when the batch is full."""
        self._row.pack_into(self._buf, 1 + _COUNT.size + self.n * self._row.size, *row)
        self.n += 1
        return self.n >= self.capacity

    def take(self) -> memoryview:
        """The packet for the rows so far (valid until the next `add`); resets the batch."""
        _COUNT.pack_into(self._buf, 1, self.n)
        view = memoryview(self._buf)[: 1 + _COUNT.size + self.n * self._row.size]
        self.n = 0
        return view
