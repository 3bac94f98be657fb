"""The storage layer's exceptions: one base, and the kinds (server.errors) its errors are.

The database (db.py), the recorder and the exporters raise these; `server.api.errors` alone maps
a kind to an HTTP status, and a route may still answer one itself where it says more.
"""

from __future__ import annotations

from server import errors


class StorageError(errors.TelethermError):
    """Base of every error the storage layer raises on purpose."""


class NotFound(StorageError, errors.NotFound):
    """A stored record the caller named does not exist (or has nothing to export)."""
