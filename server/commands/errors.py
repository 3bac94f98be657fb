"""The commands' exception: a bad command-line value.

`server.cli` prints it as one line naming the subcommand and exits with status 2 (the usual
status for a usage error). It lives here, in the commands layer, because the subcommands raise
it and `server.cli` (the layer above) only catches it.
"""

from __future__ import annotations

from server import errors


class UsageError(errors.TelethermError):
    """A bad command-line value: printed as one line, exit status 2."""
