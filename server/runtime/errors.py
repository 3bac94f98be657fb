"""The runtime layer's exceptions: the loop's process and the socket to it.

Both ends of the socket use this one tree. In the loop's process the command table
(server/runtime/commands.py) turns a `server.control.errors` refusal into a `CommandRefused`
subclass; the reply carries its `reason` (a short word, never an HTTP status) and `field`, and
`Runtime.command` raises the same class again in the web server (`CommandRefused.from_reply`).
`server.api.errors` alone maps a kind to a status code.
"""

from __future__ import annotations

from typing import Any, ClassVar

from server import errors


class LoopError(errors.TelethermError):
    """Base of every error the runtime layer raises on purpose."""


class LoopUnavailable(LoopError, errors.Unavailable):
    """The control loop could not start, is not running, or is not reachable."""


class LoopTimedOut(LoopError, errors.TimedOut):
    """The loop did not answer a command in time (the command is safe to send again)."""


class CommandRefused(LoopError):
    """A command the loop refused, and nothing changed; `field` names the argument at fault."""

    reason: ClassVar[str] = "internal"
    """How the reply names this class on the socket (see `from_reply`)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    @staticmethod
    def from_reply(reply: dict[str, Any]) -> CommandRefused:
        """The error a refused command's reply describes (`error`, `reason`, `field`)."""
        cls = _BY_REASON.get(str(reply.get("reason")), CommandCrashed)
        return cls(str(reply.get("error")), reply.get("field"))


class BadArgument(CommandRefused, errors.InvalidArgument):
    """An argument of the wrong type or out of range (an unknown coupling, a limit too wide)."""

    reason = "invalid_argument"


class CommandNotSupported(CommandRefused, errors.Conflict):
    """An op this set-up cannot do (touch/release exist only on the simulator)."""

    reason = "not_supported"


class UnknownCommand(CommandRefused, errors.Unsupported):
    """An op the loop does not have."""

    reason = "unknown_command"


class CommandCrashed(CommandRefused):
    """The command raised an unexpected error in the loop's process (the loop keeps running)."""

    reason = "internal"


_BY_REASON: dict[str, type[CommandRefused]] = {
    cls.reason: cls for cls in (BadArgument, CommandNotSupported, UnknownCommand, CommandCrashed)
}
