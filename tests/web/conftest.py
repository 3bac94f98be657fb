"""Browser-test harness: the real server in a subprocess, Debian's Chromium through playwright.

`teletherm serve` runs on the simulator through the suite's one launcher
(`tests.support.server.ServerProcess`: a free port, a tmp data directory, a known token). The
pages are the built `web/dist` (run `make web` first: the tests are skipped with that message
when it is missing). Chromium is `/usr/bin/chromium` (Debian package `chromium`; `make test`
installs it), never a playwright download.

One server and one browser serve the whole module set (start-up costs seconds on this machine);
each test gets a fresh browser context. Tests that latch the e-stop reset it before they end.
"""

from __future__ import annotations

import contextlib
import json
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.server import ServerProcess
from tests.support.tiers import tier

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


class Server:
    """A running `teletherm serve` (tests/support/server.py) and the pages' REST helper."""

    def __init__(self, proc: ServerProcess) -> None:
        self.proc = proc
        self.base_url = proc.base
        self.token = proc.token
        self.data_dir = proc.data_dir
        self.log_path = proc.log_path

    def request(self, method: str, path: str, body: Any = None, auth: bool = True) -> Any:
        """One REST call as the experimenter (Bearer token); returns the parsed JSON and raises
        `urllib.error.HTTPError` on an error status (its body is the server's `detail`)."""
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base_url + path, data=data, method=method)
        req.add_header("Accept", "application/json")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if auth:
            req.add_header("Authorization", f"Bearer {self.token}")
        with urllib.request.urlopen(req, timeout=30) as res:
            raw = res.read()
        return json.loads(raw) if raw else None

    def log(self) -> str:
        return self.proc.log()[-4000:]

    def new_session(
        self, definition: dict[str, Any], code: str, consent: bool = True
    ) -> dict[str, Any]:
        """A session (created, not started) of a new protocol `definition` for a new subject
        `code`: the session's JSON (`id`, `join_code`...)."""
        subject = self.request("POST", "/api/subjects", {"code": code, "consent": consent})
        protocol = self.request("POST", "/api/protocols", {"definition": definition})
        body = {"subject_id": subject["id"], "protocol_id": protocol["id"]}
        return self.request("POST", "/api/sessions", body)  # type: ignore[no-any-return]


@contextlib.contextmanager
def pages_server(data_dir: Path, **env: str) -> Iterator[Server]:
    """The server for the pages (skipped when `web/dist` is not built), always killed."""
    if not (DIST / "console.html").exists():
        pytest.skip("web/dist is not built: run `make web`")
    with ServerProcess(data_dir, token=TOKEN, env=env) as proc:
        yield Server(proc)


@pytest.fixture(scope="session")
@tier("process")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # Accuracy is judged here, not promptness (test_budget.py tests the deadline): on a busy
    # machine the 1.2 s deadline would answer on 0.4 s of contact.
    with pages_server(
        tmp_path_factory.mktemp("teletherm-web") / "data", TELETHERM_IDENT_DEADLINE_S="10"
    ) as srv:
        yield srv


#: The loop rate of the station the session tests run on. Test servers run SCHED_OTHER
#: (tests/conftest.py); a 1 kHz SCHED_OTHER loop beside Chromium on a busy 2-core machine can
#: miss half its deadlines for a second, which trips the loop-overrun rule — rightly — and
#: holds the session. These tests are about the experiment's flow, not the loop's timing (that
#: is tests/reliability and bench/loop_latency.py), so they run at 200 Hz, as the other
#: experiment tests against a real server do (tests/server/api/test_experiments_e2e.py).
SESSION_RATE_HZ = 200


@pytest.fixture(scope="session")
@tier("process")
def session_station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A second shared server for the session tests, at `SESSION_RATE_HZ`; a module selects it
    by overriding `server` (`server = session_station`), so its console and resets use it."""
    data = tmp_path_factory.mktemp("teletherm-web-sessions") / "data"
    # the identification's accuracy is judged here too, not its promptness (as for `server`)
    env = {"TELETHERM_RATE": str(SESSION_RATE_HZ), "TELETHERM_IDENT_DEADLINE_S": "10"}
    with pages_server(data, **env) as srv:
        yield srv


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
    shared test machine is slow enough without drawing 1 kHz; test_console covers that).
    The station is made ready first: a session refuses to start (409) while an earlier test's
    e-stop or trip is still latched on the shared server."""
    station_ready(server)
    return _open_console(context, server, "?stream=100")


def station_ready(server: Server, timeout_s: float = 60.0) -> None:
    """Reset the shared server until its supervisor is `ok` and no e-stop is latched (a reset
    may be refused for a moment after a trip); polls, fails with the last state seen."""
    deadline = time.monotonic() + timeout_s
    while True:
        health = server.request("GET", "/api/health")
        safety = health["safety"]
        progress = (health.get("loop") or {}).get("progress") or {}
        if (
            not safety.get("estop")
            and safety.get("state") in ("ok", "unknown")
            and health.get("status") != "stalled"
            and progress.get("state") != "stalled"
        ):
            return
        assert time.monotonic() < deadline, f"the station never became ready: {health}"
        with contextlib.suppress(urllib.error.HTTPError):
            server.request("POST", "/api/control/reset", {})
        time.sleep(0.2)


def station_story(server: Server, session_id: int | None = None) -> str:
    """What the server says of itself, for a failure message: the safety state, the loop's
    progress and the causes of its late ticks (the per-tick trace), and the latest session's
    live state (a hold names its cause). Never raises."""
    parts: list[str] = []
    try:
        health = server.request("GET", "/api/health")
        loop = health.get("loop") or {}
        trace = loop.get("trace") or {}
        parts.append(f"safety {health.get('safety')}; progress {loop.get('progress')}")
        parts.append(
            f"loop missed {loop.get('missed_deadlines')} of {loop.get('ticks')} ticks; "
            f"last {trace.get('window_s')} s causes {trace.get('causes')}"
        )
        if session_id is None:
            sessions = server.request("GET", "/api/sessions")
            session_id = max((s["id"] for s in sessions), default=None)
        if session_id is not None:
            live = server.request("GET", f"/api/sessions/{session_id}/live")
            parts.append(f"session {session_id}: {live}")
    except Exception as exc:  # the story is a courtesy: the failure itself is what matters
        parts.append(f"(no more: {type(exc).__name__}: {exc})")
    return "\n".join(parts)


@contextlib.contextmanager
def told_on_failure(server: Server, session_id: int | None = None) -> Iterator[None]:
    """A failure inside carries the server's `station_story` (a browser timeout alone says
    only which element did not appear, not why)."""
    try:
        yield
    except Exception as exc:
        story = station_story(server, session_id)
        raise AssertionError(f"{exc}\n--- the server:\n{story}") from exc


@pytest.fixture
def safe_reset(server: Server) -> Iterator[None]:
    """Leave the shared server un-stopped for the next test."""
    yield
    station_ready(server)
