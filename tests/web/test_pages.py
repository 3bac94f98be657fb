"""server/api/pages.py over real HTTP: the login flow's redirects and cookie, the CSP, assets.

No browser: plain HTTP against the same server the browser tests use, redirects not followed.
"""

from __future__ import annotations

import http.client
import urllib.parse

import pytest

from tests.web.conftest import TOKEN, Server


def _raw(
    server: Server, method: str, path: str, body: str | None = None
) -> http.client.HTTPResponse:
    url = urllib.parse.urlsplit(server.base_url)
    conn = http.client.HTTPConnection(url.hostname or "127.0.0.1", url.port, timeout=10)
    headers = {"Content-Type": "application/x-www-form-urlencoded"} if body is not None else {}
    conn.request(method, path, body=body, headers=headers)
    res = conn.getresponse()
    res.read()
    conn.close()
    return res


def test_login_url_sets_cookie_and_redirects(server: Server) -> None:
    res = _raw(server, "GET", f"/login?token={TOKEN}&next=/%3Fstream%3D100")
    assert res.status == 303
    assert res.getheader("location") == "/?stream=100"
    cookie = res.getheader("set-cookie") or ""
    assert cookie.startswith("teletherm_login=") and "HttpOnly" in cookie
    assert TOKEN not in cookie


@pytest.mark.parametrize("target", ["//evil.example/", "https://evil.example/", "/\\evil.example"])
def test_login_never_redirects_off_site(server: Server, target: str) -> None:
    res = _raw(server, "GET", f"/login?token={TOKEN}&next={urllib.parse.quote(target)}")
    assert res.status == 303
    assert res.getheader("location") == "/"


def test_wrong_token_is_refused_without_cookie(server: Server) -> None:
    res = _raw(server, "POST", "/login", body="token=wrong&next=/")
    assert res.status == 303
    assert (res.getheader("location") or "").startswith("/login?error=1")
    assert res.getheader("set-cookie") is None
    ok = _raw(server, "POST", "/login", body=urllib.parse.urlencode({"token": TOKEN, "next": "/"}))
    assert ok.status == 303 and ok.getheader("location") == "/"
    assert (ok.getheader("set-cookie") or "").startswith("teletherm_login=")


def test_console_needs_login_subject_page_does_not(server: Server) -> None:
    res = _raw(server, "GET", "/")
    assert res.status == 303 and (res.getheader("location") or "").startswith("/login")
    for path in ("/subject", "/s/ABCDEFGH"):
        page = _raw(server, "GET", path)
        assert page.status == 200
        csp = page.getheader("content-security-policy") or ""
        assert "connect-src 'self'" in csp and "script-src 'self'" in csp


@pytest.mark.parametrize("name", ["..%2F..%2Fpyproject.toml", "nope.js", "%2Fetc%2Fpasswd"])
def test_assets_stay_inside_dist(server: Server, name: str) -> None:
    assert _raw(server, "GET", f"/assets/{name}").status == 404


def test_assets_served_with_types(server: Server) -> None:
    js = _raw(server, "GET", "/assets/subject.js")
    assert js.status == 200 and (js.getheader("content-type") or "").startswith("text/javascript")
    css = _raw(server, "GET", "/assets/console.css")
    assert css.status == 200 and (css.getheader("content-type") or "").startswith("text/css")
