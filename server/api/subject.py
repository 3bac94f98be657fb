"""The subject's side: joined by the session's short code, it sees prompts and answers them.

Scope: a join code opens exactly one session's prompt channel, nothing else — no experimenter
route accepts it, and these routes return only `SubjectMessage`s: the question, the answer
choices, an optional confidence scale, an opaque prompt id and a trial number. Never a material,
temperature, label, condition, correct answer or telemetry (the channel refuses such keys, and
`SubjectMessage` drops anything else). An unknown, expired or ended code is a 404 that does not
say which.

    GET  /api/subject/{code}                     the current message
    GET  /api/subject/{code}/next?after=V        long poll: the next message after version V
    POST /api/subject/{code}/answer              {prompt_id, answer, reaction_time_s?, confidence?}
    WS   /ws/subject/{code}                      messages as they change; send answers as
                                                 {"type": "answer", ...the POST body}
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from typing import Any

from fastapi import APIRouter, HTTPException, Query, WebSocket, WebSocketDisconnect
from pydantic import ValidationError
from starlette.requests import HTTPConnection

from server.api.errors import answer as answer_error
from server.api.experiment_schemas import SubjectAnswer, SubjectMessage
from server.api.experiments import Service, get_service
from server.errors import TelethermError
from server.experiments.errors import ExperimentError
from server.experiments.hub import SubjectChannel
from server.experiments.service import ExperimentService
from server.states import LIVE_SESSION_STATES, SessionState

router = APIRouter(tags=["subject"])
#: Session states in which a join code gives its subject the e-stop (server/api/control.py).
LIVE_STATES = frozenset({SessionState.CREATED, *LIVE_SESSION_STATES})
WAITING: dict[str, Any] = {"type": "wait", "version": 0, "message": "please wait"}
DONE: dict[str, Any] = {"type": "done", "version": 0, "message": "the session has ended"}


def live_session_for_code(conn: HTTPConnection, code: str | None) -> int | None:
    """The session a join code opens, when that session is live (created, running or paused,
    code not expired); else None. The subject's only reach beyond its prompt: the e-stop
    (`POST /api/control/estop?code=...`), because a subject stopping the stimulus is a safety
    feature. Blocking (one database read): call it off the event loop."""
    service = conn.app.state.experiments
    if not code or service is None:
        return None
    try:
        session_id = service.channel_for_code(code)[0]
    except ExperimentError:
        return None
    from server.storage.models import ExperimentSession

    with service.factory() as db:
        row = db.get(ExperimentSession, session_id)
        live = row is not None and str(row.state) in LIVE_STATES
    return session_id if live else None


def _message(
    service: ExperimentService, session_id: int, channel: SubjectChannel | None
) -> dict[str, Any]:
    if channel is not None:
        raw = channel.message
    else:
        from server.storage.models import ExperimentSession

        with service.factory() as db:
            row = db.get(ExperimentSession, session_id)
            live = row is not None and row.state == SessionState.CREATED.value
        raw = WAITING if live else DONE
    return SubjectMessage.model_validate(raw).model_dump(exclude_none=True)


@router.get("/api/subject/{code}", response_model=SubjectMessage, response_model_exclude_none=True)
def current(code: str, service: Service) -> dict[str, Any]:
    session_id, channel = service.channel_for_code(code)
    return _message(service, session_id, channel)


@router.get(
    "/api/subject/{code}/next", response_model=SubjectMessage, response_model_exclude_none=True
)
async def next_message(
    code: str,
    service: Service,
    after: int = Query(default=0, ge=0),
    timeout: float = Query(default=25.0, gt=0, le=60),
) -> dict[str, Any]:
    session_id, channel = service.channel_for_code(code)
    if channel is not None:
        await channel.wait_change(after, timeout)
    else:
        await asyncio.sleep(min(timeout, 1.0))  # not started yet: poll gently
        session_id, channel = service.channel_for_code(code)
    return _message(service, session_id, channel)


@router.post("/api/subject/{code}/answer")
async def answer(code: str, body: SubjectAnswer, service: Service) -> dict[str, Any]:
    return await _answer(service, code, body)


async def _answer(service: ExperimentService, code: str, body: SubjectAnswer) -> dict[str, Any]:
    session_id, channel = service.channel_for_code(code)
    runner = service.runners.get(session_id)
    if runner is None or channel is None:
        raise HTTPException(409, "no prompt is open")
    await runner.answer(
        body.answer,
        prompt_id=body.prompt_id,
        reaction_time_s=body.reaction_time_s,
        confidence=body.confidence,
    )
    return {"accepted": True}


@router.websocket("/ws/subject/{code}")
async def subject_ws(websocket: WebSocket, code: str) -> None:
    service = get_service(websocket)
    try:
        session_id, channel = service.channel_for_code(code)
    except ExperimentError:
        await websocket.close(code=4404, reason="unknown or expired join code")
        return
    await websocket.accept()
    sent = -1

    async def push() -> None:
        nonlocal sent, session_id, channel
        while True:
            if channel is None:
                with contextlib.suppress(ExperimentError):
                    session_id, channel = service.channel_for_code(code)
            msg = _message(service, session_id, channel)
            if msg["version"] != sent or (channel is None and msg["type"] == "done"):
                await websocket.send_json(msg)
                sent = msg["version"]
                if msg["type"] == "done":
                    return
            if channel is not None:
                await channel.wait_change(sent, 20.0)
            else:
                await asyncio.sleep(0.5)

    pusher = asyncio.create_task(push())
    try:
        while True:
            # Not receive_json(): a malformed or binary frame must get an error frame, not end
            # the endpoint with a traceback and a dropped connection (issue 8, bad input).
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            try:
                data = json.loads(message.get("text") or "")
            except (ValueError, RecursionError):
                await websocket.send_json(
                    {"type": "error", "status": 400, "detail": "send a JSON text frame"}
                )
                continue
            if not isinstance(data, dict) or data.get("type") != "answer":
                await websocket.send_json({"type": "error", "detail": "send {type: answer, ...}"})
                continue
            try:
                body = SubjectAnswer.model_validate({k: v for k, v in data.items() if k != "type"})
                await _answer(service, code, body)
                await websocket.send_json({"type": "ack", "prompt_id": body.prompt_id})
            except ValidationError as exc:
                await websocket.send_json({"type": "error", "status": 422, "detail": str(exc)})
            except HTTPException as exc:
                await websocket.send_json(
                    {"type": "error", "status": exc.status_code, "detail": exc.detail}
                )
            except TelethermError as exc:
                found = answer_error(exc)
                if found is None:
                    raise
                await websocket.send_json({"type": "error", "status": found[0], "detail": found[1]})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        pusher.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await pusher
