"""The e-stop: `POST /api/control/estop` is never refused.

    POST /api/control/estop   {"reason": "..."}?  ?code=JOIN (or X-Join-Code)?  Bearer?/cookie?
                              -> 200, both drives off at the next tick of the loop

A stop only makes things safer, so anyone who can reach the station may send one: no token,
login cookie or join code is needed (the console's button must work when the cookie expired,
issue 14 item 2). What the caller did present is used to say who stopped — the experimenter,
the subject of session N (a live session's join code), or an anonymous client — in the stop's
reason (stored with the loop's safety event) and in the log line, with the client's address.
The token itself is never logged (an invalid one is logged as such); a join code is.
Everything else — reset above all — stays the experimenter's (server/api/control.py).

Flooding: each client address may reach the loop `ESTOP_BURST` times, then once per
`1/ESTOP_RATE_HZ` s, and all clients together `ESTOP_TOTAL_BURST` times then
`ESTOP_TOTAL_RATE_HZ` per second (server/api/ratelimit.py). A stop beyond those limits is
still never refused and can never leave the drives on:

- while a stop is in force (the supervisor in `estop`, as the loop last reported it), the
  request is answered at once, 200 with `"already_stopped": true` and the state in force, and
  does not reach the loop (it would change nothing);
- when no stop is in force (e.g. the experimenter reset since), the request goes to the loop
  whatever the limits say: stopping outranks the loop's time. A flood cannot make that happen
  again and again without a reset in between, which only the experimenter can send.

Refused requests are not logged one by one: the next line for that client counts them.

The answer to the experimenter is the loop's reply (tick, safety, control). Anyone else gets
only what a stop needs to confirm — `ok`, `tick` and the safety state — nothing about the
stimulus (a subject must stay blind to it).

May import: fastapi, server.api, server.runtime.service.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from fastapi import APIRouter, Header, Query, Request
from pydantic import BaseModel, Field

from server.api.auth import bearer_token, is_experimenter
from server.api.control import send_command
from server.api.deps import RuntimeDep
from server.api.ratelimit import RateLimiter
from server.api.subject import live_session_for_code
from server.runtime.service import Runtime

log = logging.getLogger("teletherm.estop")

router = APIRouter(tags=["control"])

ESTOP_BURST = 5.0
ESTOP_RATE_HZ = 1.0
ESTOP_TOTAL_BURST = 20.0
ESTOP_TOTAL_RATE_HZ = 10.0


class EstopIn(BaseModel):
    reason: str = Field("e-stop (REST)", max_length=200)


def _limiter(request: Request) -> RateLimiter:
    limiter = getattr(request.app.state, "estop_limiter", None)
    if limiter is None:
        limiter = RateLimiter(
            burst=ESTOP_BURST,
            rate_hz=ESTOP_RATE_HZ,
            total_burst=ESTOP_TOTAL_BURST,
            total_rate_hz=ESTOP_TOTAL_RATE_HZ,
        )
        request.app.state.estop_limiter = limiter
    return limiter


async def _who(request: Request, code: str | None) -> tuple[str, bool]:
    """(who stopped, as a phrase for the reason and the log; is it the experimenter?)"""
    if is_experimenter(request):
        return "experimenter", True
    if code:
        session_id = await asyncio.to_thread(live_session_for_code, request, code)
        if session_id is not None:
            return f"subject of session {session_id} (join code {code})", False
        return f"anonymous (join code {code!r} opens no live session)", False
    if bearer_token(request) is not None:
        return "anonymous (an invalid token)", False
    return "anonymous", False


def _stop_in_force(runtime: Runtime) -> dict[str, Any] | None:
    """The safety state when it is a latched e-stop (as the loop last reported), else None."""
    safety = runtime.status().get("safety") or {}
    return dict(safety) if safety.get("estop") or safety.get("state") == "estop" else None


def _for_caller(reply: dict[str, Any], experimenter: bool) -> dict[str, Any]:
    if experimenter:
        return reply
    safety = reply.get("safety") or {}
    return {
        "ok": bool(reply.get("ok", True)),
        "op": "estop",
        "tick": reply.get("tick"),
        "safety": {"state": safety.get("state"), "estop": safety.get("estop")},
        **({"already_stopped": True} if reply.get("already_stopped") else {}),
    }


@router.post(
    "/api/control/estop",
    summary="Emergency stop: both drives off at the next tick (no credentials needed)",
)
async def estop(
    request: Request,
    runtime: RuntimeDep,
    body: EstopIn | None = None,
    code: str | None = Query(None, max_length=64, description="a live session's join code"),
    x_join_code: str | None = Header(None, max_length=64),
) -> dict[str, Any]:
    reason = body.reason if body is not None else "e-stop (REST)"
    client = request.client.host if request.client else "unknown"
    limiter = _limiter(request)
    allowed = limiter.allow(client, time.monotonic())
    if not allowed:
        in_force = _stop_in_force(runtime)
        if in_force is not None:  # answered from the state in force: the drives are off
            tick = runtime.status()["loop"].get("ticks")
            reply = {"ok": True, "op": "estop", "already_stopped": True, "safety": in_force}
            return _for_caller({**reply, "tick": tick}, is_experimenter(request))
    who, experimenter = await _who(request, code or x_join_code)
    refused = limiter.take_refused(client) - (0 if allowed else 1)  # not counting this one
    log.warning(
        "e-stop from %s, %s: %s%s",
        client,
        who,
        reason,
        f" (+{refused} more answered 'already stopped' since the last)" if refused else "",
    )
    reply = await send_command(runtime, "estop", reason=f"{who}: {reason}"[:500])
    return _for_caller(reply, experimenter)
