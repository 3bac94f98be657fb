"""The tuning layer's exceptions: a run or a fit that cannot give a usable answer, and why.

`Refused` is the one a user sees most: identification or auto-tuning stopped (drives off) or
declined to answer, with the reason in words (timeout, inverted drive, no oscillation, a fit that
does not explain the data, a safety trip). Imports only `server.errors`.
"""

from __future__ import annotations

from server import errors


class TuningError(errors.TelethermError):
    """Base of every error the tuning layer raises on purpose."""


class Refused(TuningError, errors.Conflict):
    """The response is not usable (or the run was stopped); the message says why and what to do.
    `reason` is a short machine-readable key (timeout, wrong_direction, no_oscillation,
    irregular, bad_fit, safety_trip, contact)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class InvalidArgument(TuningError, errors.InvalidArgument):
    """A tuning or identification argument out of range; the message gives the range."""
