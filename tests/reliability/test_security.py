"""Access control, proved route by route against the real server process.

The routes are enumerated from the app itself (`create_app(...).routes`), so a route added later
is covered without editing this file: it must either be in `PUBLIC` (health, the login flow,
the static subject join page and assets, the API schema) or refuse a request that carries no
credentials, a wrong token or a forged cookie — and accept the right token. Websockets likewise
refuse the handshake. Also here: the login cookie's flags, CORS closed, the token never written
to the log, the 127.0.0.1 default bind and the warning when binding wider without TLS.
"""

from __future__ import annotations

import contextlib
import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from starlette.routing import Mount, Route, WebSocketRoute

from tests.support.server import REPO, ServerProcess, free_port
from tests.support.wait import wait_until

#: (method, path template) reachable without credentials, and why.
PUBLIC: dict[tuple[str, str], str] = {
    ("GET", "/api/health"): "station health for monitoring (issue 5: no auth)",
    ("GET", "/login"): "the login page",
    ("POST", "/login"): "the login form's target (checks the token itself)",
    ("GET", "/logout"): "clears the cookie",
    ("GET", "/subject"): "the subject's join page (asks for the code; holds no data)",
    ("GET", "/s/{code}"): "the subject's join page with the code in the URL",
    ("GET", "/assets/{name}"): "the built scripts and styles",
    ("GET", "/openapi.json"): "the API schema (public documentation, no data)",
    ("GET", "/docs"): "the API schema's viewer",
    ("GET", "/docs/oauth2-redirect"): "the API schema's viewer",
    ("GET", "/redoc"): "the API schema's viewer",
    ("POST", "/api/control/estop"): "the e-stop is never refused (issue 14 item 2; "
    "tests/server/api/test_estop.py: anyone may stop, only the experimenter may reset)",
}

#: Routes that are public on purpose although the issue asks for a token, with the reason; each
#: is xfail(strict) so that the test flips red once it is fixed (then remove the entry).
KNOWN_GAPS: dict[tuple[str, str], str] = {}

PARAMS = {"code": "ZZZZZZ", "name": "console.js", "path": "x"}


def _subject_scoped(path: str) -> bool:
    """The subject's routes: the join code in the path is the credential (docs/api.md)."""
    return path.startswith("/api/subject/{code}") or path.startswith("/ws/subject/{code}")


def _fill(path: str) -> str:
    def sub(m: re.Match[str]) -> str:
        name = m.group(1).split(":")[0]
        return PARAMS.get(name, "999999")

    return re.sub(r"\{([^}]+)\}", sub, path)


def _flatten(routes: Any) -> Iterator[tuple[Any, str]]:
    """(route, full path) of every route, through FastAPI's included routers (>= 0.16x keeps
    an `_IncludedRouter` per `include_router` and resolves its routes lazily)."""
    for route in routes:
        contexts = getattr(route, "effective_route_contexts", None)
        if contexts is not None:
            for ctx in contexts():
                inner = ctx.starlette_route or ctx.original_route
                yield inner, ctx.path or getattr(inner, "path", "")
        else:
            yield route, getattr(route, "path", "")


def _app_routes(tmp_path: Path) -> tuple[list[tuple[str, str]], list[str]]:
    """(method, path) of every HTTP route and the path of every websocket route."""
    from server.app import create_app
    from server.settings import Settings

    app = create_app(Settings(data_dir=tmp_path, token="enumeration-only"))
    http: list[tuple[str, str]] = []
    ws: list[str] = []
    for route, path in _flatten(app.routes):
        if isinstance(route, WebSocketRoute) or type(route).__name__ == "APIWebSocketRoute":
            ws.append(path)
        elif isinstance(route, Route):
            for method in sorted(route.methods or ()):
                if method != "HEAD":
                    http.append((method, path))
        elif isinstance(route, Mount):
            http.append(("GET", path + "/{path}"))
        else:
            raise AssertionError(f"a route of unknown kind: {route!r}")
    return http, ws


@pytest.fixture(scope="module")
def routes(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[tuple[str, str]], list[str]]:
    return _app_routes(tmp_path_factory.mktemp("routes"))


def _protected(routes: tuple[list[tuple[str, str]], list[str]]) -> list[tuple[str, str]]:
    return [r for r in routes[0] if r not in PUBLIC]


def _refused(r: httpx.Response, path: str) -> bool:
    if r.status_code in (401, 403):
        return True
    if _subject_scoped(path):
        # A bogus join code: a 404 that says nothing (or a 422 for the body, before the code).
        return r.status_code in (404, 422)
    # A page (not /api/) may send the browser to the login form instead.
    return (
        not path.startswith("/api/")
        and r.status_code in (302, 303, 307)
        and r.headers.get("location", "").startswith("/login")
    )


def test_route_table_is_not_empty(routes) -> None:
    http, ws = routes
    paths = {p for _m, p in http}
    assert "/api/health" in paths and "/api/control" in paths, sorted(paths)
    assert "/ws/telemetry" in ws


CREDENTIALS = {
    "none": {},
    "wrong bearer": {"Authorization": "Bearer not-the-token"},
    "empty bearer": {"Authorization": "Bearer"},
    "basic scheme": {"Authorization": "Basic dGVsZXRoZXJtOnRva2Vu"},
    "forged cookie": {"Cookie": "teletherm_login=" + "0" * 64},
}


def test_every_protected_route_refuses_without_the_token(shared_server, routes) -> None:
    failures: list[str] = []
    with httpx.Client(base_url=shared_server.base, timeout=10.0) as client:
        for method, path in _protected(routes):
            url = _fill(path)
            for label, headers in CREDENTIALS.items():
                r = client.request(method, url, headers=headers, json={})
                if not _refused(r, path):
                    failures.append(f"{method} {path} [{label}] -> {r.status_code}")
    gaps = [f for f in failures if tuple(f.split(" [")[0].split(" ", 1)) in KNOWN_GAPS]
    real = [f for f in failures if f not in gaps]
    assert not real, "routes reachable without the experimenter token:\n" + "\n".join(real)
    if gaps:
        pytest.xfail("known gaps (KNOWN_GAPS): " + "; ".join(gaps))


def test_every_protected_route_accepts_the_token(shared_server, routes) -> None:
    """The refusals above are about the token, not a route that refuses everyone."""
    failures: list[str] = []
    with shared_server.client() as client:
        for method, path in _protected(routes):
            if path.endswith("/estop") or path.endswith("/reset"):
                continue  # would stop the shared station; covered in test_faults
            r = client.request(method, _fill(path), json={})
            if r.status_code in (401, 403):
                failures.append(f"{method} {path} -> {r.status_code}")
    assert not failures, "the right token was refused:\n" + "\n".join(failures)


@pytest.mark.parametrize("label", list(CREDENTIALS))
def test_websockets_refuse_the_handshake_without_the_token(shared_server, routes, label) -> None:
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    headers = CREDENTIALS[label]
    for path in routes[1]:
        suffix = "?token=not-the-token" if label == "wrong bearer" else ""
        url = f"{shared_server.ws_base}{_fill(path)}{suffix}"
        try:
            with connect(url, additional_headers=headers, open_timeout=10) as ws:
                # Accepted at the HTTP level: it must close at once, sending nothing.
                with pytest.raises(ConnectionClosed) as closed:
                    ws.recv(timeout=5)
                assert closed.value.rcvd is not None and closed.value.rcvd.code in (
                    1008,
                    4401,
                    4403,
                )
        except InvalidStatus as exc:
            assert exc.response.status_code in (401, 403), (path, exc.response.status_code)


def test_telemetry_websocket_accepts_the_token(shared_server) -> None:
    from websockets.sync.client import connect

    url = f"{shared_server.ws_base}/ws/telemetry?token={shared_server.token}&history=0"
    with connect(url, open_timeout=10) as ws:
        assert '"hello"' in str(ws.recv(timeout=10))


def test_login_cookie_is_httponly_samesite_and_not_the_token(shared_server) -> None:
    r = httpx.get(
        f"{shared_server.base}/login",
        params={"token": shared_server.token},
        follow_redirects=False,
        timeout=10,
    )
    assert r.status_code in (302, 303), r.status_code
    cookie = r.headers.get("set-cookie", "")
    assert cookie, "login set no cookie"
    lower = cookie.lower()
    assert "httponly" in lower
    assert "samesite=strict" in lower or "samesite=lax" in lower
    assert shared_server.token not in cookie
    # A wrong token sets no cookie.
    bad = httpx.get(
        f"{shared_server.base}/login", params={"token": "nope"}, follow_redirects=False, timeout=10
    )
    assert "set-cookie" not in bad.headers or "teletherm_login=" not in bad.headers["set-cookie"]
    # The cookie alone opens the API.
    name, _, rest = cookie.partition("=")
    value = rest.split(";", 1)[0]
    ok = httpx.get(f"{shared_server.base}/api/control", cookies={name: value}, timeout=10)
    assert ok.status_code == 200


def test_cors_is_closed(shared_server) -> None:
    evil = {"Origin": "https://evil.example"}
    pre = httpx.options(
        f"{shared_server.base}/api/control",
        headers={**evil, "Access-Control-Request-Method": "PUT"},
        timeout=10,
    )
    assert "access-control-allow-origin" not in pre.headers
    get = httpx.get(
        f"{shared_server.base}/api/health", headers={**evil, **shared_server.auth}, timeout=10
    )
    assert "access-control-allow-origin" not in get.headers
    assert "access-control-allow-credentials" not in get.headers


def test_token_never_reaches_the_log(shared_server) -> None:
    """Bearer headers, ?token= query strings, the login URL, bad tokens: none is logged."""
    from websockets.sync.client import connect

    before = shared_server.log().count(shared_server.token)
    base = shared_server.base
    httpx.get(f"{base}/login", params={"token": shared_server.token}, timeout=10)
    httpx.get(f"{base}/api/control", headers=shared_server.auth, timeout=10)
    httpx.get(f"{base}/api/control", params={"token": shared_server.token}, timeout=10)
    httpx.get(f"{base}/no/such/page", params={"token": shared_server.token}, timeout=10)
    with connect(
        f"{shared_server.ws_base}/ws/telemetry?token={shared_server.token}&history=0",
        open_timeout=10,
    ) as ws:
        ws.recv(timeout=10)
    # The server logs in order (one process, one event loop): once the handshake line of a
    # marker websocket opened after everything above is in the file, all they could have
    # logged is too. (HTTP access lines are off, and the first websocket's close is not
    # logged promptly, so neither is a barrier.)
    marker = f"marker={secrets.token_hex(4)}"
    with (
        contextlib.suppress(Exception),
        connect(f"{shared_server.ws_base}/ws/telemetry?{marker}", open_timeout=10) as ws,
    ):
        ws.recv(timeout=10)
    wait_until(lambda: marker in shared_server.log(), what="the marker websocket's line")
    text = shared_server.log()
    # The start-up banner prints the login URL once (issue 7: "printed with a ready login URL").
    assert before <= 1
    assert text.count(shared_server.token) == before, (
        "the token appeared in the server's output after start-up:\n"
        + "\n".join(line for line in text.splitlines() if shared_server.token in line)
    )


def _listening_addresses(port: int) -> set[str]:
    found: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, _remote, state = line.split()[1:4]
            addr, _, hex_port = local.partition(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(addr)
    return found


def test_default_bind_is_loopback_only(shared_server: ServerProcess) -> None:
    """`shared_server` was started without --host: it must listen on 127.0.0.1 alone."""
    addrs = _listening_addresses(shared_server.port)
    assert addrs == {"0100007F"}, f"listening on {addrs}, expected 127.0.0.1 only"


@pytest.mark.process
def test_binding_wider_without_tls_warns(tmp_path: Path) -> None:
    proc = ServerProcess(data_dir=tmp_path / "data", port=free_port(), host="0.0.0.0")
    try:
        proc.start()
        addrs = _listening_addresses(proc.port)
        wait_until(lambda: "teletherm: console" in proc.log(), what="the start-up banner")
    finally:
        proc.stop()
        proc.kill()
    out = proc.log()
    assert addrs == {"00000000"}, addrs
    warning = [
        line
        for line in out.splitlines()
        if "warn" in line.lower() and ("tls" in line.lower() or "https" in line.lower())
    ]
    assert warning, f"no warning when binding beyond loopback without TLS: {out[-600:]!r}"


def test_repo_has_no_allow_origin_wildcard() -> None:
    """CORS stays closed by construction: no CORSMiddleware with a wildcard anywhere."""
    offenders = [
        str(p.relative_to(REPO))
        for p in (REPO / "server").rglob("*.py")
        if "CORSMiddleware" in p.read_text() and '"*"' in p.read_text()
    ]
    assert not offenders


def test_server_process_type(shared_server: ServerProcess) -> None:
    """Sanity: the fixture is the real process (its pid answers /proc)."""
    assert shared_server.proc is not None
    assert Path(f"/proc/{shared_server.proc.pid}").exists()
