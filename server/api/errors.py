"""Where domain errors become HTTP answers: the only module that maps an error to a status code.

Every layer raises errors of its own tree (`server.<layer>.errors`), each of one kind from
`server.errors`; none carries a status. `install(app)` registers one FastAPI exception handler
per kind, called once by `server.app.create_app`, and `answer(exc)` gives the same (status,
detail) to the websocket endpoints, which cannot use HTTP handlers. The bodies are FastAPI's own:
`{"detail": "<message>"}`, except a command argument the loop refused, which is answered in
FastAPI's validation form `{"detail": [{"loc": ["body", field], "msg": ..., "type":
"value_error"}]}` like a body that failed validation (docs/api.md, "Errors").

A kind is found along the error's class hierarchy, most specific first, so a layer can refine
how one of its classes is answered by adding it to `STATUS` above the kind it subclasses.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from server import errors
from server.runtime.errors import BadArgument, CommandCrashed

#: Status code per error class; looked up along the raised error's MRO.
STATUS: dict[type[errors.TelethermError], int] = {
    BadArgument: 422,
    CommandCrashed: 500,
    errors.Unsupported: 400,
    errors.NotFound: 404,
    errors.Conflict: 409,
    errors.InvalidArgument: 422,
    errors.TimedOut: 504,
    errors.Unavailable: 503,
}


def _detail(exc: errors.TelethermError) -> Any:
    if isinstance(exc, BadArgument):
        loc = ["body", exc.field] if exc.field is not None else ["body"]  # "" is a field too
        return [{"loc": loc, "msg": str(exc), "type": "value_error"}]
    return str(exc)


def answer(exc: errors.TelethermError) -> tuple[int, Any] | None:
    """(status code, detail) for a domain error, or None for one of no kind (an internal error:
    let it propagate and be answered 500 by the server's own handler)."""
    for cls in type(exc).__mro__:
        status = STATUS.get(cls)
        if status is not None:
            return status, _detail(exc)
    return None


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, errors.TelethermError)
    found = answer(exc)
    assert found is not None  # only the classes in STATUS are registered
    status, detail = found
    return JSONResponse({"detail": detail}, status_code=status)


def install(app: FastAPI) -> None:
    """Answer every kind of domain error with its status code (once, by create_app)."""
    for cls in STATUS:
        app.add_exception_handler(cls, _handle)
