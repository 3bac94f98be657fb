"""The server's app in this process, for HTTP contract tests where the process is not the point.

`InProcessServer` builds the real app (`server.app.create_app`: every router, the database
migrated to head, the recorder, the identifier and the real control loop on the simulator) and
runs its lifespan on an asyncio event loop in a background thread; requests go through
`httpx.ASGITransport` on that same loop, so the handlers, the runtime's socket reader and its
futures all live on one loop, as under uvicorn. No port, no subprocess server, no start-up
imports to pay again: a module's fixture starts in about a second.

It answers the same `request` / `get` / `call` / `health` as `ServerProcess`; async tests use
`arequest` (or `run(coro)` for anything else that must run on the server's loop). Websockets
need a real server: use `ServerProcess` (marker `process`) for those.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Coroutine
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import httpx

from tests.support.server import JSON_HEADERS, TOKEN, json_body, parse_body, wait_loop_time

T = TypeVar("T")

START_TIMEOUT_S = 120.0


class InProcessServer:
    """`create_app(Settings(data_dir=..., token=..., **settings))`, started and stopped here.

    `settings` are `server.settings.Settings` fields (`rate=500`, `coupling="flux-temperature"`);
    the `TELETHERM_*` environment applies beneath them as it does for `teletherm serve`."""

    def __init__(self, data_dir: Path, *, token: str = TOKEN, **settings: Any) -> None:
        self.data_dir = Path(data_dir)
        self.token = token
        self.settings_kw = settings
        self.app: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._client: httpx.AsyncClient | None = None
        self._lifespan: contextlib.AbstractAsyncContextManager[Any] | None = None

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def runtime(self) -> Any:
        return self.app.state.runtime

    # -- life ------------------------------------------------------------------------------------
    def start(self, timeout_s: float = START_TIMEOUT_S) -> InProcessServer:
        from server.app import create_app
        from server.settings import Settings

        self.data_dir.mkdir(parents=True, exist_ok=True)
        settings = Settings(data_dir=self.data_dir, token=self.token, **self.settings_kw)
        self.app = create_app(settings)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="inprocess-server", daemon=True
        )
        self._thread.start()
        try:
            self._submit(self._enter()).result(timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    async def _enter(self) -> None:
        self._lifespan = self.app.router.lifespan_context(self.app)
        await self._lifespan.__aenter__()
        transport = httpx.ASGITransport(app=self.app)
        self._client = httpx.AsyncClient(transport=transport, base_url="http://inprocess")
        # ready as a served app is: the loop has ticked (its hello came before the lifespan
        # returned; the first sample batch follows within a few ms)
        for _ in range(6000):
            if self.app.state.runtime.samples_received > 0:
                return
            await asyncio.sleep(0.01)
        raise AssertionError("the in-process server's loop did not tick within 60 s")

    async def _exit(self) -> None:
        if self._client is not None:
            await self._client.aclose()
            self._client = None
        if self._lifespan is not None:
            lifespan, self._lifespan = self._lifespan, None
            await lifespan.__aexit__(None, None, None)

    def stop(self, timeout_s: float = 60.0) -> None:
        """Run the lifespan's shutdown (the loop goes safe, recorder flushed, database closed)."""
        loop = self._loop
        if loop is None:
            return
        try:
            if loop.is_running():
                self._submit(self._exit()).result(timeout_s)
        finally:
            loop.call_soon_threadsafe(loop.stop)
            if self._thread is not None:
                self._thread.join(timeout_s)
            loop.close()
            self._loop = None
            self._thread = None

    def __enter__(self) -> InProcessServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- running things on the server's loop -----------------------------------------------------
    def _submit(self, coro: Coroutine[Any, Any, T]) -> Future[T]:
        assert self._loop is not None, "the in-process server is not running"
        return asyncio.run_coroutine_threadsafe(coro, self._loop)

    def run(self, coro: Coroutine[Any, Any, T], timeout_s: float = 60.0) -> T:
        """Run `coro` on the server's event loop and wait for its result (from a sync test)."""
        return self._submit(coro).result(timeout_s)

    def arun(self, coro: Coroutine[Any, Any, T]) -> Awaitable[T]:
        """Await `coro` run on the server's event loop (from an async test's own loop)."""
        return asyncio.wrap_future(self._submit(coro))

    # -- HTTP ------------------------------------------------------------------------------------
    async def _request(
        self, method: str, path: str, body: Any, auth: bool, headers: dict[str, str] | None
    ) -> tuple[int, Any, httpx.Response]:
        assert self._client is not None, "the in-process server is not running"
        hdrs = {**(self.auth if auth else {}), **JSON_HEADERS, **(headers or {})}
        r = await self._client.request(method, path, content=json_body(body), headers=hdrs)
        return r.status_code, parse_body(r), r

    def response(
        self,
        method: str,
        path: str,
        body: Any = None,
        auth: bool = True,
        headers: dict[str, str] | None = None,
    ) -> httpx.Response:
        """The whole `httpx.Response` (headers, raw content)."""
        return self.run(self._request(method, path, body, auth, headers))[2]

    def request(
        self, method: str, path: str, body: Any = None, auth: bool = True, timeout_s: float = 60.0
    ) -> tuple[int, Any]:
        status, out, _ = self.run(self._request(method, path, body, auth, None), timeout_s)
        return status, out

    async def arequest(
        self, method: str, path: str, body: Any = None, auth: bool = True
    ) -> tuple[int, Any]:
        status, out, _ = await self.arun(self._request(method, path, body, auth, None))
        return status, out

    def get(self, path: str, auth: bool = True) -> Any:
        status, body = self.request("GET", path, auth=auth)
        assert status == 200, (path, status, body)
        return body

    def call(self, method: str, path: str, body: Any = None, auth: bool = True) -> Any:
        status, out = self.request(method, path, body, auth=auth)
        assert 200 <= status < 300, (method, path, status, out)
        return out

    def health(self) -> dict[str, Any]:
        return dict(self.get("/api/health"))  # the experimenter's view (the public one is blind)

    def wait_loop_time(self, seconds: float) -> dict[str, Any]:
        """Wait until the loop has run `seconds` more of its own time (see ServerProcess)."""
        return wait_loop_time(self.health, seconds)
