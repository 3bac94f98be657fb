"""The identification layer's exceptions: one base for the estimator, the station calibration
and the lab's library, each a bad value (`server.errors.InvalidArgument`, a ValueError).

The API answers them itself (server/api/identification*.py), naming the field in FastAPI's form.
"""

from __future__ import annotations

from server import errors


class IdentificationLayerError(errors.TelethermError):
    """Base of every error the identification layer raises on purpose."""


class InvalidArgument(IdentificationLayerError, errors.InvalidArgument):
    """A value the estimator, the calibration or the library cannot use; the message says why."""
