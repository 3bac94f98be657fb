"""`GET /api/health`: is the station working? No authentication (monitoring must reach it).

`status` is `ok` when the loop runs and the supervisor is not tripped, `degraded` when the loop
runs but the drive is held safe (e-stop, trip) or a link reports errors, `error` when the loop is
not running. The figures come from the control process's own measurement (server.control.loop):
lateness is how late each tick started after its deadline, over the last `window_s`.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from server import __version__

router = APIRouter(tags=["health"])

_NORMAL_STATES = {"ok", "normal", "running", "armed", "idle"}


@router.get("/api/health", summary="Station health: loop timing, board links, safety state")
def health(request: Request) -> dict[str, Any]:
    runtime = getattr(request.app.state, "runtime", None)
    recorder = getattr(request.app.state, "recorder", None)
    if runtime is None:
        return {"status": "error", "version": __version__, "detail": "the loop is not running"}
    body = runtime.status()
    safety = body["safety"]
    if not body["loop"].get("running"):
        state = "error"
    elif safety.get("estop") or str(safety.get("state")) not in _NORMAL_STATES:
        state = "degraded"
    else:
        state = "ok"
    body["status"] = state
    body["version"] = __version__
    body["recording"] = recorder.status() if recorder is not None else None
    return body
