"""The browser pages: the experimenter's console, the subject's answer page and the login flow.

Serves the assets `make web` builds into `web/dist` (see web/build.mjs):

    GET  /                 console (experimenter; without the login cookie -> /login)
    GET  /login            the login form; `/login?token=...` (the URL `serve` prints) logs in
    POST /login            form `token`, `next`: sets the login cookie, redirects to `next`
    GET  /logout           clears the cookie
    GET  /subject          the subject page (asks for the session's short code)
    GET  /s/{code}         the subject page joined with that code (the console's QR code)
    GET  /assets/{name}    the built scripts and styles

Token checking and the cookie itself belong to `server.api.auth`; this module only moves the
browser through the flow. The pages are sent with a Content-Security-Policy that lets them talk
to this origin only (`connect-src 'self'`): the subject page cannot reach anything else.

May import: fastapi/starlette, server.api.auth. Never the control loop or storage.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated
from urllib.parse import parse_qs, quote

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, PlainTextResponse, RedirectResponse, Response

from server.api import auth

#: Where the built pages are; `TELETHERM_WEB_DIST` overrides (e.g. a Docker image layout).
WEB_DIST = Path(
    os.environ.get("TELETHERM_WEB_DIST", Path(__file__).resolve().parents[2] / "web" / "dist")
)

CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
    "form-action 'self'"
)
_PAGE_HEADERS = {
    "Content-Security-Policy": CSP,
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_MEDIA = {".js": "text/javascript", ".css": "text/css", ".map": "application/json"}

router = APIRouter(include_in_schema=False)


def _page(name: str) -> Response:
    path = WEB_DIST / f"{name}.html"
    if not path.is_file():
        return PlainTextResponse(
            f"web pages not built ({path} missing): run `make web`", status_code=503
        )
    return FileResponse(path, media_type="text/html; charset=utf-8", headers=_PAGE_HEADERS)


def _safe_next(target: str | None) -> str:
    """Only same-site paths: an open redirect would hand the cookie's session to anyone."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/"
    return target


def _login_redirect(request: Request, token: str, target: str) -> Response:
    if not auth.token_is_valid(request, token):
        return RedirectResponse(f"/login?error=1&next={quote(target)}", status_code=303)
    response = RedirectResponse(target, status_code=303)
    auth.set_login_cookie(request, response)
    return response


@router.get("/")
def console(request: Request) -> Response:
    if not auth.is_experimenter(request):
        return RedirectResponse("/login?next=/", status_code=303)
    return _page("console")


@router.get("/station")
def station_page(request: Request) -> Response:
    """A station's own status page (safety, loop, link, e-stop): what a slave station shows
    beside the robot finger (docs/remote.md); the console stays the master's."""
    if not auth.is_experimenter(request):
        return RedirectResponse("/login?next=/station", status_code=303)
    return _page("station")


@router.get("/login")
def login_page(
    request: Request,
    token: Annotated[str | None, Query()] = None,
    next: Annotated[str | None, Query()] = None,
) -> Response:
    target = _safe_next(next)
    if token is not None:
        return _login_redirect(request, token, target)
    return _page("login")


@router.post("/login")
async def login_form(request: Request) -> Response:
    # A urlencoded form, parsed here to avoid the python-multipart dependency.
    fields = parse_qs((await request.body()).decode("utf-8", "replace"), max_num_fields=8)
    token = (fields.get("token") or [""])[0]
    target = _safe_next((fields.get("next") or ["/"])[0])
    return _login_redirect(request, token, target)


@router.get("/logout")
def logout(request: Request) -> Response:
    response = RedirectResponse("/login", status_code=303)
    auth.clear_login_cookie(request, response)
    return response


@router.get("/subject")
def subject_page() -> Response:
    return _page("subject")


@router.get("/s/{code}")
def subject_with_code(code: str) -> Response:
    return _page("subject")


@router.get("/assets/{name}")
def asset(name: str) -> Response:
    base = (WEB_DIST / "assets").resolve()
    path = (base / name).resolve()
    if path.parent != base or not path.is_file():
        return PlainTextResponse("not found", status_code=404)
    media = _MEDIA.get(path.suffix, "application/octet-stream")
    return FileResponse(path, media_type=media, headers={"Cache-Control": "no-cache"})
