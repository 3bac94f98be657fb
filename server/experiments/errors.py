"""The experiments layer's exceptions: one base, one class per kind (server.errors).

The runner, the service and the pure state machines (trial, staircase, QUEST, protocols) raise
these; `server.api.errors` alone maps their kind to an HTTP status.
"""

from __future__ import annotations

from server import errors


class ExperimentError(errors.TelethermError):
    """Base of every error the experiments layer raises on purpose."""


class NotFound(ExperimentError, errors.NotFound):
    """No such session, or an unknown or expired join code."""


class Conflict(ExperimentError, errors.Conflict):
    """An action the session (or trial, staircase, protocol) cannot take in its state."""


class InvalidArgument(ExperimentError, errors.InvalidArgument):
    """A bad value in an action: an answer that is not a choice, a confidence off the scale."""


class StationFailed(ExperimentError, errors.Unavailable):
    """The station (the loop, the recorder) failed a step; the session was aborted cleanly."""
