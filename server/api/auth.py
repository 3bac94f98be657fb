"""The experimenter's token: where it comes from, how a request proves it, and the login cookie.

One secret per station, like Jupyter's: `TELETHERM_TOKEN` when set, else generated at first
start (`secrets.token_urlsafe(32)`, 256 bits) and kept in `<data dir>/token` (mode 0600) so the
URL stays valid across restarts. `teletherm serve` prints it inside a ready login URL
(`/login?token=...`); the token is never logged (the access log is redacted, see
`RedactTokenFilter`).

A request is the experimenter's when it carries `Authorization: Bearer <token>`, or the login
cookie set after `/login?token=...`: HttpOnly (scripts cannot read it), SameSite=Strict (no
cross-site request carries it), Secure over https. The cookie holds an HMAC of the token, not
the token itself. Websockets may also pass `?token=`. Every comparison is constant-time
(`hmac.compare_digest`).

May import: fastapi/starlette, the standard library.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import re
import secrets
from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from starlette.requests import HTTPConnection
from starlette.responses import Response

COOKIE_NAME = "teletherm_login"
TOKEN_FILE = "token"


def load_or_create_token(data_dir: Path, configured: str | None = None) -> str:
    """The configured token, else the one kept in `data_dir`, else a new one stored there."""
    if configured:
        return configured
    path = Path(data_dir) / TOKEN_FILE
    try:
        token = path.read_text(encoding="utf-8").strip()
        if token:
            return token
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    return token


def _station_token(conn: HTTPConnection) -> str:
    token = conn.app.state.token
    if not token:
        raise RuntimeError("app.state.token is not set (create_app sets it)")
    return str(token)


def _cookie_value(token: str) -> str:
    return hmac.new(token.encode(), b"teletherm login cookie v1", hashlib.sha256).hexdigest()


def _equal(a: str, b: str) -> bool:
    return hmac.compare_digest(a.encode("utf-8"), b.encode("utf-8"))


def token_is_valid(conn: HTTPConnection, token: str | None) -> bool:
    """Is `token` the station's token (constant-time)?"""
    return bool(token) and _equal(str(token), _station_token(conn))


def bearer_token(conn: HTTPConnection) -> str | None:
    """The `Authorization: Bearer` value, if any (valid or not)."""
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip()
    return None


def _cookie_ok(conn: HTTPConnection) -> bool:
    value = conn.cookies.get(COOKIE_NAME)
    return bool(value) and _equal(str(value), _cookie_value(_station_token(conn)))


def is_experimenter(conn: HTTPConnection) -> bool:
    """Bearer header or login cookie (for websockets also `?token=`)."""
    if token_is_valid(conn, bearer_token(conn)) or _cookie_ok(conn):
        return True
    return isinstance(conn, WebSocket) and token_is_valid(conn, conn.query_params.get("token"))


def set_login_cookie(conn: HTTPConnection, response: Response) -> None:
    response.set_cookie(
        COOKIE_NAME,
        _cookie_value(_station_token(conn)),
        httponly=True,
        samesite="strict",
        secure=conn.url.scheme == "https",
        path="/",
        max_age=30 * 24 * 3600,
    )


def clear_login_cookie(conn: HTTPConnection, response: Response) -> None:
    response.delete_cookie(COOKIE_NAME, path="/", httponly=True, samesite="strict")


def require_experimenter(request: Request) -> None:
    """Dependency: 401 unless the request is the experimenter's."""
    if not is_experimenter(request):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="experimenter token required (Authorization: Bearer <token>, or log in)",
            headers={"WWW-Authenticate": "Bearer"},
        )


Experimenter = Annotated[None, Depends(require_experimenter)]


def login_url(host: str, port: int, token: str) -> str:
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"http://{shown}:{port}/login?token={token}"


_TOKEN_RE = re.compile(r"(token=)[^&\s\"']+")


class RedactTokenFilter(logging.Filter):
    """Replaces `token=...` in log records (uvicorn's access log prints query strings)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple) and record.args:
            record.args = tuple(
                _TOKEN_RE.sub(r"\1<redacted>", a) if isinstance(a, str) else a for a in record.args
            )
        if isinstance(record.msg, str) and "token=" in record.msg:
            record.msg = _TOKEN_RE.sub(r"\1<redacted>", record.msg)
        return True


def install_log_redaction() -> None:
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn", "teletherm"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokenFilter) for f in logger.filters):
            logger.addFilter(RedactTokenFilter())
