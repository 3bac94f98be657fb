"""Browser-test harness: the real server in a subprocess, Debian's Chromium through playwright.

`teletherm serve` runs as `python -m server serve --port <free> --data-dir <tmp>` on the
simulator with `TELETHERM_TOKEN` set; the pages are the built `web/dist` (run `make web` first:
the tests are skipped with that message when it is missing). Chromium is `/usr/bin/chromium`
(Debian package `chromium`; `make test` installs it), never a playwright download.

One server and one browser serve the whole module set (start-up costs seconds on this machine);
each test gets a fresh browser context. Tests that latch the e-stop reset it before they end.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DIST = ROOT / "web" / "dist"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "browser-test-token-0123456789"
START_TIMEOUT_S = 60.0


@dataclass
class Server:
    """A running `teletherm serve` and how to talk to it."""

    base_url: str
    token: str
    data_dir: Path
    proc: subprocess.Popen[bytes]
    log_path: Path

    def request(self, method: str, path: str, body: Any = None, auth: bool = True) -> Any:
        """One REST call as the experimenter (Bearer token); returns the parsed JSON."""
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base_url + path, data=data, method=method)
        req.add_header("Accept", "application/json")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if auth:
            req.add_header("Authorization", f"Bearer {self.token}")
        with urllib.request.urlopen(req, timeout=10) as res:
            raw = res.read()
        return json.loads(raw) if raw else None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_healthy(url: str, proc: subprocess.Popen[bytes], deadline_s: float) -> None:
    last: Exception | None = None
    while time.monotonic() < deadline_s:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url + "/api/health", timeout=2) as res:
                if res.status == 200:
                    return
        except (urllib.error.URLError, OSError) as exc:
            last = exc
        time.sleep(0.2)
    raise RuntimeError(f"server not healthy in time: {last}")


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    if not (DIST / "console.html").exists():
        pytest.skip("web/dist is not built: run `make web`")
    data_dir = tmp_path_factory.mktemp("teletherm-web-data")
    log_path = data_dir / "server.log"
    port = _free_port()
    env = {**os.environ, "TELETHERM_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server",
                "serve",
                "--port",
                str(port),
                "--data-dir",
                str(data_dir),
            ],
            cwd=ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    srv = Server(f"http://127.0.0.1:{port}", TOKEN, data_dir, proc, log_path)
    try:
        _wait_healthy(srv.base_url, proc, time.monotonic() + START_TIMEOUT_S)
    except RuntimeError as exc:
        proc.kill()
        proc.wait(10)
        pytest.fail(f"{exc}\n--- server log ---\n{srv.log()}")
    try:
        yield srv
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.skip(
            "Debian chromium is not installed (`make browser` or `apt-get install chromium`)"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def context(browser: Any) -> Iterator[Any]:
    # bypass_csp: playwright's polling `wait_for_function` evaluates strings, which the pages'
    # CSP (script-src 'self', no eval) forbids; the CSP header itself is checked in a test.
    ctx = browser.new_context(viewport={"width": 1440, "height": 900}, bypass_csp=True)
    ctx.set_default_timeout(30_000)  # generous: the shared machine is often heavily loaded
    try:
        yield ctx
    finally:
        ctx.close()


def _open_console(context: Any, server: Server, query: str = "") -> Any:
    page = context.new_page()
    target = urllib.parse.quote(f"/{query}")
    page.goto(f"{server.base_url}/login?token={TOKEN}&next={target}")
    page.wait_for_url(f"{server.base_url}/{query}")
    page.wait_for_function("window.teletherm && window.teletherm.stats().ringTotal > 0")
    return page


@pytest.fixture
def console(context: Any, server: Server) -> Any:
    """The console page, logged in through the printed-URL flow (/login?token=...)."""
    return _open_console(context, server)


@pytest.fixture
def console_100hz(context: Any, server: Server) -> Any:
    """The console on a 100 Hz stream, for tests about sessions rather than the plots (the
    shared test machine is slow enough without drawing 1 kHz; test_console covers that)."""
    return _open_console(context, server, "?stream=100")


@pytest.fixture
def safe_reset(server: Server) -> Iterator[None]:
    """Leave the shared server un-stopped for the next test."""
    yield
    with contextlib.suppress(Exception):
        server.request("POST", "/api/control/reset", {})
