"""`/ws/telemetry`: the loop's samples and events, live, to the console (docs/api.md).

    ws://host:port/ws/telemetry?token=...&rate=100&format=json&history=60

Authentication: `?token=` or the login cookie (else closed with 1008 before any data).
Query: `rate` (Hz, default the loop rate; decimated by tick index), `format` `json` (default)
or `binary` (server.runtime.fanout has the layout), `history` seconds of the ring to send first
(default 60, max what the ring holds).

Frames, in order: one `{"type": "hello", ...}` (columns, rates, the loop's t0 on the monotonic
clock), the history as `samples` frames of at most one second each, then live `samples` frames
every 20 ms, `{"type": "event", ...}` frames as things happen, and `{"type": "dropped",
"frames": n, ...}` when this client's queue overflowed because it read too slowly.

The client's queue is bounded (drop-oldest); a client that stops reading only loses its own
frames. The sender and a receiver (which notices the close) run as two tasks.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Coroutine
from typing import Any

import orjson
from fastapi import APIRouter, WebSocket, WebSocketDisconnect, status

from server.api import auth
from server.runtime.fanout import FORMATS, encode_samples

router = APIRouter()

HISTORY_CHUNK_S = 1.0


@router.websocket("/ws/telemetry")
async def telemetry(websocket: WebSocket) -> None:
    if not auth.is_experimenter(websocket):
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="token required")
        return
    runtime = websocket.app.state.runtime
    if runtime is None or runtime.broadcaster is None:
        await websocket.close(code=status.WS_1011_INTERNAL_ERROR, reason="loop not running")
        return
    bc = runtime.broadcaster
    params = websocket.query_params
    try:
        rate = float(params["rate"]) if "rate" in params else None
        step = bc.step_for(rate)
        fmt = params.get("format", "json")
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}")
        history_s = float(params.get("history", runtime.history_s))
        if not 0 <= history_s <= runtime.history_s:
            raise ValueError(f"history must be 0..{runtime.history_s:g} s")
    except ValueError as exc:
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason=str(exc)[:120])
        return
    await websocket.accept()
    sub, history = bc.subscribe(step, fmt, history_s)
    try:
        await websocket.send_text(
            orjson.dumps(
                {
                    "type": "hello",
                    "columns": list(runtime.columns),
                    "loop_rate_hz": runtime.spec.rate_hz,
                    "rate_hz": runtime.spec.rate_hz / step,
                    "decimation": step,
                    "format": fmt,
                    "batch_s": bc.period_s,
                    "t0_monotonic_s": runtime.t0_monotonic_s,
                    "history_samples": int(history.shape[0]),
                    "mode": runtime.hello.get("mode"),
                }
            ).decode()
        )
        per_chunk = max(1, int(HISTORY_CHUNK_S * runtime.spec.rate_hz / step))
        for start in range(0, history.shape[0], per_chunk):
            frame = encode_samples(history[start : start + per_chunk], runtime.columns, fmt)
            if fmt == "binary":
                await websocket.send_bytes(frame)
            else:
                await websocket.send_text(frame.decode())
        receiver = asyncio.create_task(_drain(websocket))
        try:
            while not receiver.done():
                item = await _next_or_closed(sub.next(), receiver)
                if item is None:
                    break
                kind, payload = item
                if kind == "bytes":
                    await websocket.send_bytes(payload)
                else:
                    await websocket.send_text(payload.decode())
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await receiver
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        bc.unsubscribe(sub)


async def _drain(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends, so a close is noticed promptly."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            message = await websocket.receive()
            if message.get("type") == "websocket.disconnect":
                return


async def _next_or_closed(
    nxt: Coroutine[Any, Any, tuple[str, bytes] | None], receiver: asyncio.Task[None]
) -> tuple[str, bytes] | None:
    task = asyncio.ensure_future(nxt)
    done, _ = await asyncio.wait({task, receiver}, return_when=asyncio.FIRST_COMPLETED)
    if task in done:
        return task.result()
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return None
