"""The kinds of error every layer of the server raises: the root of each layer's exception tree.

Each layer has its own tree in its `errors.py` (`server.experiments.errors`,
`server.runtime.errors`, `server.storage.errors`, ...): a base class for the layer, and classes
that say which kind of failure they are by subclassing one of the kinds below. A domain error
carries a message (and, for a bad value, the field it is about); it never carries an HTTP
status. Only `server.api.errors` turns a kind into a status code, in FastAPI exception handlers
installed once by `server.app.create_app` (STYLE principle 12, after httpx's `_exceptions.py`).

The kinds subclass the built-in exceptions they refine (`LookupError`, `ValueError`,
`TimeoutError`), so code that catches those keeps working. This module imports only the
standard library; it is the bottom layer of the house (docs/interfaces.md "Layers").
"""

from __future__ import annotations


class TelethermError(Exception):
    """An error a part of teletherm raises on purpose; an unexpected failure is anything else."""


class NotFound(TelethermError, LookupError):
    """What the request names does not exist (no such session, unknown join code)."""


class Conflict(TelethermError):
    """The request is valid but cannot be taken in the current state (a session already
    running, an answer to a prompt that is closed, a simulator-only command on hardware)."""


class InvalidArgument(TelethermError, ValueError):
    """A value is out of range or malformed; `field` names it when one field is to blame."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class Unsupported(TelethermError):
    """The request names an operation this part does not have (an unknown command)."""


class Unavailable(TelethermError):
    """A part the request needs is not running or not reachable (the loop, the station)."""


class TimedOut(Unavailable, TimeoutError):
    """A part did not answer in time; it may answer a retry."""
