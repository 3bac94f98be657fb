"""A network between two stations, on one machine: a websocket relay that delays, jitters,
drops and reorders the link's messages (`teletherm relay`, run by the tests on loopback).

    master --ws--> relay (listen) --ws--> slave (upstream)/ws/link

Each accepted connection opens its own upstream connection *before* the handshake is
answered, with the same `Authorization` header, so a refusal by the slave (HTTP 403, bad
token) is the relay's answer too. Then every message, both ways, is dropped with probability
`loss`, or forwarded after `delay_s + U(-jitter_s, +jitter_s)` (never negative); messages are
sent in order of their due time, so jitter reorders them as a real network's queues do, and
`reorder` holds a message back by an extra `reorder_hold_s` with that probability. Message
level, not packet level: a websocket over TCP never sees a lost segment, it sees a late message;
what the relay drops is what a UDP link would lose.

To pull the link, stop the relay (`SIGSTOP`): the connections stay open and silent, as with a
cut cable, and the stations' watchdogs must notice. `SIGCONT` puts it back.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import random
from dataclasses import dataclass, field
from typing import Any


@dataclass
class RelayConfig:
    delay_s: float = 0.0  # one way, each direction
    jitter_s: float = 0.0  # uniform +- around the delay
    loss: float = 0.0  # probability a message is dropped
    reorder: float = 0.0  # probability a message is held back by reorder_hold_s more
    reorder_hold_s: float = 0.02
    seed: int = 0


@dataclass
class RelayStats:
    connections: int = 0
    refused: int = 0
    forwarded: int = 0
    dropped: int = 0
    held: int = 0
    per_direction: dict[str, int] = field(default_factory=dict)


class Relay:
    """Listen on `host:port`, relay each connection to `upstream` (a ws:// URL)."""

    def __init__(self, upstream: str, config: RelayConfig) -> None:
        self.upstream = upstream
        self.config = config
        self.stats = RelayStats()
        self._rng = random.Random(config.seed)
        self._pending: dict[int, Any] = {}
        self._order = itertools.count()

    def _due(self, now: float) -> float | None:
        c = self.config
        if c.loss > 0 and self._rng.random() < c.loss:
            return None
        d = c.delay_s + (self._rng.uniform(-c.jitter_s, c.jitter_s) if c.jitter_s else 0.0)
        if c.reorder > 0 and self._rng.random() < c.reorder:
            d += c.reorder_hold_s
            self.stats.held += 1
        return now + max(0.0, d)

    async def _pump(self, src: Any, dst: Any, name: str) -> None:
        loop = asyncio.get_running_loop()
        heap: list[tuple[float, int, Any]] = []
        wake = asyncio.Event()
        done = False

        async def sender() -> None:
            while not done or heap:
                if not heap:
                    wake.clear()
                    await wake.wait()
                    continue
                due = heap[0][0]
                wait = due - loop.time()
                if wait > 0:
                    wake.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(wake.wait(), wait)
                    continue
                _, _, msg = heapq.heappop(heap)
                await dst.send(msg)
                self.stats.forwarded += 1
                self.stats.per_direction[name] = self.stats.per_direction.get(name, 0) + 1

        task = asyncio.create_task(sender())
        try:
            async for msg in src:
                due = self._due(loop.time())
                if due is None:
                    self.stats.dropped += 1
                    continue
                heapq.heappush(heap, (due, next(self._order), msg))
                wake.set()
        finally:
            done = True
            wake.set()
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    async def _process_request(self, connection: Any, request: Any) -> Any:
        from websockets.asyncio.client import connect

        headers = {}
        auth = request.headers.get("Authorization")
        if auth:
            headers["Authorization"] = auth
        try:
            upstream = await connect(
                self.upstream,
                additional_headers=headers,
                open_timeout=5,
                close_timeout=0.5,
                ping_interval=None,
                compression=None,
            )
        except Exception as exc:
            self.stats.refused += 1
            status = getattr(getattr(exc, "response", None), "status_code", 502)
            return connection.respond(status, f"upstream refused: {exc}\n")
        self._pending[id(connection)] = upstream
        return None

    async def _handler(self, downstream: Any) -> None:
        upstream = self._pending.pop(id(downstream), None)
        if upstream is None:
            return
        self.stats.connections += 1
        tasks = [
            asyncio.create_task(self._pump(downstream, upstream, "to_upstream")),
            asyncio.create_task(self._pump(upstream, downstream, "to_downstream")),
        ]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            for conn in (upstream, downstream):
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(conn.close(), 1.0)

    async def serve(self, host: str, port: int, ready: Any = None) -> None:
        """Relay until cancelled; `ready(port)` is called once listening (port 0: any free)."""
        from websockets.asyncio.server import serve

        async with serve(
            self._handler,
            host,
            port,
            process_request=self._process_request,
            ping_interval=None,
            compression=None,
            close_timeout=0.5,
        ) as server:
            bound = next(iter(server.sockets)).getsockname()[1]
            if ready is not None:
                ready(bound)
            await asyncio.Future()
