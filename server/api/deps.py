"""Shared FastAPI dependencies: the runtime, the settings, the database, the experimenter check.

Routes take what they need as `Annotated` parameters (STYLE principle 11). `create_app` sets
every part on `app.state` (None until the lifespan starts it), so a dependency reads it as an
attribute and answers 503 while it is None; a few endpoints that must answer without a part
(health, the telemetry websocket, the experiments' own lifespan) read `app.state` directly.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from starlette.requests import HTTPConnection

from server.api.auth import Experimenter, require_experimenter
from server.runtime.service import Runtime
from server.settings import Settings


def get_runtime(conn: HTTPConnection) -> Runtime:
    runtime = conn.app.state.runtime
    if runtime is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the control loop is not running")
    return runtime  # type: ignore[no-any-return]


def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings  # type: ignore[no-any-return]


def get_recorder(request: Request) -> Any:
    recorder = request.app.state.recorder
    if recorder is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "recording is not available")
    return recorder


def get_session_factory(request: Request) -> Any:
    factory = request.app.state.session_factory
    if factory is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the database is not available")
    return factory


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
RecorderDep = Annotated[Any, Depends(get_recorder)]
SessionFactoryDep = Annotated[Any, Depends(get_session_factory)]

__all__ = [
    "Experimenter",
    "RecorderDep",
    "RuntimeDep",
    "SessionFactoryDep",
    "SettingsDep",
    "get_runtime",
    "require_experimenter",
]
