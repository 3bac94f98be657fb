"""The control layer's exceptions: what a `ControlSession` refuses, and why, in words.

No HTTP status here (server/api chooses those): a refusal says which argument (`field`) and, by
its class, what kind of refusal it is. Pure: imports nothing.
"""

from __future__ import annotations


class ControlError(Exception):
    """A control operation refused; nothing was changed. `field` names the argument at fault."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class InvalidArgument(ControlError):
    """A value of the wrong type or outside its allowed range (the message gives the range)."""


class NotSupported(ControlError):
    """The operation does not exist on this set-up (touching an object needs the simulator)."""
