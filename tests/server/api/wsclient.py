"""A small telemetry client for the tests: real websockets, frames parsed as the console would."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import numpy as np
from websockets.asyncio.client import connect

from server.runtime.fanout import decode_binary
from tests.support.server import TOKEN


class Telemetry:
    def __init__(self) -> None:
        self.hello: dict[str, Any] = {}
        self.frames: list[dict[str, list[float]]] = []
        self.events: list[dict[str, Any]] = []
        self.dropped: list[dict[str, Any]] = []

    def column(self, name: str) -> np.ndarray:
        parts = [np.asarray(f[name], dtype=float) for f in self.frames if f.get(name)]
        return np.concatenate(parts) if parts else np.empty(0)

    def add(self, message: str | bytes) -> None:
        if isinstance(message, bytes):
            _n, _ncols, cols = decode_binary(message)
            self.frames.append(dict(zip(self.hello["columns"], cols.tolist(), strict=True)))
            return
        msg = json.loads(message)
        if msg["type"] == "hello":
            self.hello = msg
        elif msg["type"] == "samples":
            self.frames.append(
                {k: [np.nan if v is None else v for v in vals] for k, vals in msg["data"].items()}
            )
        elif msg["type"] == "event":
            self.events.append(msg)
        elif msg["type"] == "dropped":
            self.dropped.append(msg)


def url(base: str, token: str | None = TOKEN, **query: Any) -> str:
    q = dict(query)
    if token is not None:
        q["token"] = token
    tail = "&".join(f"{k}={v}" for k, v in q.items())
    return f"{base}/ws/telemetry" + (f"?{tail}" if tail else "")


async def collect(ws_url: str, seconds: float, stop: Any = None, **kw: Any) -> Telemetry:
    """Read for `seconds` (or until `stop(telemetry)` is true)."""
    tel = Telemetry()
    async with connect(ws_url, max_size=None, compression=None, **kw) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                message = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            tel.add(message)
            if stop is not None and stop(tel):
                break
    return tel
