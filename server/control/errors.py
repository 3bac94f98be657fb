"""The control layer's exceptions: what a `ControlSession` refuses, and why, in words.

No HTTP status here (server/api chooses those): a refusal says which argument (`field`) and, by
its class, what kind of refusal it is (a `server.errors` kind). Pure: imports only
`server.errors`. The runtime's command table turns these into `server.runtime.errors` at its
boundary.
"""

from __future__ import annotations

from server import errors


class ControlError(errors.TelethermError):
    """A control operation refused; nothing was changed. `field` names the argument at fault."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class InvalidArgument(ControlError, errors.InvalidArgument):
    """A value of the wrong type or outside its allowed range (the message gives the range)."""


class NotSupported(ControlError, errors.Conflict):
    """The operation does not exist on this set-up (touching an object needs the simulator)."""
