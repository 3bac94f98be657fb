"""Telemetry fan-out: batch the ring's new samples, encode once per format, queue per client.

Every `period_s` (20 ms) the broadcaster takes the rows that arrived since its last flush,
decimates them for each requested rate, encodes each (decimation, format) once and offers the
frame to every client that asked for it. Each client has its own bounded queue that drops the
*oldest* frame when full and counts what it dropped (peers' lesson: foxglove-bridge#126, slow
clients grew server memory until OOM); the websocket sender tells the client before its next
frame. Nothing here can slow the loop: the loop is another process and this code only reads
the ring.

Decimation keeps the samples whose tick index is a multiple of the step, so two clients at
the same rate see the same samples, and a client's samples are evenly spaced in ticks.

Frames:
- JSON text: `{"type": "samples", "data": {column: [values...]}}` (NaN as null);
- binary (`format=binary`): b"TTS1", u32 rows, u32 columns, then float64 little-endian,
  column-major (all of column 0, then column 1...), columns in the order of the hello frame.
Events: `{"type": "event", "event": name, ...}` text frames in a separate small queue, sent
before samples.
"""

from __future__ import annotations

import asyncio
import struct
from collections import deque
from typing import Any

import numpy as np
import orjson

from server.runtime.ring import SampleRing

BINARY_MAGIC = b"TTS1"
_HEADER = struct.Struct("<4sII")
FORMATS = ("json", "binary")


def encode_samples(rows: np.ndarray, columns: tuple[str, ...], fmt: str) -> bytes:
    """One samples frame for `rows` (n x len(columns))."""
    cols = np.ascontiguousarray(rows.T, dtype="<f8")
    if fmt == "binary":
        return _HEADER.pack(BINARY_MAGIC, rows.shape[0], len(columns)) + cols.tobytes()
    return orjson.dumps(
        {"type": "samples", "data": dict(zip(columns, cols, strict=True))},
        option=orjson.OPT_SERIALIZE_NUMPY,
    )


def decode_binary(frame: bytes) -> tuple[int, int, np.ndarray]:
    """(rows, columns, array columns x rows) of a binary samples frame (for clients and tests)."""
    magic, n, ncols = _HEADER.unpack_from(frame)
    if magic != BINARY_MAGIC:
        raise ValueError("not a teletherm binary samples frame")
    data = np.frombuffer(frame, dtype="<f8", offset=_HEADER.size)
    return n, ncols, data.reshape(ncols, n)


class Subscriber:
    """One client's bounded queue of encoded frames (drop-oldest) and its events."""

    def __init__(self, step: int, fmt: str, max_frames: int, max_events: int = 256) -> None:
        self.step = step
        self.fmt = fmt
        self.frames: deque[tuple[bytes, int]] = deque()
        self.max_frames = max_frames
        self.events: deque[bytes] = deque(maxlen=max_events)
        self.dropped_frames = 0
        self.dropped_samples = 0
        self.reported_frames = 0
        self.sent_frames = 0
        self._wake = asyncio.Event()
        self.closed = False

    def offer(self, frame: bytes, n_samples: int) -> None:
        if len(self.frames) >= self.max_frames:
            _, lost = self.frames.popleft()
            self.dropped_frames += 1
            self.dropped_samples += lost
        self.frames.append((frame, n_samples))
        self._wake.set()

    def offer_event(self, frame: bytes) -> None:
        self.events.append(frame)
        self._wake.set()

    def close(self) -> None:
        self.closed = True
        self._wake.set()

    async def next(self) -> tuple[str, bytes] | None:
        """("text"|"bytes", payload), or None once closed. Events first, then a drop notice."""
        while True:
            if self.closed:
                return None
            if self.events:
                return "text", self.events.popleft()
            if self.dropped_frames > self.reported_frames:
                notice = orjson.dumps(
                    {
                        "type": "dropped",
                        "frames": self.dropped_frames - self.reported_frames,
                        "total_frames": self.dropped_frames,
                        "total_samples": self.dropped_samples,
                    }
                )
                self.reported_frames = self.dropped_frames
                return "text", notice
            if self.frames:
                frame, _ = self.frames.popleft()
                self.sent_frames += 1
                return ("bytes" if self.fmt == "binary" else "text"), frame
            self._wake.clear()
            await self._wake.wait()


class Broadcaster:
    """Flushes the ring to subscribers every `period_s`; one encode per (step, format)."""

    def __init__(
        self,
        ring: SampleRing,
        columns: tuple[str, ...],
        rate_hz: float,
        period_s: float = 0.02,
        max_frames: int = 100,
    ) -> None:
        self.ring = ring
        self.columns = columns
        self.rate_hz = rate_hz
        self.period_s = period_s
        self.max_frames = max_frames
        self.subscribers: set[Subscriber] = set()
        self.cursor = ring.total
        self._tick_col = columns.index("tick")
        self.flushes = 0

    def step_for(self, rate_hz: float | None) -> int:
        """Decimation step for a requested rate (full rate when None). Raises ValueError."""
        if rate_hz is None:
            return 1
        if not (0 < rate_hz <= self.rate_hz):
            raise ValueError(f"rate must be in (0, {self.rate_hz:g}] Hz, got {rate_hz:g}")
        return max(1, round(self.rate_hz / rate_hz))

    def subscribe(
        self, step: int = 1, fmt: str = "json", history_s: float = 60.0
    ) -> tuple[Subscriber, np.ndarray]:
        """Register a client; returns it and the history rows (already decimated) up to now.

        History and live frames neither overlap nor leave a gap: both are cut at `cursor`.
        """
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
        sub = Subscriber(step, fmt, self.max_frames)
        n_hist = int(max(0.0, history_s) * self.rate_hz)
        rows, _ = self.ring.since(self.cursor - n_hist, self.cursor)
        self.subscribers.add(sub)
        return sub, self.decimate(rows, step)

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)
        sub.close()

    def decimate(self, rows: np.ndarray, step: int) -> np.ndarray:
        if step == 1 or rows.shape[0] == 0:
            return rows
        return rows[rows[:, self._tick_col] % step == 0]

    def flush(self) -> int:
        """Send the new rows to every subscriber; returns how many rows were new."""
        rows, _ = self.ring.since(self.cursor)
        self.cursor = self.ring.total
        self.flushes += 1
        if rows.shape[0] == 0 or not self.subscribers:
            return rows.shape[0]
        encoded: dict[tuple[int, str], tuple[bytes, int] | None] = {}
        for sub in tuple(self.subscribers):
            key = (sub.step, sub.fmt)
            if key not in encoded:
                part = self.decimate(rows, sub.step)
                encoded[key] = (
                    (encode_samples(part, self.columns, sub.fmt), part.shape[0])
                    if part.shape[0]
                    else None
                )
            item = encoded[key]
            if item is not None:
                sub.offer(*item)
        return rows.shape[0]

    def event(self, message: dict[str, Any]) -> None:
        frame = orjson.dumps({"type": "event", **message})
        for sub in tuple(self.subscribers):
            sub.offer_event(frame)

    async def run(self) -> None:
        """Flush forever on a fixed period (cancel to stop)."""
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += self.period_s
            delay = next_t - loop.time()
            if delay < -self.period_s:  # fell far behind: do not burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))
            self.flush()

    def close(self) -> None:
        for sub in tuple(self.subscribers):
            self.unsubscribe(sub)
